"""Local gossip of one agent process: tiled state keys, the 1 Hz beacon, the certificate.

Pure (no Zenoh, no clock: times are the agent's clock, s, given by the caller; ``swarm.runtime``
declares what this module asks for). docs/fleet.md ("Local gossip") describes the scheme:

- the agent publishes its state under the tile of its point P (``state_key``) and a beacon
  (``wire.Beacon``: P, r_i, w_i) about once a second (``beacon_message``) on a key every agent
  subscribes to;
- it subscribes to the tiles meeting the disk of radius ``needed * factor + margin`` around P
  (``TileSubscriptions``, with hysteresis), where ``needed`` is the largest radius the steps'
  certificates needed over the last second (``swarm.locality.certify``) and the margin is how far two robots close
  within the staleness window, ``2 v_P window_s``; the whole fleet (``tiles.ALL``) at the start
  and whenever nothing bounds the cell;
- after every step (``certify_step``) it checks that every live robot it did not hear is
  farther than ``needed``: a robot not heard is beyond the settled tiles' radius (its state
  would have arrived), and beyond its beacon's distance less what it can have moved since
  (``v_P`` times the beacon's age plus the window). A step that fails is counted
  (``stats.uncertified_steps``); the runtime then holds the robot for that step and the
  subscription widens at once.
- a host of many agents (``swarm.host``) also turns on two options (``GossipParams``):
  ``bootstrap``, a first subscribed radius from the beacons of every live robot (the cell of P
  among the beacons' points, its D_i, plus twice how far a robot can have moved since its
  beacon), so that an agent starts on tiles instead of the wildcard (``bootstrap``); and
  ``drop_far``, which drops at the screen every state whose point lies beyond the subscribed
  radius of the agent's last point, even while a wider subscription (the wildcard) is still
  declared (``keep_near``). The certificate then counts as heard no more than that radius less
  how far P moved since (``screen_heard``). One agent per process (``swarm agent``) keeps both
  off.
- with a radio of known range R (``range_m``), a step whose cell needs more than the radio can
  reach (R less the motion margin) follows the limited-range law instead (``step_law``,
  ``swarm.locality.range_step``): the cell cut at the radius whose bound is what was heard,
  certified from the robots heard, counted in ``stats.range_cut_steps``; ``range_law = "hold"``
  keeps the former rule (uncertified and held).

Rejections (counted in the node's ``RejectionLog``, as ``rej_<reason>`` in the status): a state
whose key's tile is not the tile of its point (``bad_tile``); a beacon on a bad key or that
does not decode (``beacon_<reason>``), or that is implausible (``beacon_radius``,
``beacon_outside_workspace``, ``beacon_weight_bound``, ``beacon_unknown_id``), or a replay
(``beacon_replay``).
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable
from collections.abc import Set as AbstractSet
from dataclasses import dataclass, field

import numpy as np

from . import keys, wire
from .agent import Agent, AgentState, Neighbour, NeighbourArrays, StepResult
from .geometry import Cell, build_cell, cell_locality_radius
from .locality import (
    HEARD_FACTOR,
    NEEDED_MEMORY_S,
    RANGE_LAWS,
    Certificate,
    FleetBounds,
    Foresight,
    RangeStep,
    certify,
    range_step,
)
from .plausibility import PeerBounds
from .ratelog import RejectionLog
from .tiles import ALL, TileGrid, TileSubscriptions

log = logging.getLogger(__name__)

#: Default tile side (m).
TILE_M = 1.0
#: Seconds between two beacons of one agent.
BEACON_PERIOD_S = 1.0
#: A beacon older than this (s) is forgotten (its robot is then bounded by the tiles alone).
BEACON_TIMEOUT_S = 5.0
#: A neighbour bounding the cell without a state for this fraction of the neighbour timeout is
#: silent: the subscription widens ahead to what the cell will need once it times out.
SILENT_AHEAD = 0.5


@dataclass(frozen=True)
class GossipParams:
    """tile_m (m): tile side, the same for the whole fleet; factor: subscribed over needed
    radius; window_s (s): staleness window (a declaration's and a delivery's delay), giving the
    motion margin; linger_s (s): how long a tile stays declared beyond the hysteresis radius;
    hysteresis_m (m; None: half a tile)."""

    tile_m: float = TILE_M
    factor: float = HEARD_FACTOR
    window_s: float = 0.25
    linger_s: float = 2.0
    hysteresis_m: float | None = None
    #: A first subscribed radius from the beacons (``TileGossip.bootstrap``), not the wildcard.
    bootstrap: bool = False
    #: Drop at the screen the states from beyond the subscribed radius (``keep_near``).
    drop_far: bool = False

    def __post_init__(self) -> None:
        for name in ("tile_m", "factor", "window_s", "linger_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"gossip.{name}: must be a finite number >= 0, got {v!r}")
        if not self.tile_m > 0 or self.factor < 1.0:
            raise ValueError(f"gossip: tile_m must be > 0 and factor >= 1, got {self.tile_m!r}, "
                             f"{self.factor!r}")


@dataclass
class GossipStats:
    """Counters of local gossip (reported in the agent's status)."""

    uncertified_steps: int = 0
    certified_steps: int = 0
    range_cut_steps: int = 0  # certified steps of the limited-range law (the cell cut)
    beacons_accepted: int = 0
    states_in_tiles: int = 0  # tiled states whose tile matched their point
    needed_max: float = 0.0  # the largest finite radius a certificate needed (m)
    far_dropped: int = 0  # states dropped at the screen: beyond the subscribed radius
    bootstrap_m: float = -1.0  # the last radius the beacons bootstrapped (m; -1: none)


@dataclass(frozen=True, slots=True)
class HeardBeacon:
    """A peer's newest accepted beacon and when it arrived (agent clock, s)."""

    beacon: wire.Beacon
    received: float


@dataclass
class TileGossip:
    """Local gossip of agent ``agent`` in fleet ``fleet`` (see the module docstring)."""

    fleet: str
    agent: Agent
    bounds: PeerBounds
    rejections: RejectionLog
    params: GossipParams = field(default_factory=GossipParams)
    stats: GossipStats = field(default_factory=GossipStats)
    #: A known radio range (m; the emulated ``[network] range_m``): no robot farther is heard,
    #: whatever the tiles (None: unlimited).
    range_m: float | None = None
    #: What a step that needs more than the range does: "cut" or "hold" (``locality.RANGE_LAWS``).
    range_law: str = "cut"

    def __post_init__(self) -> None:
        keys.check_fleet(self.fleet)
        if self.range_law not in RANGE_LAWS:
            raise ValueError(f"range_law: expected one of {', '.join(RANGE_LAWS)}, "
                             f"got {self.range_law!r}")
        self.id = self.agent.id
        xmin, ymin, xmax, ymax = self.agent.ws.bounds
        tol = float(self.bounds.tolerance)
        self.grid = TileGrid(float(self.params.tile_m), (xmin - tol, ymin - tol,
                                                         xmax + tol, ymax + tol))
        cp = self.agent.params.control
        #: Fastest the point P moves (m/s): |P'| <= sqrt(v^2 + (l omega)^2).
        self.v_point = math.hypot(cp.v_max, cp.l * cp.omega_max)
        period = self.agent.params.period_s
        hyst = self.params.hysteresis_m
        self.subs = TileSubscriptions(
            self.grid, 0.5 * self.params.tile_m if hyst is None else float(hyst),
            self.params.linger_s, settle_s=2.0 * period + 0.02)
        self.margin = 2.0 * self.v_point * self.params.window_s
        #: The farthest (m) a radio of range R guarantees to have heard every robot: R less
        #: how far two robots close within the staleness window (None: no range).
        self.limit = None if self.range_m is None else max(0.0, float(self.range_m)
                                                           - self.margin)
        self._ranged: RangeStep | None = None  # the last ``step_law`` step
        self.beacons: dict[int, HeardBeacon] = {}
        self._seq = wire.SequenceFilter(stale_s=BEACON_TIMEOUT_S)
        self.radius = math.inf  # the subscribed radius (m): the whole fleet until a step
        #: The selection rule (the lockstep world's too): what the steps want kept heard.
        self.foresight = Foresight(self.margin, float(self.params.factor), NEEDED_MEMORY_S)
        #: ``drop_far``'s disk in force at the screen: (x, y, radius) (m), None: keep all.
        self._near: tuple[float, float, float] | None = None
        #: The disks set (time, x, y, radius), for the radius they let the certificate count.
        self._nears: deque[tuple[float, float, float, float]] = deque()
        self._boot_seen: tuple | None = None  # the inputs of the last ``bootstrap``

    # -- keys -------------------------------------------------------------------------------

    def state_key(self, point) -> str:
        """Key of this agent's state at point P: the tile of P (the plain key off the grid)."""
        try:
            return keys.state_key(self.fleet, self.id, self.grid.tile_of(point))
        except (ValueError, OverflowError):  # a point this far out (or not finite): nobody's
            return keys.topic(self.fleet, self.id, "state")  # tiles; the plain key routes

    def subscription_key(self, sub) -> str:
        """The key expression of a subscription (a tile or ``ALL``)."""
        return keys.every(self.fleet, "state") if sub == ALL else keys.tile_states(self.fleet, sub)

    # -- incoming ---------------------------------------------------------------------------

    def check_tile(self, key: str, msg):
        """``msg`` (a screened state) if the tile of ``key`` is that of its point, else None
        with ``bad_tile`` counted (a plain key passes: the all-to-all form). Other messages pass."""
        if not isinstance(msg, wire.State):
            return msg
        tile = keys.state_tile(key)
        if tile is None:
            return msg
        if tile != self.grid.tile_of(msg.point):
            self.rejections.reject("bad_tile", f"robot {msg.header.id}: point {msg.point} "
                                               f"on tile {tile}")
            return None
        self.stats.states_in_tiles += 1
        return msg

    def keep_near(self, msg):
        """``msg`` unless it is a state whose point lies beyond ``drop_far``'s disk (what the
        tiles keep, about the agent's last point, ``_set_near``): then None, counted in
        ``stats.far_dropped`` (not a rejection: the robot is merely too far to matter).
        Screened messages only: what the screen rejects is counted before."""
        near = self._near
        if near is None or not isinstance(msg, wire.State):
            return msg
        dx, dy = msg.point[0] - near[0], msg.point[1] - near[1]
        if dx * dx + dy * dy > near[2] * near[2]:
            self.stats.far_dropped += 1
            return None
        return msg

    def _set_near(self, now: float, point) -> None:
        """``drop_far``: screen from now on against the disk about ``point`` within which the
        tiles keep their subscriptions (``TileSubscriptions``: the subscribed radius plus 20 %
        and half a tile), so that the screen drops nothing the tiles would deliver and a cell
        that breathes keeps its robots (none while the radius is unbounded). A disk of the
        subscribed radius plus half a tile held 228 steps (uncertified) in a scale-200 fleet
        where the baseline held 18 (docs/fleet.md)."""
        if not self.params.drop_far:
            return
        x, y = float(point[0]), float(point[1])
        subs = self.subs
        r = float(self.radius) * (1.0 + subs.hysteresis_rel) + float(subs.hysteresis_m)
        self._near = (x, y, r) if math.isfinite(r) else None
        held = self._nears
        if held and held[-1][1:] == (x, y, r):
            return
        held.append((float(now), x, y, r))
        settle = self.subs.settle_s
        while len(held) > 1 and held[1][0] <= now - settle:
            held.popleft()

    def screen_heard(self, now: float, point) -> float:
        """The radius (m) about ``point`` within which ``drop_far`` kept every robot's newest
        state: the least, over the disks in force within the last ``settle_s`` (a robot's
        next state arrives within it, as for a tile), of the disk's radius less the distance
        from its centre; inf without ``drop_far`` or with no disk set."""
        px, py = float(point[0]), float(point[1])
        settle = self.subs.settle_s
        best = math.inf
        held = self._nears
        for k, (_t, x, y, r) in enumerate(held):
            if k + 1 < len(held) and held[k + 1][0] <= now - settle:
                continue  # replaced before the window
            if math.isfinite(r):
                best = min(best, r - math.hypot(px - x, py - y))
        return best

    def screen_beacon(self, key: str, payload, wall_now: float) -> wire.Beacon | None:
        """A received beacon, validated and bounded, or None with the rejection counted."""
        try:
            msg = wire.decode_sample(key, payload, self.fleet, "beacon", wall_now,
                                     self.bounds.roster)
        except wire.WireError as exc:
            self.rejections.reject(f"beacon_{exc.reason}", f"on {str(key)[:80]}")
            return None
        reason = self.implausible(msg)
        if reason is not None:
            self.rejections.reject(f"beacon_{reason}", f"from robot {msg.header.id}")
            return None
        return msg

    def implausible(self, msg: wire.Beacon) -> str | None:
        """The bound a beacon breaks (those of a state's point, radius and weight), or None."""
        b = self.bounds
        if b.roster is not None and msg.header.id not in b.roster:
            return "unknown_id"
        if msg.radius > b.r_max:
            return "radius"
        if b.outside(msg.point) > b.tolerance:
            return "outside_workspace"
        if abs(msg.weight - b.initial_weight) > b.weight_span:
            return "weight_bound"
        return None

    def ingest_beacons(self, items) -> None:
        """Store screened beacons ((key, Beacon or None, arrival time)), newest per robot."""
        for _key, msg, at in items:
            if not isinstance(msg, wire.Beacon) or msg.header.id == self.id:
                continue
            if not self._seq.accept(msg, at):
                self.rejections.reject("beacon_replay", f"robot {msg.header.id}")
                continue
            self.beacons[msg.header.id] = HeardBeacon(msg, float(at))
            self.stats.beacons_accepted += 1

    def restart(self, now: float, beacons=()) -> None:
        """The agent's clock was replaced at ``now`` (s, the new clock; the fleet's start became
        known): ``beacons`` ((key, Beacon, arrival) heard before) are kept as heard at
        min(now, 0), since robots are held before scenario time 0 (an older arrival would
        only understate their motion); the subscriptions and ``drop_far``'s disks declared
        before count as declared before the clock began (``TileSubscriptions.restart``)."""
        at = min(float(now), 0.0)
        self.ingest_beacons([(k, m, at) for k, m, _ in beacons])
        self.subs.restart(now)
        if self._near is not None:
            self._nears = deque([(-math.inf, *self._near)])
        else:
            self._nears.clear()

    @property
    def bounded(self) -> bool:
        """Whether a step's certificate has set the subscribed radius already."""
        return self.stats.certified_steps + self.stats.uncertified_steps > 0

    def bootstrap(self, now: float, point, r_i: float, w_i: float,
                  alive: AbstractSet[int], beacons=None, held_s: float | None = None) -> float:
        """A first subscribed radius (m) from the beacons, before any step has bounded the
        cell: the cell of ``point`` (own radius r_i m, weight w_i m^2) among the beacons'
        points, radii and weights; its D_i (``cell_locality_radius``) plus 2 s, s = v_P (the
        oldest beacon's age + a period + the window) the farthest a robot can have moved from
        its beacon by the next step; then the subscription's factor and margin as a step's
        certificate would set them. It is only where to start: the first step's certificate
        decides (and holds and widens if it was short). inf (the wildcard stays) when a live
        robot (``alive``) has no beacon, or the cell is empty or unbounded.

        ``beacons``: (Beacon, age s) pairs (default: the fresh ones heard, aged at ``now``);
        ``held_s``: the age to give every beacon instead (robots held before the start: 0).
        Sets ``radius`` and ``drop_far``'s disk when finite, and lets the wildcard go as soon
        as the tiles are heard (``TileSubscriptions.leave_all_early``)."""
        if beacons is None:
            beacons = [(hb.beacon, max(0.0, now - hb.received)) for hb in self.beacons.values()
                       if now - hb.received <= BEACON_TIMEOUT_S]
        # Only live robots' beacons: a robot left out makes the cell larger (safe), one that
        # is gone would make it smaller than the step's.
        got = {b.header.id: (b, age if held_s is None else held_s) for b, age in beacons
               if b.header.id != self.id and b.header.id in alive}
        if any(j != self.id and j not in got for j in alive):
            return math.inf
        key = (len(got), tuple(sorted(got)))  # robots held: P moves by its noise alone
        if key == self._boot_seen and math.isfinite(self.radius):
            return self.radius
        self._boot_seen = key
        ids = sorted(got)
        p = np.array([point, *(got[j][0].point for j in ids)], dtype=float)
        r = np.array([r_i, *(got[j][0].radius for j in ids)], dtype=float)
        w = np.array([w_i, *(got[j][0].weight for j in ids)], dtype=float)
        cell = build_cell(0, p, r, w, self.agent.ws)
        if cell.is_empty:
            return math.inf
        r_max = float(self.bounds.r_max) if math.isfinite(self.bounds.r_max) else 0.0
        reach = cell_locality_radius(cell, r_i, max(r_max, float(r.max())), float(w.max()))
        if not math.isfinite(reach):
            return math.inf
        oldest = max((age for _, age in got.values()), default=0.0)
        spread = self.v_point * (oldest + self.agent.params.period_s + self.params.window_s)
        needed = reach + 2.0 * spread
        self.radius = needed * self.params.factor + self.margin
        self.stats.bootstrap_m = float(self.radius)
        self._set_near(now, point)
        self.subs.leave_all_early()
        return self.radius

    def robot_gone(self, robot: int) -> None:
        """Robot ``robot``'s liveliness token went: forget its beacon."""
        self.beacons.pop(int(robot), None)
        self._seq.forget("beacon", int(robot))

    # -- outgoing ---------------------------------------------------------------------------

    def beacon_message(self, header: wire.Header, point, radius: float,
                       weight: float) -> tuple[str, bytes]:
        """The beacon to publish: P (m), r_i (m), w_i (m^2)."""
        msg = wire.Beacon(header, (float(point[0]), float(point[1])), float(radius),
                          float(weight))
        return keys.topic(self.fleet, self.id, "beacon"), wire.encode(msg)

    # -- every step -------------------------------------------------------------------------

    def fleet_bounds(self, now: float, heard: list[Neighbour], r_i: float,
                     w_i: float) -> FleetBounds:
        """r_max, w_max over the robots heard, the fresh beacons and this one; r_max is the
        acceptance bound of a radius where that is finite."""
        radii = [r_i, *(nb.radius for nb in heard)]
        weights = [w_i, *(nb.weight for nb in heard)]
        for hb in self.beacons.values():
            if now - hb.received <= BEACON_TIMEOUT_S:
                radii.append(hb.beacon.radius)
                weights.append(hb.beacon.weight)
        r_max = float(self.bounds.r_max) if math.isfinite(self.bounds.r_max) else max(radii)
        return FleetBounds(max(r_max, max(radii)), max(weights))

    def unheard_bound(self, now: float, point, heard: set[int],
                      alive: AbstractSet[int]) -> float:
        """The distance (m) from ``point`` within which no live robot can be that was not
        heard: for each robot alive (token) or with a fresh beacon, not in ``heard``, the
        larger of the settled tiles' radius (at most the radio range and ``screen_heard``,
        what ``drop_far`` kept) and its beacon's distance less its possible motion; inf when
        there is none."""
        tiles = min(self.subs.heard_radius(now, point), self.screen_heard(now, point))
        if self.limit is not None:
            tiles = min(tiles, self.limit)
        px, py = float(point[0]), float(point[1])
        candidates = set(alive) | {j for j, hb in self.beacons.items()
                                   if now - hb.received <= BEACON_TIMEOUT_S}
        best = math.inf
        for j in candidates:
            if j == self.id or j in heard:
                continue
            lb = tiles
            hb = self.beacons.get(j)
            if hb is not None:
                age = max(0.0, now - hb.received) + self.params.window_s
                d = math.hypot(hb.beacon.point[0] - px, hb.beacon.point[1] - py)
                lb = max(lb, d - self.v_point * age)
            best = min(best, lb)
        return best

    def certify_step(self, before: AgentState, result: StepResult, neighbours: list[Neighbour],
                     r_i: float, now: float, alive: AbstractSet[int]) -> Certificate:
        """Certify a step of this agent at ``now`` from state ``before``, on ``neighbours``
        (what it used; obstacle rows are skipped), own radius r_i (m), ``alive``: the robots
        whose liveliness token is up. Counts an uncertified step and sets the next
        subscribed radius."""
        ranged, self._ranged = self._ranged, None
        if ranged is not None and ranged.result is result:  # certified by ``step_law``
            cert, wanted = ranged.certificate, ranged.wanted
            if cert.certified and ranged.cut_m is not None:
                self.stats.range_cut_steps += 1
            used = [nb for nb in neighbours if not math.isnan(nb.weight)]
            bounds = self.fleet_bounds(now, used, r_i, float(before.weight.w))
        else:
            used, bounds, heard = self._heard(now, neighbours, r_i, before, result.point, alive)
            cert = certify(self.agent, before, result, self._rows(used, result), r_i, now,
                           bounds, heard)
            wanted = cert.needed
        if cert.certified:
            self.stats.certified_steps += 1
        else:
            self.stats.uncertified_steps += 1
            if self.stats.uncertified_steps <= 5:
                log.info("uncertified step at t %.2f s: needed %.3f m, heard %.3f m (tiles "
                         "%.3f m, subscribed %.3f m)", now, cert.needed, heard,
                         self.subs.heard_radius(now, result.point), self.radius)
        if math.isfinite(cert.needed):
            self.stats.needed_max = max(self.stats.needed_max, cert.needed)
        # What the step wants kept heard (``Foresight``: the need, an empty cell's witnesses,
        # the next fallback's bound, the growth), the largest over the last second; ahead of a
        # silent neighbour's timeout, what the cell will need without it; with a range, no
        # wider than the radio reaches (a cut cell needed more than that).
        self.foresight.want(self.agent, before, result,
                            lambda: NeighbourArrays.from_neighbours(used), r_i, now, bounds,
                            wanted, self._ahead(now, neighbours, result, r_i, before),
                            math.inf if self.range_m is None else float(self.range_m))
        self.radius = self.foresight.radius()
        self._set_near(now, result.point)
        return cert

    def _ahead(self, now: float, neighbours: list[Neighbour], result: StepResult, r_i: float,
               before: AgentState) -> float:
        """The radius (m) the cell will need once its silent bounding neighbours (no state for
        more than ``SILENT_AHEAD`` of the neighbour timeout: partitioned, frozen, or lost) time
        out, so that the subscription is wide before the cell grows (a declaration takes a
        few periods to settle); 0 when none is silent. A cell without them that is empty or
        unbounded asks for everyone (inf)."""
        cell = result.cell
        if not isinstance(cell, Cell) or not neighbours:
            return 0.0
        timeout = self.agent.params.neighbour_timeout_s
        bounding = set(result.state.cell_neighbours)
        silent = {nb.id for nb in neighbours if nb.id in bounding and not math.isnan(nb.weight)
                  and now - nb.stamp > SILENT_AHEAD * timeout}
        if not silent:
            return 0.0
        kept = [nb for nb in neighbours if nb.id not in silent and not math.isnan(nb.weight)
                and now - nb.stamp <= timeout]
        p = np.array([result.point, *(nb.position for nb in kept)], dtype=float)
        r = np.array([r_i, *(nb.radius for nb in kept)], dtype=float)
        w = np.array([float(before.weight.w), *(nb.weight for nb in kept)], dtype=float)
        without = build_cell(0, p, r, w, self.agent.ws)
        if without.is_empty:
            return math.inf
        bounds = self.fleet_bounds(now, kept, r_i, float(before.weight.w))
        return cell_locality_radius(without, r_i, bounds.r_max,
                                    max(bounds.w_max, float(before.weight.w)))

    @staticmethod
    def _rows(used: list[Neighbour], result: StepResult) -> NeighbourArrays:
        """The rows the certificate needs: only an empty cell's fallback reads them
        (``locality.cell_radius``)."""
        return NeighbourArrays.from_neighbours(used if result.cell is None else [])

    def _heard(self, now: float, neighbours: list[Neighbour], r_i: float, before: AgentState,
               point, alive: AbstractSet[int]) -> tuple[list[Neighbour], FleetBounds, float]:
        """The generator rows among ``neighbours`` (obstacle rows skipped), the fleet bounds
        and the radius (m) around ``point`` within which every robot was heard."""
        used = [nb for nb in neighbours if not math.isnan(nb.weight)]
        bounds = self.fleet_bounds(now, used, r_i, float(before.weight.w))
        return used, bounds, self.unheard_bound(now, point, {nb.id for nb in used}, alive)

    def step_law(self, step: Callable[[float | None], StepResult], before: AgentState,
                 neighbours: list[Neighbour], r_i: float, now: float,
                 alive: Callable[[], set[int]]) -> StepResult:
        """The step to take (``AgentNode.step_law``): the paper's, or with a known range the
        limited-range law's (``locality.range_step``); ``certify_step`` then takes its
        certificate. ``alive()``: the robots whose liveliness token is up."""
        first = step(None)
        if self.range_m is None or self.range_law != "cut":
            return first
        used, bounds, heard = self._heard(now, neighbours, r_i, before, first.point, alive())
        ranged = range_step(self.agent, before, lambda cut: first if cut is None else step(cut),
                            lambda res: self._rows(used, res), r_i, now, bounds, heard,
                            self.limit)
        self._ranged = ranged
        return ranged.result

    def subscriptions(self, now: float, point) -> tuple[list, list]:
        """(to declare, to undeclare) for P at ``now`` and the radius the last step set,
        widened as far as a fresh beacon's radius or weight above the bounds that step assumed
        requires (``Foresight.beyond``)."""
        extra = 0.0
        for hb in self.beacons.values():
            if now - hb.received <= BEACON_TIMEOUT_S:
                extra = max(extra, self.foresight.beyond(hb.beacon.radius, hb.beacon.weight))
        return self.subs.update(now, point, self.radius + extra)

    def status_values(self) -> dict[str, float | int]:
        """Local gossip's figures for the status message."""
        s = self.stats
        return {"uncertified_steps": s.uncertified_steps, "range_cut_steps": s.range_cut_steps,
                "tiles": len(self.subs.declared),
                "tile_declares": self.subs.declares,
                "subscribed_radius_m": float(self.radius) if math.isfinite(self.radius) else -1.0,
                **({"far_dropped": s.far_dropped} if self.params.drop_far else {}),
                **({"bootstrap_m": s.bootstrap_m} if self.params.bootstrap else {})}

