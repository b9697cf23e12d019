"""The scenario's ``[network]`` table and ``[[faults]]`` list, validated (pure).

``[network]`` gives the normal impairment of the emulated network (``swarm.impairment``): the
keys of ``LinkSpec`` (loss, latency_s, jitter_s, duplicate, reorder, reorder_s) apply to every
link, and the subtables ``[network.gossip]``, ``[network.pose]``, ``[network.cmd]`` override them
per link.

``[[faults]]`` entries have a ``kind`` and ``at_s`` (scenario time, s):

- ``kill``: SIGKILL robot ``robot``'s agent at at_s (it stays dead);
- ``freeze``: SIGSTOP it for ``duration_s``, then SIGCONT (its peers see its lease expire);
- ``restart``: SIGKILL it and start it again ``duration_s`` later (default 0);
- ``partition``: for ``duration_s``, robots in different ``groups`` (lists of ids; robots in no
  group form one more group) cannot hear each other's gossip;
- ``network``: for ``duration_s``, the LinkSpec keys given replace the normal impairment of the
  ``links`` listed (default all three) of the ``robots`` listed (default every robot);
- ``duplicate_id``: for ``duration_s``, a second agent process runs with robot ``robot``'s id;
- ``flood``: for ``duration_s``, a separate process sends ``rate`` (default 10000) malformed and
  near-valid messages per second to robot ``robot``'s keys (every robot's without ``robot``);
- ``nan_state``: for ``duration_s``, states with NaN or infinite fields on robot ``robot``'s key
  (``rate`` default 50 per second);
- ``spoof``: for ``duration_s``, well-formed states on robot ``robot``'s key claiming another
  robot's id, and claiming its own id from a foreign process (``rate`` default 50).
- ``hostile``: a peer that sends well-formed, plausible-looking states (``rate`` default 50 per
  second), one attack of ``HOSTILE_ATTACKS`` after the other for ``attack_s`` each (default 2 s;
  ``attacks`` picks and orders them), pinning robot ``robot``. ``identity`` is ``"stranger"``
  (an id outside the roster) or ``"member"`` (roster id ``member``, default the one after
  ``robot``, with a fresh epoch); ``duration_s`` caps the injector's run.

Process faults (including the injectors) are carried out by the fleet launcher, network faults
by every receiver. Errors are :class:`~swarm.validation.ScenarioError` naming the key path
(``faults[2].duration_s: ...``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from swarm.impairment import LINKS, LinkSpec, NetworkSpec, Partition, Window, groups_of, link_spec
from swarm.validation import (
    ScenarioError,
    array,
    as_config_error,
    check_keys,
    choice,
    errors_as,
    fail,
    get,
    item,
    join,
    number,
    table,
)

PROCESS_KINDS = ("kill", "freeze", "restart")
INJECTOR_KINDS = ("duplicate_id", "flood", "nan_state", "spoof", "hostile")
NETWORK_KINDS = ("partition", "network")
FAULT_KINDS = PROCESS_KINDS + INJECTOR_KINDS + NETWORK_KINDS
#: Default message rates (per second) of the injectors.
DEFAULT_RATE = {"flood": 10000.0, "nan_state": 50.0, "spoof": 50.0, "duplicate_id": 0.0,
                "hostile": 50.0}
#: The hostile peer's attacks (simworld.fleet.inject), in its default order: last the ones whose
#: harm to an unbounded fleet outlasts them (``delta`` leaves the weights at 1e300,
#: ``extreme_time`` ends the agents' loops), so that a run shows what the others change first.
HOSTILE_ATTACKS = ("radius", "weight", "pin", "outside", "clock_skew", "odd_keys", "delta",
                   "extreme_time")
#: Whom the hostile peer claims to be: an id outside the roster, or a roster member.
HOSTILE_IDENTITIES = ("stranger", "member")
HOSTILE_KEYS = ("identity", "member", "attack_s", "attacks")


@dataclass(frozen=True)
class HostileOptions:
    """How the ``hostile`` injector attacks: whom it claims to be (``identity``; ``member``: the
    roster id of the member variant, None: the one after the target), seconds per attack, and
    the attacks in order."""

    identity: str = "stranger"
    member: int | None = None
    attack_s: float = 2.0
    attacks: tuple[str, ...] = HOSTILE_ATTACKS


@dataclass(frozen=True)
class ProcessFault:
    """A fault the launcher does to robot ``robot``'s agent process at ``at_s`` (s)."""

    kind: str
    at_s: float
    robot: int | None
    duration_s: float = 0.0
    rate: float = 0.0  # messages per second (injectors)
    hostile: HostileOptions | None = None  # kind "hostile" only


def _robot_ids(value: Any, key: str, known: set[int]) -> list[int]:
    """An array of robot ids of the scenario."""
    return [_robot_id(v, item(key, k), known) for k, v in enumerate(array(value, key))]


def _robot_id(value: Any, key: str, known: set[int]) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value not in known:
        fail(key, f"{value!r} is not a robot id of the scenario")
    return value


def _hostile_options(f: Mapping[str, Any], path: str, known: set[int],
                     target: int | None) -> HostileOptions:
    """The ``hostile`` fault's own keys (see the module docstring)."""
    identity = get(f, "identity", choice, "stranger", parent=path, choices=HOSTILE_IDENTITIES)
    member = None
    if "member" in f:
        key = join(path, "member")
        if identity != "member":
            fail(key, "only with identity = \"member\"")
        member = _robot_id(f["member"], key, known)
        if member == target:
            fail(key, f"must differ from robot (the robot pinned), got {member!r}")
    if identity == "member" and len(known) < 2:
        fail(join(path, "identity"), "a member to impersonate needs a second robot")
    attack_s = get(f, "attack_s", number, 2.0, parent=path, gt=0.0)
    attacks: tuple[str, ...] = HOSTILE_ATTACKS
    if "attacks" in f:
        key = join(path, "attacks")
        names = array(f["attacks"], key, form=f"a list from {', '.join(HOSTILE_ATTACKS)}")
        if not names:
            fail(key, f"must be a non-empty list from {', '.join(HOSTILE_ATTACKS)}")
        attacks = tuple(choice(x, item(key, j), HOSTILE_ATTACKS) for j, x in enumerate(names))
    return HostileOptions(identity, member, attack_s, attacks)


@errors_as(ScenarioError)
def parse_network(network: Mapping[str, Any] | None) -> NetworkSpec:
    """The normal impairment of ``[network]`` (None: a perfect network)."""
    if network is None:
        return NetworkSpec()
    t = table(network, "network")
    common = {k: v for k, v in t.items() if k not in LINKS and k != "range_m"}
    range_m = get(t, "range_m", number, None, parent="network", gt=0.0)
    base = link_spec(common, "network")
    links = {}
    for name in LINKS:
        if name in t:
            sub = table(t[name], join("network", name))
            links[name] = link_spec({**common, **sub}, join("network", name))
        else:
            links[name] = base
    return NetworkSpec(links=links, range_m=range_m)


@errors_as(ScenarioError)
def parse_faults(items: Any, robot_ids: Sequence[int], network: NetworkSpec
                 ) -> tuple[tuple[ProcessFault, ...], NetworkSpec]:
    """Process faults, and ``network`` with the windows and partitions of the network faults."""
    if items is None:
        return (), network
    entries = array(items, "faults", form="an array of tables ([[faults]])")
    known = {int(i) for i in robot_ids}
    procs: list[ProcessFault] = []
    windows: list[Window] = []
    parts: list[Partition] = []
    for k, entry in enumerate(entries):
        path = item("faults", k)
        f = table(entry, path)
        kind = get(f, "kind", choice, parent=path, choices=FAULT_KINDS)
        at = get(f, "at_s", number, parent=path, ge=0.0)
        context = f"for kind {kind!r}"
        if kind in PROCESS_KINDS:
            check_keys(f, path, ("kind", "at_s", "robot"), ("duration_s",), context=context)
            robot = _robot_id(f["robot"], join(path, "robot"), known)
            dur = get(f, "duration_s", number, 0.0, parent=path, ge=0.0)
            if kind == "freeze" and dur <= 0:
                fail(join(path, "duration_s"), "a freeze needs a duration > 0")
            procs.append(ProcessFault(kind, at, robot, dur))
        elif kind in INJECTOR_KINDS:
            check_keys(f, path, ("kind", "at_s") + (() if kind == "flood" else ("robot",)),
                       ("robot", "duration_s", "rate")
                       + (HOSTILE_KEYS if kind == "hostile" else ()), context=context)
            target = _robot_id(f["robot"], join(path, "robot"), known) if "robot" in f else None
            dur = get(f, "duration_s", number, 0.0, parent=path, ge=0.0)
            if dur <= 0:
                fail(join(path, "duration_s"), f"{kind} needs a duration > 0")
            bound = {"ge": 0.0} if kind == "duplicate_id" else {"gt": 0.0}
            rate = get(f, "rate", number, DEFAULT_RATE[kind], parent=path, **bound)
            hostile = _hostile_options(f, path, known, target) if kind == "hostile" else None
            procs.append(ProcessFault(kind, at, target, dur, rate, hostile))
        elif kind == "partition":
            check_keys(f, path, ("kind", "at_s"), ("duration_s", "groups"), context=context)
            dur = get(f, "duration_s", number, 1e9, parent=path, ge=0.0)
            key = join(path, "groups")
            groups = array(f.get("groups"), key, form="a list of lists of robot ids")
            if not groups:
                fail(key, "must be a non-empty list of lists of robot ids")
            members = [_robot_ids(g, item(key, j), known) for j, g in enumerate(groups)]
            try:
                parts.append(Partition(at, dur, groups_of(members)))
            except ValueError as exc:
                raise as_config_error(exc, path) from None
        else:
            spec_keys = set(LinkSpec.__dataclass_fields__)
            check_keys(f, path, ("kind", "at_s"), {"duration_s", "robots", "links"} | spec_keys, context=context)
            dur = get(f, "duration_s", number, 1e9, parent=path, ge=0.0)
            links = tuple(choice(x, item(join(path, "links"), j), LINKS)
                          for j, x in enumerate(get(f, "links", array, list(LINKS), parent=path)))
            robots = None
            if "robots" in f:
                robots = frozenset(_robot_ids(f["robots"], join(path, "robots"), known))
            spec = link_spec({key: v for key, v in f.items() if key in spec_keys}, path)
            windows.append(Window(at, dur, spec, links, robots))
    net = NetworkSpec(links=network.links, overrides=network.overrides,
                      windows=tuple(network.windows) + tuple(windows),
                      partitions=tuple(network.partitions) + tuple(parts),
                      range_m=network.range_m)
    return tuple(sorted(procs, key=lambda p: p.at_s)), net
