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

Process faults (including the injectors) are carried out by the fleet launcher, network faults
by every receiver.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from swarm.impairment import (LINKS, LinkSpec, NetworkSpec, Partition, Window, groups_of,
                              link_spec)

PROCESS_KINDS = ("kill", "freeze", "restart")
INJECTOR_KINDS = ("duplicate_id", "flood", "nan_state", "spoof")
NETWORK_KINDS = ("partition", "network")
FAULT_KINDS = PROCESS_KINDS + INJECTOR_KINDS + NETWORK_KINDS
#: Default message rates (per second) of the injectors.
DEFAULT_RATE = {"flood": 10000.0, "nan_state": 50.0, "spoof": 50.0, "duplicate_id": 0.0}


@dataclass(frozen=True)
class ProcessFault:
    """A fault the launcher does to robot ``robot``'s agent process at ``at_s`` (s)."""

    kind: str
    at_s: float
    robot: int | None
    duration_s: float = 0.0
    rate: float = 0.0  # messages per second (injectors)


def _num(value: Any, path: str, *, ge: float = 0.0) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{path}: expected a finite number, got {value!r}")
    if value < ge:
        raise ValueError(f"{path}: must be >= {ge:g}, got {value!r}")
    return float(value)


def _ids(value: Any, path: str, known: set[int]) -> list[int]:
    if not isinstance(value, Sequence) or isinstance(value, str):
        raise ValueError(f"{path}: expected a list of robot ids")
    out = []
    for k, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, int) or v not in known:
            raise ValueError(f"{path}[{k}]: {v!r} is not a robot id of the scenario")
        out.append(v)
    return out


def parse_network(table: Mapping[str, Any] | None) -> NetworkSpec:
    """The normal impairment of ``[network]`` (None: a perfect network)."""
    if table is None:
        return NetworkSpec()
    if not isinstance(table, Mapping):
        raise ValueError("network: must be a table")
    common = {k: v for k, v in table.items() if k not in LINKS}
    base = link_spec(common, "network")
    links = {}
    for name in LINKS:
        if name in table:
            sub = table[name]
            if not isinstance(sub, Mapping):
                raise ValueError(f"network.{name}: must be a table")
            links[name] = link_spec({**common, **sub}, f"network.{name}")
        else:
            links[name] = base
    return NetworkSpec(links=links)


def parse_faults(items: Any, robot_ids: Sequence[int], network: NetworkSpec
                 ) -> tuple[tuple[ProcessFault, ...], NetworkSpec]:
    """Process faults, and ``network`` with the windows and partitions of the network faults."""
    if items is None:
        return (), network
    if not isinstance(items, Sequence) or isinstance(items, str):
        raise ValueError("faults: must be an array of tables ([[faults]])")
    known = {int(i) for i in robot_ids}
    procs: list[ProcessFault] = []
    windows: list[Window] = []
    parts: list[Partition] = []
    for k, f in enumerate(items):
        path = f"faults[{k}]"
        if not isinstance(f, Mapping):
            raise ValueError(f"{path}: must be a table")
        kind = f.get("kind")
        if kind not in FAULT_KINDS:
            raise ValueError(f"{path}.kind: {kind!r} is not one of {', '.join(FAULT_KINDS)}")
        if "at_s" not in f:
            raise ValueError(f"{path}.at_s: missing required key")
        at = _num(f["at_s"], f"{path}.at_s")
        if kind in PROCESS_KINDS:
            allowed = {"kind", "at_s", "robot", "duration_s"}
            _only(f, allowed, path)
            if "robot" not in f:
                raise ValueError(f"{path}.robot: missing required key")
            robot = _ids([f["robot"]], f"{path}.robot", known)[0]
            dur = _num(f.get("duration_s", 0.0), f"{path}.duration_s")
            if kind == "freeze" and dur <= 0:
                raise ValueError(f"{path}.duration_s: a freeze needs a duration > 0")
            procs.append(ProcessFault(kind, at, robot, dur))
        elif kind in INJECTOR_KINDS:
            _only(f, {"kind", "at_s", "robot", "duration_s", "rate"}, path)
            robot = None
            if "robot" in f:
                robot = _ids([f["robot"]], f"{path}.robot", known)[0]
            elif kind != "flood":
                raise ValueError(f"{path}.robot: missing required key")
            dur = _num(f.get("duration_s", 0.0), f"{path}.duration_s")
            if dur <= 0:
                raise ValueError(f"{path}.duration_s: {kind} needs a duration > 0")
            rate = _num(f.get("rate", DEFAULT_RATE[kind]), f"{path}.rate")
            if kind != "duplicate_id" and rate <= 0:
                raise ValueError(f"{path}.rate: must be > 0")
            procs.append(ProcessFault(kind, at, robot, dur, rate))
        elif kind == "partition":
            _only(f, {"kind", "at_s", "duration_s", "groups"}, path)
            dur = _num(f.get("duration_s", 1e9), f"{path}.duration_s")
            groups = f.get("groups")
            if not isinstance(groups, Sequence) or isinstance(groups, str) or not groups:
                raise ValueError(f"{path}.groups: expected a list of lists of robot ids")
            for g, members in enumerate(groups):
                _ids(members, f"{path}.groups[{g}]", known)
            try:
                parts.append(Partition(at, dur, groups_of(groups)))
            except ValueError as exc:
                raise ValueError(f"{path}.{exc}") from None
        else:
            spec_keys = set(LinkSpec.__dataclass_fields__)
            _only(f, {"kind", "at_s", "duration_s", "robots", "links"} | spec_keys, path)
            dur = _num(f.get("duration_s", 1e9), f"{path}.duration_s")
            links = f.get("links", list(LINKS))
            if (not isinstance(links, Sequence) or isinstance(links, str)
                    or any(x not in LINKS for x in links)):
                raise ValueError(f"{path}.links: expected a list from {', '.join(LINKS)}")
            robots = None
            if "robots" in f:
                robots = frozenset(_ids(f["robots"], f"{path}.robots", known))
            spec = link_spec({key: v for key, v in f.items() if key in spec_keys}, path)
            windows.append(Window(at, dur, spec, tuple(links), robots))
    net = NetworkSpec(links=network.links, overrides=network.overrides,
                      windows=tuple(network.windows) + tuple(windows),
                      partitions=tuple(network.partitions) + tuple(parts))
    return tuple(sorted(procs, key=lambda p: p.at_s)), net


def _only(table: Mapping, allowed: set[str], path: str) -> None:
    for key in table:
        if key not in allowed:
            raise ValueError(f"{path}.{key}: unknown key for kind {table.get('kind')!r} "
                             f"(allowed: {', '.join(sorted(allowed))})")
