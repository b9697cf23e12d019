"""Emulated network impairment: loss, latency, jitter, reordering, duplication, partitions and
a range-limited radio.

The kernel's netem is not available on the machines this project runs on, so the fleet emulates
the network itself, at the receiving end of every link: a process that receives a message asks
``Impairment.deliveries`` when (if ever) it is delivered, and holds it in a delay queue until
then (``swarm.transport.DelayQueue``). Links are named by what they carry:

    gossip  agent j -> agent i (wire.State), applied by agent i
    pose    drive i -> agent i (wire.Pose), applied by agent i
    cmd     agent i -> drive i (wire.Cmd), applied by the simworld process

Pure and seeded: the same spec, seed and sequence of calls give the same decisions. Time ``t`` is
scenario time (s since the fleet's start), the clock of the fault windows.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from swarm.validation import ScenarioError, check_keys, errors_as, join, number

LINKS = ("gossip", "pose", "cmd")


@dataclass(frozen=True)
class LinkSpec:
    """Impairment of one link: loss and duplicate probabilities (0-1), latency_s (fixed delay,
    s), jitter_s (extra delay uniform in [0, jitter_s], s; reorders messages closer together
    than the jitter), reorder (probability that a message is held back by reorder_s more, s)."""

    loss: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_s: float = 0.1

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder"):
            p = getattr(self, name)
            if not (isinstance(p, (int, float)) and 0.0 <= p <= 1.0):
                raise ValueError(f"{name}: must be a probability in [0, 1], got {p!r}")
        for name in ("latency_s", "jitter_s", "reorder_s"):
            d = getattr(self, name)
            if not (isinstance(d, (int, float)) and math.isfinite(d) and d >= 0):
                raise ValueError(f"{name}: must be a finite delay >= 0 s, got {d!r}")

    @property
    def is_clean(self) -> bool:
        """True when the link delivers everything at once, exactly once."""
        return (self.loss == 0 and self.latency_s == 0 and self.jitter_s == 0
                and self.duplicate == 0 and self.reorder == 0)


@dataclass(frozen=True)
class Window:
    """A time window [start_s, start_s + duration_s) in which ``spec`` replaces the normal
    impairment of the listed links for the listed robots (robots: None for every robot; a link
    is concerned when its sender or its receiver is listed)."""

    start_s: float
    duration_s: float
    spec: LinkSpec
    links: tuple[str, ...] = LINKS
    robots: frozenset[int] | None = None

    def covers(self, t: float, link: str, src: int, dst: int) -> bool:
        """Whether the window applies to this message."""
        return (self.start_s <= t < self.start_s + self.duration_s and link in self.links
                and (self.robots is None or src in self.robots or dst in self.robots))


@dataclass(frozen=True)
class Partition:
    """During [start_s, start_s + duration_s) robots in different groups cannot hear each other
    (gossip only: the drive links of a robot are on the robot itself). Robots in no group form
    one more group together."""

    start_s: float
    duration_s: float
    groups: tuple[frozenset[int], ...]

    def separates(self, t: float, src: int, dst: int) -> bool:
        """Whether src and dst are on different sides at time t."""
        if not self.start_s <= t < self.start_s + self.duration_s:
            return False
        return self._side(src) != self._side(dst)

    def _side(self, robot: int) -> int:
        for k, g in enumerate(self.groups):
            if robot in g:
                return k
        return -1


@dataclass(frozen=True)
class NetworkSpec:
    """Whole-fleet impairment: the normal spec per link, optional per (link, src, dst)
    overrides, and the time windows and partitions of the scenario's faults."""

    links: Mapping[str, LinkSpec] = field(default_factory=lambda: {k: LinkSpec() for k in LINKS})
    overrides: Mapping[tuple[str, int, int], LinkSpec] = field(default_factory=dict)
    windows: tuple[Window, ...] = ()
    partitions: tuple[Partition, ...] = ()
    #: Range-limited radio (m): a robot's gossip (states, beacons) reaches only the robots whose
    #: point P is within this distance of the sender's (None: no limit).
    range_m: float | None = None

    def __post_init__(self) -> None:
        r = self.range_m
        if r is not None and not (isinstance(r, (int, float)) and math.isfinite(r) and r > 0):
            raise ValueError(f"range_m: must be a finite distance > 0 m, got {r!r}")

    @property
    def is_clean(self) -> bool:
        """True when nothing is ever impaired (the delay queue can be bypassed)."""
        return (all(s.is_clean for s in self.links.values()) and not self.overrides
                and not self.windows and not self.partitions and self.range_m is None)

    def spec_at(self, t: float, link: str, src: int, dst: int) -> LinkSpec:
        """The spec in force for one message (the last window that covers it wins)."""
        spec = self.overrides.get((link, src, dst), self.links.get(link, LinkSpec()))
        for w in self.windows:
            if w.covers(t, link, src, dst):
                spec = w.spec
        return spec


class Impairment:
    """Seeded delivery decisions for the messages one process receives."""

    def __init__(self, spec: NetworkSpec, seed: int, receiver: int) -> None:
        self.spec = spec
        self._rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, int(receiver) & 0xFFFFFFFF,
                                           0x5EED])
        self.dropped = 0  # messages lost (loss or partition)
        self.duplicated = 0
        self.delayed = 0
        self.out_of_range = 0  # gossip dropped by the range-limited radio (also in dropped)

    def in_range(self, sender, receiver) -> bool:
        """Whether gossip sent at point ``sender`` (x, y m) reaches a robot at ``receiver``
        under the range-limited radio (always, without one, or with a point unknown: None).
        An out-of-range message is counted."""
        r = self.spec.range_m
        if r is None or sender is None or receiver is None:
            return True
        if math.hypot(float(sender[0]) - float(receiver[0]),
                      float(sender[1]) - float(receiver[1])) <= r:
            return True
        self.out_of_range += 1
        self.dropped += 1
        return False

    @property
    def is_clean(self) -> bool:
        return self.spec.is_clean

    def deliveries(self, link: str, src: int, dst: int, t: float) -> list[float]:
        """Delays (s after receipt) at which a message of ``link`` from ``src`` to ``dst``
        received at scenario time ``t`` is delivered: [] when lost, two when duplicated."""
        if link == "gossip" and any(p.separates(t, src, dst) for p in self.spec.partitions):
            self.dropped += 1
            return []
        spec = self.spec.spec_at(t, link, src, dst)
        if spec.is_clean:
            return [0.0]
        rng = self._rng
        if spec.loss > 0 and rng.random() < spec.loss:
            self.dropped += 1
            return []
        copies = 2 if spec.duplicate > 0 and rng.random() < spec.duplicate else 1
        self.duplicated += copies - 1
        out = []
        for _ in range(copies):
            d = spec.latency_s
            if spec.jitter_s > 0:
                d += spec.jitter_s * rng.random()
            if spec.reorder > 0 and rng.random() < spec.reorder:
                d += spec.reorder_s
            out.append(d)
        if any(d > 0 for d in out):
            self.delayed += 1
        return out


#: The readers of a LinkSpec's keys in a TOML table: probabilities in [0, 1], delays >= 0 s.
_PROBABILITY: dict[str, Any] = {"ge": 0.0, "le": 1.0}
_DELAY: dict[str, Any] = {"ge": 0.0}
_LINK_KEYS = {"loss": _PROBABILITY, "duplicate": _PROBABILITY, "reorder": _PROBABILITY,
              "latency_s": _DELAY, "jitter_s": _DELAY, "reorder_s": _DELAY}


@errors_as(ScenarioError)
def link_spec(table: Mapping, path: str = "network") -> LinkSpec:
    """A LinkSpec from a TOML table (keys of LinkSpec) at key path ``path``; a ScenarioError names
    the key of an unknown key or a bad value."""
    check_keys(table, path, optional=_LINK_KEYS)
    return LinkSpec(**{k: number(v, join(path, k), **_LINK_KEYS[k]) for k, v in table.items()})


def with_window(spec: NetworkSpec, window: Window) -> NetworkSpec:
    """``spec`` with one more time window."""
    return replace(spec, windows=tuple(spec.windows) + (window,))


def robots_set(values: Iterable[int] | None) -> frozenset[int] | None:
    """Robot ids as a frozenset (None stays None: every robot)."""
    return None if values is None else frozenset(int(v) for v in values)


def groups_of(values: Sequence[Sequence[int]]) -> tuple[frozenset[int], ...]:
    """Partition groups as frozensets; a robot in two groups is an error."""
    groups = tuple(frozenset(int(v) for v in g) for g in values)
    seen: set[int] = set()
    for g in groups:
        if seen & g:
            raise ValueError(f"groups: robot(s) {sorted(seen & g)} in more than one group")
        seen |= g
    return groups
