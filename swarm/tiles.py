"""Spatial tiles of local gossip: which tiles a disk needs, and a subscription set with hysteresis.

Pure (times given by the caller, agent clock, s; distances m). The plane is cut into squares of
side ``size`` m, tile (ix, iy) = [ix s, (ix + 1) s) x [iy s, (iy + 1) s); a state is published
under the tile of its point P (``swarm.keys.state_key``). A ``TileGrid`` knows the tiles a robot's
point can lie in (those meeting the workspace's bounding box grown by the plausibility
tolerance: a state outside it is rejected anyway), so that "every robot within r of P is heard"
is a finite check.

``TileSubscriptions`` is the set of tiles one agent subscribes to. ``update(now, point, radius)``
wants every tile meeting the disk of ``radius`` around ``point``; tiles are declared at once
(widening is never delayed) and undeclared only when they have stayed beyond ``radius +
hysteresis`` for ``linger_s``: a robot on a tile border, or a radius that jitters, declares
nothing twice. ``ALL`` (the whole fleet's states, one wildcard) stands for an unbounded radius and
the start. A tile counts as heard only ``settle_s`` after its declaration (a publisher's next
state must have had time to arrive); ``heard_radius`` is the radius around a point within which
every robot's newest state is therefore on a settled subscription.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

#: The wildcard subscription: every robot's state (start, or an unbounded radius).
ALL = "all"

Tile = tuple[int, int]
#: How far (m) a point may move before ``TileSubscriptions.heard_radius`` passes over the grid
#: again (it subtracts the distance moved meanwhile).
REUSE_M = 0.05


@dataclass(frozen=True)
class TileGrid:
    """Tiles of side ``size`` (m) over the box ``bounds`` = (xmin, ymin, xmax, ymax) (m) where
    a robot's point can lie."""

    size: float
    bounds: tuple[float, float, float, float]
    _ix: np.ndarray = field(init=False, repr=False, compare=False)
    _iy: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (isinstance(self.size, (int, float)) and math.isfinite(self.size)
                and self.size > 0):
            raise ValueError(f"tile size: must be a finite number > 0 (m), got {self.size!r}")
        xmin, ymin, xmax, ymax = (float(v) for v in self.bounds)
        if not all(math.isfinite(v) for v in (xmin, ymin, xmax, ymax)) or xmin > xmax \
                or ymin > ymax:
            raise ValueError(f"tile bounds: not a box: {self.bounds!r}")
        (x0, y0), (x1, y1) = self.tile_of((xmin, ymin)), self.tile_of((xmax, ymax))
        if (x1 - x0 + 1) * (y1 - y0 + 1) > 4_000_000:
            raise ValueError(f"tile size {self.size} m: too many tiles over {self.bounds!r}")
        ix, iy = np.meshgrid(np.arange(x0, x1 + 1), np.arange(y0, y1 + 1), indexing="ij")
        object.__setattr__(self, "_ix", ix.ravel())
        object.__setattr__(self, "_iy", iy.ravel())

    @property
    def count(self) -> int:
        """Number of tiles in the grid."""
        return int(self._ix.size)

    def tile_of(self, point) -> Tile:
        """The tile holding ``point`` (x, y m)."""
        return (int(math.floor(float(point[0]) / self.size)),
                int(math.floor(float(point[1]) / self.size)))

    def contains(self, tile: Tile) -> bool:
        """Whether ``tile`` is one of the grid's (a point of the box can lie in it)."""
        return (int(self._ix[0]) <= tile[0] <= int(self._ix[-1])
                and int(self._iy[0]) <= tile[1] <= int(self._iy[-1]))

    def _distances(self, point) -> np.ndarray:
        """Distance (m) from ``point`` to every tile of the grid (0 inside it)."""
        px, py, s = float(point[0]), float(point[1]), self.size
        dx = np.maximum(np.maximum(self._ix * s - px, px - (self._ix + 1) * s), 0.0)
        dy = np.maximum(np.maximum(self._iy * s - py, py - (self._iy + 1) * s), 0.0)
        return np.hypot(dx, dy)

    def tiles_near(self, point, radius: float) -> set[Tile]:
        """The grid's tiles that meet the closed disk of ``radius`` (m) around ``point``."""
        d = self._distances(point)
        sel = np.flatnonzero(d <= float(radius))
        return set(zip(self._ix[sel].tolist(), self._iy[sel].tolist()))

    def covered_radius(self, point, tiles: Iterable) -> float:
        """The largest r such that every grid tile meeting the open disk of radius r around
        ``point`` is in ``tiles`` (m): the distance to the nearest tile not in it; inf when
        every tile is."""
        have = np.zeros(self.count, dtype=bool)
        x0, y0, ny = int(self._ix[0]), int(self._iy[0]), int(self._iy[-1]) - int(self._iy[0]) + 1
        for t in tiles:
            if isinstance(t, tuple) and self.contains(t):
                have[(t[0] - x0) * ny + (t[1] - y0)] = True
        if have.all():
            return math.inf
        return float(np.min(self._distances(point)[~have]))


@dataclass
class TileSubscriptions:
    """The tiles one agent subscribes to, with hysteresis (see the module docstring).

    hysteresis_m (m): how far beyond the wanted radius a declared tile may lie and stay;
    linger_s (s): how long a tile must be beyond that before it is undeclared; settle_s (s): how
    long after its declaration a tile counts as heard. ``declared`` maps each subscription
    (a tile or ``ALL``) to its declaration time; ``declares`` and ``undeclares`` count changes.
    """

    grid: TileGrid
    hysteresis_m: float
    linger_s: float
    settle_s: float
    #: Kept also within this fraction of the radius beyond it (a radius that breathes by up
    #: to that much with the cell keeps its tiles).
    hysteresis_rel: float = 0.2
    #: A widening that needs more new tiles than this declares ``ALL`` too, at once (one
    #: declaration, heard at once) and leaves it as from a whole-grid radius: the tiles'
    #: declarations take a while on a loaded machine (measured: up to 0.3 s each).
    burst: int = 16
    declared: dict = field(default_factory=dict)
    declares: int = 0
    undeclares: int = 0
    _kept_at: dict = field(default_factory=dict)
    _done: tuple | None = None  # (x, y, radius covered, time) of the last wanted set
    _below_all_at: float | None = None  # since when the radius is below ALL's, under ALL
    _heard: tuple | None = None  # (settled set, x, y, radius) of the last heard_radius

    def __post_init__(self) -> None:
        for name in ("hysteresis_m", "linger_s", "settle_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: must be finite and >= 0, got {v!r}")

    def adopt(self, sub, at: float) -> None:
        """Subscription ``sub`` was declared at ``at`` (s) by the caller itself (the wildcard
        of the start, declared before the clock of ``now`` began: ``at`` may be -inf)."""
        if sub not in self.declared:
            self.declares += 1
        self.declared[sub] = float(at)
        self._kept_at[sub] = float(at)

    def pending(self, sub) -> None:
        """Subscription ``sub`` (just returned by ``update``) is being declared: not heard
        until ``confirm``."""
        if sub in self.declared:
            self.declared[sub] = math.inf

    def confirm(self, sub, at: float) -> None:
        """Subscription ``sub`` was declared at ``at`` (s), if it is still wanted."""
        if sub in self.declared:
            self.declared[sub] = float(at)

    def leave_all_early(self) -> None:
        """The radius is known to be bounded from before the clock began (a bootstrap from
        the beacons): ``ALL`` is left as soon as the wanted tiles are heard, without the
        ``linger_s`` below the grid's radius."""
        if ALL in self.declared:
            self._below_all_at = -math.inf

    def restart(self, at: float) -> None:
        """The caller's clock was replaced (the fleet's start became known) at ``at`` (s on the
        new clock): what was declared and confirmed before counts as declared before the
        clock began (as ``adopt`` with -inf: heard from then on), pending declarations stay
        pending, and the memories of times on the old clock are reset."""
        for sub, t in self.declared.items():
            if math.isfinite(t):
                self.declared[sub] = -math.inf
            self._kept_at[sub] = float(at)
        if self._below_all_at is not None:
            self._below_all_at = -math.inf
        self._done = None
        self._heard = None

    def settled(self, now: float) -> set:
        """Subscriptions declared at least ``settle_s`` before ``now``."""
        return {k for k, at in self.declared.items() if now - at >= self.settle_s}

    def heard_radius(self, now: float, point) -> float:
        """Radius (m) around ``point`` within which every grid tile is on a settled
        subscription (inf with a settled ``ALL``). For the same settled set and a point within
        ``REUSE_M`` of the last one computed, that one less the distance moved (a lower bound:
        what the certificate needs), without another pass over the grid."""
        settled = frozenset(self.settled(now))
        if ALL in settled:
            return math.inf
        px, py = float(point[0]), float(point[1])
        held = self._heard
        if held is not None and held[0] == settled:
            moved = math.hypot(px - held[1], py - held[2])
            if moved <= REUSE_M:
                return held[3] - moved
        r = self.grid.covered_radius((px, py), settled)
        self._heard = (settled, px, py, r)
        return r

    def update(self, now: float, point, radius: float) -> tuple[list, list]:
        """Want every tile within ``radius`` (m; inf: ``ALL``) of ``point`` at ``now``;
        returns (to declare, to undeclare).

        The wanted set is computed for ``radius`` plus a quarter of the hysteresis and kept
        while the disk asked for stays inside that one (no pass over the grid for most steps;
        under ``ALL`` after ``leave_all_early``, every time, so that it goes once the tiles
        are heard).
        ``ALL`` is taken at once when the wanted tiles are the whole grid, and left only after
        the radius has stayed below that for ``linger_s`` and every wanted tile has settled,
        so that nothing heard is lost in the switch and a radius about the grid's size does
        not swap ALL and every tile back and forth."""
        px, py = float(point[0]), float(point[1])
        done = self._done
        if (done is not None and math.isfinite(radius) and now - done[3] < 0.5 * self.linger_s
                and radius + math.hypot(px - done[0], py - done[1]) <= done[2]
                and not (ALL in self.declared and self._below_all_at == -math.inf)):
            return [], []  # (after ``leave_all_early``: look every time whether ALL may go)
        slack = 0.25 * self.hysteresis_m
        if not math.isfinite(radius):
            want: set = {ALL}
            keep: set = {ALL}
        else:
            want = self.grid.tiles_near((px, py), radius + slack)
            keep = self.grid.tiles_near(
                (px, py), radius * (1.0 + self.hysteresis_rel) + self.hysteresis_m)
        if ALL in want or len(want) == self.grid.count:
            want, keep = {ALL}, {ALL}
            self._below_all_at = None
        elif ALL in self.declared:
            if self._below_all_at is None:
                self._below_all_at = now
            if now - self._below_all_at < self.linger_s:  # not yet: stay on ALL
                keep = keep | {ALL}
                want = {ALL}
        self._done = (px, py, radius + slack if math.isfinite(radius) else math.inf, now)
        add = sorted((k for k in want if k not in self.declared), key=str)
        if len(add) > self.burst and ALL not in self.declared:
            add.insert(0, ALL)
            keep = keep | {ALL}
            self._below_all_at = now
        for k in add:
            self.declared[k] = now
            self.declares += 1
        for k in self.declared:
            if k in keep or k in want:
                self._kept_at[k] = now
        settled = self.settled(now)
        remove = []
        for k in list(self.declared):
            if k in keep:
                continue
            if k == ALL:  # its linger was the stay below (``_below_all_at``): only the tiles
                if not all(t in settled for t in want):  # must be heard first
                    continue
            elif now - self._kept_at.get(k, now) < self.linger_s:
                continue
            remove.append(k)
        for k in remove:
            del self.declared[k]
            self._kept_at.pop(k, None)
            self.undeclares += 1
        return add, remove
