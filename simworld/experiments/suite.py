"""Experiment suites: the TOML file, its validation, and its expansion into runs (pure).

A suite file (``scenarios/suites/*.toml``, or any path) holds::

    name = "smoke"                 # required
    description = "..."            # optional
    scenario = "faults-4"          # base scenario: bundled name, or a path relative to the file
    duration_s = 20.0              # scenario time of every fleet run (default: the scenario's)
    seeds = 1                      # seeds per case (--seeds overrides); seed k = scenario seed + k
    fault_at_s = 6.0               # default start of every fault (scenario time, s)
    lease_ms = 1000                # Zenoh lease of the fleet (default 1000)
    gossip = "local"               # the fleets' gossip: "all" (default) or "local" (docs/fleet.md);
                                   # ``simworld experiments SUITE --gossip`` overrides it

    [[cases]]
    name = "loss"                  # required, unique
    kind = "loss"                  # one of KINDS (below)
    severity = [0.1, 0.3]          # a number or a list: one run per severity and seed
    at_s = 6.0                     # optional: overrides fault_at_s
    window_s = 5.0                 # optional: fault window (default per kind, below)
    robot = 2                      # optional: target robot (default per kind)
    groups = [[1, 2], [3, 4]]      # partition only
    reorder = 0.2                  # jitter only: reorder probability
    links = ["gossip"]             # network kinds only (default all three links)
    scenario = "paper-15"          # optional: this case's base scenario (default the suite's)
    duration_s = 60.0              # optional: this case's run time (default the suite's)

A case with its own scenario or duration is compared with a fault-free run of that scenario
and duration (``baseline-<scenario>-sK``; the suite's own is ``baseline-sK``).

Kind ``hostile`` (a hostile peer, ``simworld.fleet.inject``) takes these keys::

    identity = "member"            # "stranger" (an id outside the roster, default) or "member"
    member = 8                     # the member claimed (default: the roster id after robot)
    attack_s = 2.0                 # seconds per attack (default 2)
    attacks = ["radius", "pin"]    # which attacks, in order (default every one)
    robot = 7                      # the robot pinned

Its window is not given but follows from them: a lead-in, then per attack ``attack_s`` of
messages and ``HOSTILE_QUIET_S`` of quiet (``hostile_window_s``).

What ``severity`` means, per kind:

| kind | severity | fault written into the scenario |
| --- | --- | --- |
| ``loss`` | loss probability | ``network`` window with ``loss`` on every link, from at_s to the end |
| ``latency`` | one-way latency (s) | ``network`` window with ``latency_s``, from at_s to the end |
| ``jitter`` | jitter (s) | ``network`` window with ``jitter_s``, ``reorder`` and ``reorder_s`` = severity |
| ``partition`` | duration (s) | ``partition`` into ``groups`` for severity s, then heal |
| ``kill`` | (none) | ``kill`` of ``robot`` |
| ``freeze`` | duration (s) | ``freeze`` (SIGSTOP) of ``robot`` |
| ``restart`` | down time (s) | ``restart`` of ``robot`` |
| ``duplicate_id`` | duration (s) | ``duplicate_id`` of ``robot`` |
| ``spoof``, ``nan_state``, ``flood`` | messages per second | the injector for ``window_s`` |
| ``hostile`` | messages per second | the hostile peer, one attack after the other |
| ``serial_loss`` | device-loss time (s) | one agent, ``swarm-bridge kobuki`` and the Kobuki emulator (serial.py) |

A baseline (kind ``none``: the same scenario without faults) runs for every seed; the final
costs are relative to it. Errors are ``SuiteError`` (:mod:`swarm.validation`) naming the key
(``cases[2].severity: ...``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from simworld.fleet.inject import HOSTILE_LEAD_IN_S, HOSTILE_QUIET_S
from swarm.mission.faults import HOSTILE_ATTACKS, HOSTILE_IDENTITIES, HostileOptions
from swarm.validation import (
    SuiteError,
    array,
    check_keys,
    choice,
    errors_as,
    fail,
    get,
    integer,
    item,
    join,
    number,
    read_toml,
    string,
    table,
)

KINDS = ("loss", "latency", "jitter", "partition", "kill", "freeze", "restart", "duplicate_id",
         "spoof", "nan_state", "flood", "hostile", "serial_loss")
#: Kinds whose severity is a duration (s); they need one > 0.
DURATION_KINDS = ("partition", "freeze", "restart", "duplicate_id", "serial_loss")
RATE_KINDS = ("spoof", "nan_state", "flood", "hostile")
NETWORK_KINDS = ("loss", "latency", "jitter")
DEFAULT_ROBOT = {"kill": 4, "freeze": 2, "restart": 3, "duplicate_id": 2, "spoof": 2,
                 "nan_state": 2, "hostile": 2}
DEFAULT_WINDOW_S = 5.0
#: Seconds the hostile peer's window allows beyond its lead-in and phases (its last status
#: read).
HOSTILE_MARGIN_S = 1.0
_TOP = {"name", "description", "scenario", "duration_s", "seeds", "fault_at_s", "lease_ms",
        "gossip", "cases"}
#: The fleets' gossip modes (``simworld fleet --gossip``).
GOSSIP_MODES = ("all", "local")
_HOSTILE = ("identity", "member", "attack_s", "attacks")
_CASE = {"name", "kind", "severity", "at_s", "window_s", "robot", "groups", "reorder", "links",
         "scenario", "duration_s", *_HOSTILE}


def hostile_window_s(options: HostileOptions) -> float:
    """The hostile peer's window (s): its lead-in, each attack and the quiet after it, a
    margin."""
    return HOSTILE_LEAD_IN_S + len(options.attacks) * (options.attack_s + HOSTILE_QUIET_S) \
        + HOSTILE_MARGIN_S


@dataclass(frozen=True)
class Case:
    """One case of a suite: a fault kind and the severities it is run at."""

    name: str
    kind: str
    severities: tuple[float | None, ...]
    at_s: float
    window_s: float | None = None
    robot: int | None = None
    groups: tuple[tuple[int, ...], ...] | None = None
    reorder: float = 0.2
    links: tuple[str, ...] | None = None
    scenario: str | None = None  # None: the suite's
    duration_s: float | None = None  # None: the suite's
    hostile: HostileOptions | None = None  # kind hostile only


@dataclass(frozen=True)
class Suite:
    """A parsed suite file."""

    name: str
    description: str
    scenario: str
    duration_s: float | None
    seeds: int
    fault_at_s: float
    lease_ms: int
    cases: tuple[Case, ...]
    path: Path | None = None
    gossip: str = "all"
    figures: bool = True  # each fleet run's PNG figures (``--no-figures``: off)


@dataclass(frozen=True)
class Run:
    """One run: a case at one severity on one seed offset (kind ``none`` = the baseline)."""

    case: str
    kind: str
    severity: float | None
    seed_index: int
    at_s: float | None = None
    window_s: float | None = None
    robot: int | None = None
    extra: dict = field(default_factory=dict)
    scenario: str | None = None  # None: the suite's
    duration_s: float | None = None  # None: the suite's

    @property
    def run_id(self) -> str:
        sev = "" if self.severity is None else f"-{self.severity:g}"
        return f"{self.case}{sev}-s{self.seed_index}"

    @property
    def fault_end_s(self) -> float | None:
        """End of the fault window (scenario s); None for none, kill and open-ended windows."""
        if self.at_s is None or self.kind in ("none", "kill") or self.window_s is None:
            return None
        return self.at_s + self.window_s


def _scenario_ref(ref: str, path: Path | None) -> str:
    """A scenario reference of a suite file: a bundled name as it is, a path made absolute
    (relative to the suite file)."""
    if path is not None and (ref.endswith(".toml") or "/" in ref):
        p = Path(ref)
        return str(p if p.is_absolute() else (path.parent / p).resolve())
    return ref


def _hostile_case(t: Mapping[str, Any], path: str, robot: int | None) -> HostileOptions:
    """The hostile peer's keys of a case."""
    identity = get(t, "identity", choice, "stranger", parent=path, choices=HOSTILE_IDENTITIES)
    member = get(t, "member", integer, None, parent=path, ge=0)
    if member is not None and identity != "member":
        fail(join(path, "member"), f"only with identity = \"member\", got identity {identity!r}")
    if member is not None and member == robot:
        fail(join(path, "member"), f"must differ from robot (the robot pinned), got {member!r}")
    attack_s = get(t, "attack_s", number, 2.0, parent=path, gt=0.0)
    attacks: tuple[str, ...] = HOSTILE_ATTACKS
    if "attacks" in t:
        key = join(path, "attacks")
        names = array(t["attacks"], key, form=f"a list from {', '.join(HOSTILE_ATTACKS)}")
        if not names:
            fail(key, f"must be a non-empty list from {', '.join(HOSTILE_ATTACKS)}")
        attacks = tuple(choice(x, item(key, j), HOSTILE_ATTACKS) for j, x in enumerate(names))
    return HostileOptions(identity, member, attack_s, attacks)


def _case(c: Any, k: int, fault_at_s: float, suite_duration_s: float | None = None,
          file: Path | None = None) -> Case:
    path = item("cases", k)
    t = table(c, path, form="a table ([[cases]])")
    check_keys(t, path, ("name", "kind"), _CASE)
    name = string(t["name"], join(path, "name"))
    if any(ch in name for ch in "/ \\"):
        fail(join(path, "name"), f"must have no spaces or slashes, got {name!r}")
    kind = choice(t["kind"], join(path, "kind"), KINDS)
    raw = t.get("severity")
    if raw is None:
        if kind != "kill":
            fail(join(path, "severity"), f"missing required key for kind {kind!r}")
        sev: tuple[float | None, ...] = (None,)
    else:
        key = join(path, "severity")
        items = [(key, raw)] if not isinstance(raw, list) else [(item(key, j), v) for j, v in enumerate(raw)]
        if not items:
            fail(key, "must not be empty")
        vals = []
        for p, v in items:
            x = number(v, p, ge=0.0)
            if kind == "loss" and x > 1:
                fail(p, f"a loss probability must be <= 1, got {v!r}")
            if kind in DURATION_KINDS + RATE_KINDS and x <= 0:
                fail(p, f"must be > 0 for kind {kind!r}, got {v!r}")
            vals.append(x)
        sev = tuple(vals)
    at = number(t.get("at_s", fault_at_s), join(path, "at_s"), ge=0.0)
    window = get(t, "window_s", number, None, parent=path, gt=0.0)
    robot = get(t, "robot", integer, None, parent=path, ge=0)
    groups = None
    if "groups" in t:
        key = join(path, "groups")
        if kind != "partition":
            fail(key, "only for kind 'partition'")
        g = array(t["groups"], key, form="a list of lists of robot ids")
        if not g:
            fail(key, "must be a non-empty list of lists of robot ids")
        groups = tuple(tuple(integer(r, item(item(key, a), b), ge=0)
                             for b, r in enumerate(array(x, item(key, a), form="a list of robot ids")))
                       for a, x in enumerate(g))
    reorder = 0.2
    if "reorder" in t:
        if kind != "jitter":
            fail(join(path, "reorder"), "only for kind 'jitter'")
        reorder = number(t["reorder"], join(path, "reorder"), ge=0.0, le=1.0)
    links = None
    if "links" in t:
        key = join(path, "links")
        if kind not in NETWORK_KINDS:
            fail(key, f"only for kinds {', '.join(NETWORK_KINDS)}")
        ls = array(t["links"], key, form="a non-empty list from gossip, pose, cmd")
        if not ls or any(x not in ("gossip", "pose", "cmd") for x in ls):
            fail(key, f"must be a non-empty list from gossip, pose, cmd, got {ls!r}")
        links = tuple(ls)
    scenario = get(t, "scenario", string, None, parent=path)
    if scenario is not None:
        scenario = _scenario_ref(scenario, file)
    duration = get(t, "duration_s", number, None, parent=path, gt=0.0)
    hostile = None
    for key in _HOSTILE:
        if key in t and kind != "hostile":
            fail(join(path, key), "only for kind 'hostile'")
    if kind == "hostile":
        if window is not None:
            fail(join(path, "window_s"), "not for kind 'hostile': its window follows from "
                 "attack_s and attacks")
        hostile = _hostile_case(t, path, robot)
        for j, x in enumerate(sev):
            assert x is not None  # hostile requires a severity (above)
            if x * hostile.attack_s < 1.0:
                fail(item(join(path, "severity"), j) if isinstance(raw, list)
                     else join(path, "severity"),
                     f"{x:g} messages/s x attack_s {hostile.attack_s:g} s is less than one "
                     "message per attack")
        window_end = at + hostile_window_s(hostile)
        run_s = duration if duration is not None else suite_duration_s
        if run_s is not None and window_end > run_s:
            fail(join(path, "duration_s") if duration is not None else join(path, "attacks"),
                 f"the hostile peer's window ends at {window_end:g} s (at_s + lead-in + "
                 f"{len(hostile.attacks)} x (attack_s + {HOSTILE_QUIET_S:g} s quiet)), after "
                 f"the run ({run_s:g} s)")
    return Case(name, kind, sev, at, window, robot, groups, reorder, links, scenario, duration,
                hostile)


def _own(c: Case, scenario: str, duration_s: float | None) -> Case:
    """``c`` with a scenario and duration of its own only where they differ from the suite's."""
    return replace(c, scenario=None if c.scenario == scenario else c.scenario,
                   duration_s=None if c.duration_s == duration_s else c.duration_s)


@errors_as(SuiteError)
def parse_suite(data: Mapping[str, Any], path: Path | None = None) -> Suite:
    """Validate a suite mapping (from ``tomllib``); a SuiteError names the key."""
    table(data, "suite")
    check_keys(data, "", ("name", "cases"), _TOP)
    name = string(data["name"], "name")
    desc = get(data, "description", string, "", nonempty=False)
    scenario = _scenario_ref(get(data, "scenario", string, "faults-4"), path)
    duration = get(data, "duration_s", number, None, gt=0.0)
    seeds = get(data, "seeds", integer, 1, ge=1)
    at = get(data, "fault_at_s", number, 6.0, ge=0.0)
    lease = get(data, "lease_ms", integer, 1000, ge=100)
    gossip = get(data, "gossip", choice, "all", choices=GOSSIP_MODES)
    items = array(data["cases"], "cases", form="an array of tables ([[cases]])")
    if not items:
        fail("cases", "must be a non-empty array of tables ([[cases]])")
    cases = tuple(_own(_case(c, k, at, duration, path), scenario, duration)
                  for k, c in enumerate(items))
    seen: dict[str, int] = {}
    for k, c in enumerate(cases):
        if c.name in seen or c.name == "baseline":
            fail(join(item("cases", k), "name"), f"{c.name!r} is used twice (or reserved)"
                 + (f" (also cases[{seen[c.name]}])" if c.name in seen else ""))
        seen[c.name] = k
    return Suite(name, desc, scenario, duration, seeds, at, lease, cases, path, gossip)


def suite_dirs() -> tuple[Path, ...]:
    """Folders searched for bundled suites: ``suites/`` in each scenario folder."""
    from swarm.mission.scenario import scenario_dirs

    return tuple(d / "suites" for d in scenario_dirs() if (d / "suites").is_dir())


def resolve_suite(ref: str) -> Path:
    """A suite file by path, or a bundled suite by name (``smoke``, ``full``)."""
    p = Path(ref)
    if p.is_file():
        return p
    if p.suffix != ".toml" and len(p.parts) == 1:
        for d in suite_dirs():
            if (d / f"{ref}.toml").is_file():
                return d / f"{ref}.toml"
    names = sorted({q.stem for d in suite_dirs() for q in d.glob("*.toml")})
    raise SuiteError(f"no suite file or bundled suite named {ref!r} "
                     f"(bundled: {', '.join(names) or 'none'})")


def load_suite(ref: str) -> Suite:
    """Read and validate a suite; SuiteError('<file>: <key>: <reason>')."""
    path = resolve_suite(ref)
    data = read_toml(path, SuiteError, "suite")
    with errors_as(SuiteError, path):
        return parse_suite(data, path)


def expand(suite: Suite, seeds: int | None = None) -> list[Run]:
    """Every run of the suite: one baseline per seed, then each case x severity x seed."""
    n = suite.seeds if seeds is None else int(seeds)
    if n < 1:
        raise SuiteError(f"must be >= 1, got {n}", "seeds")
    fleet_cases = [c for c in suite.cases if c.kind != "serial_loss"]
    runs = [Run("baseline", "none", None, s) for s in range(n)] if \
        any(c.scenario is None and c.duration_s is None for c in fleet_cases) else []
    own = sorted({(c.scenario, c.duration_s) for c in fleet_cases
                  if c.scenario is not None or c.duration_s is not None},
                 key=lambda x: (x[0] or "", x[1] or 0.0))
    for scenario, duration in own:
        name = baseline_name(suite, scenario, duration, own)
        runs += [Run(name, "none", None, s, scenario=scenario, duration_s=duration)
                 for s in range(n)]
    for c in suite.cases:
        for sev in c.severities:
            for s in range(n):
                runs.append(_run_of(c, sev, s))
    return runs


def baseline_name(suite: Suite, scenario: str | None, duration_s: float | None,
                  own: list[tuple[str | None, float | None]]) -> str:
    """``baseline`` for the suite's scenario and duration, ``baseline-<scenario>`` (and
    ``-<duration>s`` when that scenario runs with several) for a case's own."""
    stem = Path(scenario if scenario is not None else suite.scenario).stem
    several = sum(1 for sc, _ in own if sc == scenario) > 1
    dur = duration_s if duration_s is not None else suite.duration_s
    return f"baseline-{stem}" + (f"-{dur:g}s" if several or scenario is None else "")


def baseline_of(run: Run, runs: list[Run]) -> Run | None:
    """The fault-free run of ``run``'s scenario, duration and seed (None if the suite has none)."""
    for b in runs:
        if b.kind == "none" and (b.scenario, b.duration_s, b.seed_index) == \
                (run.scenario, run.duration_s, run.seed_index):
            return b
    return None


def _run_of(c: Case, sev: float | None, s: int) -> Run:
    window = c.window_s
    extra: dict = {}
    if c.kind in DURATION_KINDS:
        window = sev
    elif c.kind in RATE_KINDS:
        window = window or DEFAULT_WINDOW_S
    if c.kind == "partition":
        extra["groups"] = [list(g) for g in (c.groups or ((1, 2), (3, 4)))]
    if c.kind == "jitter":
        extra["reorder"] = c.reorder
    if c.links is not None:
        extra["links"] = list(c.links)
    if c.hostile is not None:
        window = hostile_window_s(c.hostile)
        extra.update(identity=c.hostile.identity, attack_s=c.hostile.attack_s,
                     attacks=list(c.hostile.attacks))
        if c.hostile.member is not None:
            extra["member"] = c.hostile.member
    robot = c.robot if c.robot is not None else DEFAULT_ROBOT.get(c.kind)
    return Run(c.name, c.kind, sev, s, c.at_s, window, robot, extra, c.scenario, c.duration_s)


def fault_tables(run: Run) -> tuple[list[dict], dict | None]:
    """The ``[[faults]]`` tables of a run (and None: the base ``[network]`` stays)."""
    k, sev, at = run.kind, run.severity, run.at_s
    if k == "none" or k == "serial_loss":
        return [], None
    f: dict[str, Any] = {"at_s": at}
    if k in NETWORK_KINDS:
        f["kind"] = "network"
        if run.window_s is not None:
            f["duration_s"] = run.window_s
        if k == "loss":
            f["loss"] = sev
        elif k == "latency":
            f["latency_s"] = sev
        else:
            f["jitter_s"] = sev
            f["reorder"] = run.extra.get("reorder", 0.2)
            f["reorder_s"] = sev
        if "links" in run.extra:
            f["links"] = run.extra["links"]
    elif k == "partition":
        f.update(kind="partition", duration_s=run.window_s, groups=run.extra["groups"])
    elif k == "kill":
        f.update(kind="kill", robot=run.robot)
    elif k in ("freeze", "restart", "duplicate_id"):
        f.update(kind=k, robot=run.robot, duration_s=run.window_s)
    else:  # injectors
        f.update(kind=k, duration_s=run.window_s, rate=sev)
        if run.robot is not None:
            f["robot"] = run.robot
        if k == "hostile":
            f.update({key: run.extra[key] for key in _HOSTILE if key in run.extra})
    return [f], None
