"""One control step of one robot: the whole algorithm of the paper, pure and clock-free.

Lockstep simulation, agent processes and hardware all call ``Agent.step``; nothing else decides a
command. ``Agent.step_table`` is the same step on the columnar ``NeighbourArrays`` (what the
lockstep world passes, one per control step for the whole fleet); ``step`` converts its list of
``Neighbour`` to one. The geometric part (steps 3 and 5) runs as one compiled call,
``_cell_and_command``, whose arguments come in groups (``Site``, ``NeighbourColumns``,
``Freshness``, ``tracing.TraceSettings``, ``control.Pose``, ``control.CommandConstants``) and whose
result is a ``CellAndCommand``.

Per step, for robot i with measured pose (x, y, th) and measured twist (v, omega):

1. P = (x + l cos th, y + l sin th) is the generator point of the cell and the controlled point
   (eq. 14). The measured twist (v, omega) is what the wheels executed over the last step; mapped
   with the heading at which that step's command was issued, pdot = R(th) (v, l omega) is P's
   velocity at the same instant as the command.
2. Estimator (eqs. 10-13, 23-29): the sample pairs that pdot with y = -u / Kp, u the velocity of P
   commanded over the same step (equal to P - C of eq. 24 when no limit or filter shortened it), so
   y and pdot belong to the same instant and point. An axis whose commanded speed is below
   ``min_excitation`` is not updated (A = 0 carries no information, and measurement noise alone
   would drive theta to 0).
3. Neighbours older than ``neighbour_timeout_s`` leave the computation; the GPVD cell of P among
   the others' generator points, uncertainty radii and weights (eq. 1). A row of weight
   ``OBSTACLE_WEIGHT`` (a robot known only as an obstacle) is no generator: only the safety
   filter of step 5 sees it.
4. Weight (eqs. 30-31) from what was published this step (own delta before the updates, the
   neighbours' deltas): N_i = the neighbours whose constraint bounded i's last cell, plus those
   that report i among theirs, so that N is symmetric and sum_i w_i is conserved (eq. 38).
5. Control (eqs. 9, 14-15): u = Kp (C - P) toward the mass centroid C (eq. 5), the safety filter
   (``swarm.safety``, unless ``[safety] enabled = false``) with rho = l + r_robot against the
   others' disks (their radii bounded by ``AgentParams.r_max``, grown by their age times P's top
   speed) and the workspace's edges (moved in by the own r_i), saturation keeping the direction
   of P's motion.
   An empty cell falls back to the centroid of the robot's power cell (r = 0), then of its
   ordinary Voronoi cell, which always exists and contains P: overlapping robots move apart and
   their guaranteed cells reappear. A site outside its own cell simply moves toward the centroid.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, TypeAlias, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .arrays import FloatMatrix, FloatVector, IntVector
from .config import DEFAULT_ESTIMATOR
from .control import (
    Command,
    CommandConstants,
    CommandValues,
    ControlParams,
    Point,
    Pose,
    Walls,
    _command_core,
    command_constants,
    walls_of,
)
from .estimation import Measurement, make_estimator
from .estimation.model import new_frozen
from .geometry import Cell, Workspace, cut_workspace
from .geometry.cell import build_settings, unpack
from .geometry.tracing import EMPTY, OK, PackedCell, TraceSettings, build, pack
from .kernels import njit
from .rooms import (
    CELL_KINDS,
    RoomCell,
    clipped_room_cell,
    geodesic_room_cell,
    room_cell,
    room_geometry,
    target_of,
)
from .safety import (
    SafetyConstants,
    SafetyParams,
    _obstacle_rows,
    safety_constants,
    with_delays,
)
from .weights import WeightParams, WeightState, mass_gain, neighbour_deltas, weight_advance, weight_delta

Pieces: TypeAlias = Sequence[tuple[float, float, float, float]]
"""The drive's timeline of ``Agent.step_table``: (duration s, u_x m/s, u_y m/s, heading rad)."""


@dataclass(frozen=True)
class AgentParams:
    """Parameters of one agent: control (eqs. 9, 14), weight law (eq. 31), estimator (eq. 13).

    estimator: "wls" (the default, ``swarm.config.DEFAULT_ESTIMATOR``), "hnn" (the paper's),
    "base" or "explicit" (``swarm.estimation.make_estimator``) with optional overrides
    ``estimator_params`` (a dict or a params object). min_excitation (m/s): commanded
    speed of P below which an axis of the estimator is not updated. neighbour_timeout_s (s):
    neighbour information older than this is dropped. period_s (s): the control period, the
    horizon over which a command holds (the safety filter's look-ahead). r_max (m): the largest
    uncertainty radius of a neighbour the safety filter believes; a larger (or non-finite)
    radius counts as r_max, a negative one as 0. Default 1 m, the bridge's default bound on the
    radius it publishes; set it to the fleet's bound (the node rejects larger radii, the filter
    must be safe without that). safety: the barrier filter's ``[safety]`` settings
    (``swarm.safety``); a gain above 1 / period_s acts as 1 / period_s (the guarantee's bound).
    """

    control: ControlParams = ControlParams()
    weights: WeightParams = WeightParams()
    estimator: str = DEFAULT_ESTIMATOR
    estimator_params: Any = None
    min_excitation: float = 1e-3
    neighbour_timeout_s: float = 1.0
    period_s: float = 0.05
    r_max: float = 1.0
    safety: SafetyParams = SafetyParams()
    #: In a workspace with obstacles: "geodesic" cells and the geodesic gradient law, or the
    #: "clipped" Euclidean cells (the baseline), ``swarm.rooms``; unused without obstacles.
    cells: str = "geodesic"

    def __post_init__(self) -> None:
        if self.cells not in CELL_KINDS:
            raise ValueError(f"cells: expected one of {', '.join(CELL_KINDS)}, got {self.cells!r}")
        if not (math.isfinite(self.period_s) and self.period_s > 0):
            raise ValueError(f"period_s: must be > 0, got {self.period_s!r}")
        if not (math.isfinite(self.min_excitation) and self.min_excitation >= 0):
            raise ValueError(f"min_excitation: must be >= 0, got {self.min_excitation!r}")
        if not (math.isfinite(self.neighbour_timeout_s) and self.neighbour_timeout_s > 0):
            raise ValueError(f"neighbour_timeout_s: must be > 0, got {self.neighbour_timeout_s!r}")
        if not self.r_max >= 0:  # inf allowed: no bound beyond the guard's own
            raise ValueError(f"r_max: must be >= 0, got {self.r_max!r}")
        if not isinstance(self.safety, SafetyParams):
            raise ValueError(f"safety: expected SafetyParams, got {type(self.safety).__name__}")


@dataclass(frozen=True)
class Neighbour:
    """What robot i knows of robot j: generator point P_j (m), uncertainty radius r_j (m), weight
    w_j (m^2), delta_j (m^2, eq. 30), the time of that information (s) and the ids bounding j's
    cell (for a symmetric N_i)."""

    id: int
    position: tuple[float, float]
    radius: float
    weight: float
    delta: float
    stamp: float
    neighbours: tuple[int, ...] = ()


#: The weight of a neighbour known only as an obstacle: the safety filter keeps clear of its
#: disk, but it is no generator of the cell and takes no part in the weight exchange (a robot
#: whose messages are rejected for their clock alone, ``swarm.node.OffClock``, or one that fell
#: silent, ``swarm.node.AgentNode.silent_peers``).
OBSTACLE_WEIGHT = math.nan

#: The neighbours' columns as the compiled step takes them (``NeighbourArrays.columns``):
#: (ids, positions (n, 2) m, radii m, weights m^2, deltas m^2, stamps s, offsets, reported).
NeighbourColumns: TypeAlias = tuple[IntVector, FloatMatrix, FloatVector, FloatVector, FloatVector,
                                    FloatVector, IntVector, IntVector]


class NeighbourArrays:
    """What robot i knows of its neighbours, in arrays: what ``Agent.step_table`` reads (row k is
    one ``Neighbour``).

    ids (n,) int; positions (n, 2) m; radii (n,) m; weights (n,) m^2; deltas (n,) m^2;
    stamps (n,) s; row k's published neighbour ids are ``reported[offsets[k]:offsets[k + 1]]``;
    ``columns`` all of them as one tuple, in the compiled step's order (``NeighbourColumns``).
    The lockstep world builds one per control step for the whole fleet (own rows are skipped by
    each agent); ``from_neighbours`` converts a list of ``Neighbour``.
    """

    __slots__ = ("ids", "positions", "radii", "weights", "deltas", "stamps", "offsets",
                 "reported", "columns")

    def __init__(self, ids: ArrayLike, positions: ArrayLike, radii: ArrayLike,
                 weights: ArrayLike, deltas: ArrayLike, stamps: ArrayLike,
                 lists: Sequence[Sequence[int]]) -> None:
        """Columns as above; ``lists`` is one sequence of neighbour ids per row."""
        try:
            self.ids = np.asarray(ids, dtype=np.int64).reshape(-1)
            n = len(self.ids)
            self.positions = np.ascontiguousarray(positions, dtype=float).reshape(n, 2)
            self.radii = np.ascontiguousarray(radii, dtype=float).reshape(n)
            self.weights = np.ascontiguousarray(weights, dtype=float).reshape(n)
            self.deltas = np.ascontiguousarray(deltas, dtype=float).reshape(n)
            self.stamps = np.ascontiguousarray(stamps, dtype=float).reshape(n)
            if len(lists) != n:
                raise ValueError
            offsets = np.zeros(n + 1, dtype=np.int64)
            np.cumsum([len(lst) for lst in lists], out=offsets[1:])
            self.offsets = offsets
            self.reported = np.fromiter((j for lst in lists for j in lst), dtype=np.int64,
                                        count=int(offsets[-1]))
        except (TypeError, ValueError):
            raise ValueError("neighbours: expected rows of (id, (x, y), radius, weight, delta, "
                             "stamp, neighbour ids) with numbers") from None
        self.columns: NeighbourColumns = (self.ids, self.positions, self.radii, self.weights,
                                          self.deltas, self.stamps, self.offsets, self.reported)

    @classmethod
    def from_neighbours(cls, neighbours: Iterable[Neighbour]) -> NeighbourArrays:
        """The table of a sequence of ``Neighbour`` (same order)."""
        nbs = list(neighbours)
        return cls([nb.id for nb in nbs], [nb.position for nb in nbs],
                   [nb.radius for nb in nbs], [nb.weight for nb in nbs],
                   [nb.delta for nb in nbs], [nb.stamp for nb in nbs],
                   [nb.neighbours for nb in nbs])

    def take(self, rows: IntVector) -> NeighbourArrays:
        """The table of rows ``rows`` (indices, in that order) of this one, without rebuilding
        the neighbour lists: what one robot of the fleet hears (local gossip)."""
        out: NeighbourArrays = object.__new__(NeighbourArrays)
        out.ids, out.positions = self.ids[rows], self.positions[rows]
        out.radii, out.weights = self.radii[rows], self.weights[rows]
        out.deltas, out.stamps = self.deltas[rows], self.stamps[rows]
        first = self.offsets[rows]
        lengths = self.offsets[rows + 1] - first
        offsets = np.zeros(len(rows) + 1, dtype=np.int64)
        np.cumsum(lengths, out=offsets[1:])
        out.offsets = offsets
        out.reported = self.reported[np.repeat(first - offsets[:-1], lengths)
                                     + np.arange(offsets[-1], dtype=np.int64)]
        out.columns = (out.ids, out.positions, out.radii, out.weights, out.deltas, out.stamps,
                       out.offsets, out.reported)
        return out

    def take_many(self, starts: IntVector, rows: IntVector) -> list[NeighbourArrays]:
        """``take(rows[starts[a]:starts[a + 1]])`` for every a, with one gather per column for
        all of them (each table's columns are slices of it): what every robot of the lockstep
        fleet hears under local gossip, in one pass."""
        ids, positions = self.ids[rows], self.positions[rows]
        radii, weights = self.radii[rows], self.weights[rows]
        deltas, stamps = self.deltas[rows], self.stamps[rows]
        first = self.offsets[rows]
        lengths = self.offsets[rows + 1] - first
        cum = np.zeros(len(rows) + 1, dtype=np.int64)
        np.cumsum(lengths, out=cum[1:])
        reported = self.reported[np.repeat(first - cum[:-1], lengths)
                                 + np.arange(cum[-1], dtype=np.int64)]
        out = []
        for s, e in zip(starts[:-1].tolist(), starts[1:].tolist()):
            t: NeighbourArrays = object.__new__(NeighbourArrays)
            t.ids, t.positions = ids[s:e], positions[s:e]
            t.radii, t.weights, t.deltas, t.stamps = radii[s:e], weights[s:e], deltas[s:e], \
                stamps[s:e]
            t.offsets = cum[s:e + 1] - cum[s]
            t.reported = reported[cum[s]:cum[e]]
            t.columns = (t.ids, t.positions, t.radii, t.weights, t.deltas, t.stamps, t.offsets,
                         t.reported)
            out.append(t)
        return out

    def __len__(self) -> int:
        return len(self.ids)


@dataclass(frozen=True)
class AgentState:
    """Internal state carried from one step to the next."""

    time: float | None
    estimator: Any  # the estimator's own state
    weight: WeightState
    command: tuple[float, float] = (0.0, 0.0)  # velocity of P commanded at the last step (m/s)
    heading: float = 0.0  # measured heading when that command was issued (rad)
    k_hat: tuple[float, float] | None = None  # the estimator's gain output for ``estimator``
    cell_neighbours: tuple[int, ...] = ()  # ids bounding the last cell (the search hint)
    blocked: int = 0  # goal mode: consecutive steps held up by the safety filter
    detour: int = 0  # goal mode: steps left of the keep-right detour (deadlock rule)
    closest: float = math.inf  # goal mode: P's closest distance to the goal (m) since the stall
    stalled: int = 0  # count started: filtered steps since P last got STALL_PROGRESS_M closer


@dataclass(frozen=True)
class StepResult:
    """The command (v m/s, omega rad/s), the new state, and what the step computed."""

    v: float
    omega: float
    state: AgentState
    point: NDArray[np.float64]  # P, the generator point (m)
    cell: Cell | RoomCell | None  # None when the cell is empty
    target: NDArray[np.float64]  # where P is driven (m)
    k_hat: NDArray[np.float64]  # estimated gain per axis (1/s)
    weight: float  # m^2
    delta: float  # m^2
    command: Command
    diagnostics: dict[str, Any] = field(default_factory=dict)


#: Goal mode's deadlock rule (``Agent``): a step is blocked when the safety layer changed the
#: command and P's commanded speed is below BLOCKED_SPEED_RATIO of the nominal one, more than
#: GOAL_TOLERANCE_M (m) from the goal. After DEADLOCK_STEPS blocked steps in a row the robot is
#: deadlocked: its nominal velocity turns DETOUR_ANGLE_RAD to its right (clockwise, the same
#: for every robot: they circle round each other) for DETOUR_STEPS + DETOUR_SPREAD * (id % 4)
#: steps (detours of different lengths break the symmetry of a ring of robots), then the rule
#: starts again. A robot also detours when it stalls: STALL_STEPS filtered steps without getting
#: STALL_PROGRESS_M (m) closer to its goal (under delays the filter's speed swings between
#: braking and free steps, so that the blocked steps are rarely consecutive).
GOAL_TOLERANCE_M = 0.02
BLOCKED_SPEED_RATIO = 0.25
DEADLOCK_STEPS = 10
DETOUR_STEPS = 30
DETOUR_SPREAD = 7
DETOUR_ANGLE_RAD = math.pi / 2
STALL_STEPS = 40
STALL_PROGRESS_M = 0.05


class Agent:
    """The algorithm of one robot ``id`` in workspace ``ws`` under ``density`` (None: uniform).

    ``goal`` (m): goal mode. P is driven to that point (u = Kp (goal - P), eq. 9 with the goal
    for the centroid) through the same safety layer, instead of to its cell's centroid; the
    cell, estimator and weights still run. Symmetric meetings (a swap through one point) can
    hold every robot still in front of another: the deadlock rule above makes each one that
    stays blocked keep right for a while (all the same way, so that they circle round each
    other).
    """

    def __init__(self, id: int, params: AgentParams, ws: Workspace, density: Any = None,
                 goal: tuple[float, float] | None = None) -> None:
        if not isinstance(params, AgentParams):
            raise ValueError(f"params: expected AgentParams, got {type(params).__name__}")
        if not isinstance(ws, Workspace):
            raise ValueError(f"ws: expected a Workspace, got {type(ws).__name__}")
        self._room = room_geometry(ws) if ws.has_obstacles else None
        if self._room is not None and params.cells == "clipped" and density is not None:
            raise ValueError("density: clipped cells (the baseline) support a uniform density "
                             "only; use cells = \"geodesic\"")
        self.id = int(id)
        self.params = params
        self.ws = ws
        self.density = density
        self.goal: tuple[float, float] | None = None
        if goal is not None:
            gx, gy = _finite2("goal", goal)
            self.goal = (gx, gy)
        self.estimator = make_estimator(params.estimator, params.estimator_params)
        self._period = float(params.period_s)
        self._command: CommandConstants = command_constants(params.control, self._period)
        self._kp = self._command[0], self._command[1]
        self._geometry: TraceSettings = build_settings(ws)
        self._walls: Walls = walls_of(ws)
        cp = params.control
        self._safety: SafetyConstants = safety_constants(params.safety, cp.v_max, cp.omega_max,
                                                         cp.l, self._period)

    def initial_state(self, weight: float = 0.0) -> AgentState:
        """State before the first step, with initial weight w_i(0) (m^2)."""
        est = self.estimator.initial_state()
        k0, k1 = (float(v) for v in self.estimator.gain(est))
        return AgentState(time=None, estimator=est, weight=WeightState(w=float(weight)),
                          k_hat=(k0, k1))

    def _geodesic_cell(self, site: Site, prev: tuple[int, ...], table: NeighbourArrays,
                       fresh: Freshness) -> tuple[RoomCell, FloatVector, IntVector, int, int,
                                                  Point]:
        """Steps 3 and 5's target in a room (``swarm.rooms``): the geodesic guaranteed power
        cell of P among the fresh generator rows (in id order, so that every robot of a fleet
        poses the same problem), the deltas of N_i (table order), the ids bounding the cell, the
        number of rows used, the fallback code and the target T = P + G of the geodesic
        gradient law; an empty cell falls back to the geodesic power cell (r = 0), then the
        geodesic Voronoi cell, then P (code 1-3, as ``_cell_and_command``)."""
        room = self._room
        assert room is not None
        px, py, r_i, w_i = site
        ids, positions, radii, weights, deltas, stamps, offsets, reported = table.columns
        rows = _generator_rows(_fresh_rows(self.id, fresh, ids, stamps), weights)
        ok = np.isfinite(positions[rows]).all(axis=1) & np.isfinite(radii[rows])
        rows = rows[ok]
        every = np.concatenate([[self.id], ids[rows]])
        order = np.argsort(every, kind="stable")
        pts = room.into_free(np.vstack([[px, py], positions[rows]])[order])
        r = np.concatenate([[r_i], np.maximum(radii[rows], 0.0)])[order]
        w = np.concatenate([[w_i], weights[rows]])[order]
        me = int(np.nonzero(order == 0)[0][0])
        prev_set = set(prev)
        d = [deltas[k] for k in rows.tolist() if int(ids[k]) in prev_set
             or self.id in reported[offsets[k]:offsets[k + 1]].tolist()]
        zeros = np.zeros(len(r))
        own = None
        code = 3
        for c, rr, ww in ((0, r, w), (1, zeros, w), (2, zeros, zeros)):
            mine = room_cell(room, me, np.ascontiguousarray(pts), rr, np.ascontiguousarray(ww),
                             self.density)
            tgt = target_of(mine)
            if not mine.is_empty and math.isfinite(tgt[0]) and math.isfinite(tgt[1]):
                own, code = mine, c
                break
        if own is None:
            tgt = (px, py)
        if code == 0 and own is not None:
            sorted_ids = every[order]
            bounding = np.unique(sorted_ids[list(own.neighbours)]).astype(np.int64) \
                if own.neighbours else np.empty(0, dtype=np.int64)
            cell = geodesic_room_cell(own, 0)
        else:
            bounding = np.empty(0, dtype=np.int64)
            cell = _empty_room_cell(px, py, w_i, "geodesic")
        return cell, np.array(d, dtype=float), bounding, len(rows), code, tgt

    def _room_walls(self, px: float, py: float, r_i: float) -> Walls:
        """S's edge rows and, as more wall rows, the obstacle edges near P (``_obstacle_rows``),
        within the reach beyond which the velocity limits imply their rows."""
        room = self._room
        assert room is not None
        _, gain, margin, v_top, bend = self._safety[:5]
        reach = self.params.control.rho + r_i + margin + bend + v_top / gain + 0.05
        rows = _obstacle_rows(px, py, room.ax, room.ay, room.bx, room.by, reach)
        if len(rows) == 0:
            return self._walls
        return np.ascontiguousarray(np.vstack([self.ws.edge_rows, rows])), self.ws.vertices

    def _timed_sample(self, est_state: Any, pieces: Pieces, v_meas: float, w_meas: float,
                      dt: float) -> Any:
        """Step 1 on the drive's timeline (``step_table``'s ``pieces``): the twist mapped with
        the heading of the command it was executed under, paired with that command's y =
        -u / Kp, and every interval's command for the estimator's lag (``Measurement.pieces``).
        Both axes go in: the estimator gates on its own lagged command."""
        if not pieces:
            raise ValueError("pieces: the drive's timeline has no interval")
        kx, ky = self._kp
        ys = tuple((float(d), -float(ux) / kx, -float(uy) / ky, float(h))
                   for d, ux, uy, h in pieces)
        _, yx, yy, h = ys[-1]
        c0, s0 = math.cos(h), math.sin(h)
        l = self.params.control.l
        sample = Measurement(pdot=(c0 * v_meas - s0 * l * w_meas, s0 * v_meas + c0 * l * w_meas),
                             y=(yx, yy), heading=h, pieces=ys)
        return self.estimator.step(est_state, sample, dt)

    def delta(self, state: AgentState) -> float:
        """delta_i = w_i - f(K_hat_i) of eq. 30 (m^2): what the agent tells its neighbours."""
        return state.weight.w - math.hypot(*_k_hat(state))

    def step(self, state: AgentState, pose: ArrayLike, twist: ArrayLike, radius: float,
             neighbours: Iterable[Neighbour], t: float, estimate: bool = True,
             delays: tuple[float, float] = (0.0, 0.0), speed_cap: float = math.inf,
             cut_m: float | None = None, pieces: Pieces | None = None) -> StepResult:
        """One control step at time t (s) from measured pose (x, y, th), measured twist
        (v, omega) over the last step, own uncertainty radius (m) and the neighbour table
        (a sequence of ``Neighbour``). ``estimate=False``: the drive reports that the twist was
        executed under an older command than the last one, so the pair would not belong to the
        same instant; the estimator holds this step (everything else runs). ``delays``: the
        step's own (spread m, delay s) for the safety filter (``swarm.safety.OwnDelay``; 0 when
        pose and command are delivered at once). ``speed_cap`` (m/s): the fastest P may be
        commanded, to keep the speed promises of the robot's states
        (``swarm.safety.SpeedCommitment``; inf: none, the lockstep world); a faster command is
        scaled down, direction kept (``diagnostics["capped"]``). ``cut_m``, ``pieces``: see
        ``step_table``."""
        return self.step_table(state, pose, twist, radius,
                               NeighbourArrays.from_neighbours(neighbours), t, estimate, delays,
                               speed_cap, cut_m, pieces)

    def step_table(self, state: AgentState, pose: ArrayLike, twist: ArrayLike, radius: float,
                   table: NeighbourArrays, t: float, estimate: bool = True,
                   delays: tuple[float, float] = (0.0, 0.0), speed_cap: float = math.inf,
                   cut_m: float | None = None, pieces: Pieces | None = None) -> StepResult:
        """``step`` with the neighbours as ``NeighbourArrays`` (the same algorithm, no
        per-neighbour objects); rows with the agent's own id are skipped.

        ``cut_m`` (m): the limited-range law (``swarm.locality.range_step``): the cell, and the
        fallbacks of an empty one, are computed in S cut to the disk of that radius about P
        (``geometry.cut_workspace``; ``diagnostics["cut_workspace"]``), the command still
        against S's walls. None: the paper's cell. Not with obstacles (ValueError).

        ``pieces``: the drive's timeline since the last sample (``swarm.estimation.timeline``:
        per interval between its poses, duration s, P's commanded velocity u_x, u_y m/s and the
        heading rad of the command executed there; the last one the twist's). An estimator that
        follows it (``drive_timeline``, "wls") pairs the twist with the last interval's command
        and propagates its lag through all of them, instead of the lockstep pairing (the last
        command held over dt); the others ignore it. None: the lockstep pairing."""
        p = self.params
        safety = self._safety if delays == (0.0, 0.0) else with_delays(self._safety, *delays)
        cp = p.control
        x, y, th = _finite3("pose", pose)
        v_meas, w_meas = _finite2("twist", twist)
        r_i = float(radius)
        if not (math.isfinite(r_i) and r_i >= 0):
            raise ValueError(f"radius: must be finite and >= 0, got {radius!r}")
        if not float(speed_cap) >= 0:
            raise ValueError(f"speed_cap: must be >= 0 (inf: none), got {speed_cap!r}")
        if not isinstance(table, NeighbourArrays):
            raise ValueError(f"table: expected NeighbourArrays, got {type(table).__name__}")
        c, s = math.cos(th), math.sin(th)
        px, py = x + cp.l * c, y + cp.l * s
        t = float(t)
        dt = 0.0 if state.time is None else t - state.time
        if dt < 0 or not math.isfinite(dt):
            raise ValueError(f"t: must not go back in time ({t!r} after {state.time!r})")

        # 1. Estimator: pdot over the last step against the command of that step.
        est_state = state.estimator
        if dt > 0 and estimate and pieces is not None \
                and getattr(self.estimator, "drive_timeline", False):
            est_state = self._timed_sample(est_state, pieces, v_meas, w_meas, dt)
        elif dt > 0 and estimate:
            kp = self._kp
            ux, uy = state.command
            live_x, live_y = abs(ux) >= p.min_excitation, abs(uy) >= p.min_excitation
            if live_x or live_y:
                # P's velocity at the instant the command was issued: the executed twist mapped
                # with that instant's heading, the same rotation that produced the command.
                c0, s0 = math.cos(state.heading), math.sin(state.heading)
                pdot = (c0 * v_meas - s0 * cp.l * w_meas, s0 * v_meas + c0 * cp.l * w_meas)
                # Finite floats by construction, so the sample skips its per-field checks.
                sample = new_frozen(
                    Measurement,
                    pdot=(pdot[0] if live_x else 0.0, pdot[1] if live_y else 0.0),
                    y=(-ux / kp[0] if live_x else 0.0, -uy / kp[1] if live_y else 0.0),
                    heading=state.heading)
                est_state = self.estimator.step(est_state, sample, dt)
        k_hat = self.estimator.gain(est_state) if est_state is not state.estimator \
            else np.asarray(_k_hat(state))

        # 2. One compiled call: the fresh neighbours (other ids, not older than the timeout),
        # the cell of P among them with the published weights, its target (centroid, or the
        # fallbacks of an empty cell), and for a uniform density the guarded command.
        uniform = self.density is None
        goal = self.goal
        fresh = (t, p.neighbour_timeout_s)
        room = self._room
        cell: Cell | RoomCell
        cut_ws = None
        if cut_m is not None:
            if room is not None:
                raise ValueError("cut_m: the limited-range cut is for workspaces without "
                                 "obstacles")
            cut_ws = cut_workspace(self.ws, (px, py), float(cut_m))
        cell_ws = self.ws if cut_ws is None else cut_ws
        geometry = self._geometry if cut_ws is None else build_settings(cut_ws)
        if room is not None and p.cells == "geodesic":
            cell, deltas, bounding, n_used, code, (tx, ty) = self._geodesic_cell(
                (px, py, r_i, state.weight.w), state.cell_neighbours, table, fresh)
            v = omega = pvx = pvy = scale = math.nan
            guarded = braked = False
        else:
            (fl, it), deltas, bounding, n_used, code, (tx, ty), \
                (v, omega, pvx, pvy, scale, guarded, braked) = _cell_and_command(
                    self.id, (px, py, r_i, state.weight.w),
                    np.array(state.cell_neighbours, dtype=np.int64), table.columns, fresh,
                    geometry, (x, y, th), self._command, p.r_max,
                    uniform and goal is None and room is None and cut_ws is None, safety)
            cell = unpack(0, state.weight.w, fl, it, cell_ws)
            if room is not None:  # the baseline: the Euclidean cell clipped to F
                cell = clipped_room_cell(cell.polygon, np.array([px, py]), state.weight.w,
                                         room) if not cell.is_empty else _empty_room_cell(
                                             px, py, state.weight.w, "clipped")
                if not cell.is_empty:
                    tx, ty = float(cell.centroid[0]), float(cell.centroid[1])
        fallback = _FALLBACKS[code]
        target = np.array([tx, ty])
        if not uniform and isinstance(cell, Cell) and not cell.is_empty:
            mc = cell.mass_centroid(self.density)
            if math.isfinite(mc[0]) and math.isfinite(mc[1]):
                target = mc
            else:
                fallback = "uniform-centroid"
            tx, ty = float(target[0]), float(target[1])
        if goal is None and not (math.isfinite(tx) and math.isfinite(ty)):
            raise ValueError(f"target: contains NaN or infinite values ({[tx, ty]})")
        blocked, detour = state.blocked, state.detour
        closest, stalled = state.closest, state.stalled
        dist = 0.0
        if goal is not None:
            target = np.array(goal)
            tx, ty = goal
            dist = math.hypot(tx - px, ty - py)
            if detour > 0 and dist > GOAL_TOLERANCE_M:
                # keep right: the same speed toward a point turned clockwise about P
                a = -DETOUR_ANGLE_RAD
                ca, sa = math.cos(a), math.sin(a)
                tx, ty = px + ca * (goal[0] - px) - sa * (goal[1] - py), \
                    py + sa * (goal[0] - px) + ca * (goal[1] - py)
                detour -= 1
            else:
                detour = 0
        if room is not None or not uniform or goal is not None or cut_ws is not None:
            walls = self._walls if room is None else self._room_walls(px, py, r_i)
            v, omega, pvx, pvy, scale, guarded, braked = _table_command(
                self.id, r_i, table.columns, fresh, (x, y, th), (tx, ty), self._command,
                p.r_max, walls, safety)
        if goal is not None:
            nominal = math.hypot(self._kp[0] * (tx - px), self._kp[1] * (ty - py))
            slow = math.hypot(pvx, pvy) < BLOCKED_SPEED_RATIO * min(nominal, cp.v_max)
            blocked = blocked + 1 if guarded and slow and dist > GOAL_TOLERANCE_M else 0
            if state.detour > 0:  # the stall count starts again after a detour
                closest, stalled = math.inf, 0
            elif dist < closest - STALL_PROGRESS_M:
                closest, stalled = dist, 0
            elif guarded and dist > GOAL_TOLERANCE_M:
                stalled += 1
            if blocked >= DEADLOCK_STEPS or stalled >= STALL_STEPS:
                blocked, detour = 0, DETOUR_STEPS + DETOUR_SPREAD * (self.id % 4)
                closest, stalled = math.inf, 0
        speed = math.hypot(pvx, pvy)
        capped = speed > speed_cap
        if capped:
            # Scaling (v, omega) scales P's velocity (eq. 14 is linear): its rows with a
            # non-negative bound stay met; the promises made to the others come first.
            f = speed_cap / speed
            v, omega, pvx, pvy = v * f, omega * f, pvx * f, pvy * f

        # 3. Weight law (eqs. 30-31) on exactly what was published at this step: the agent's
        # delta from its weight and K_hat before this step's updates, the deltas of N_i (the
        # neighbours bounding our last cell, or whose published list names us), so that N is
        # symmetric and the exchange is antisymmetric: sum_i w_i is conserved (eq. 38).
        w_state = state.weight
        if dt > 0:
            mass = cell.mass(self.density) if p.weights.law == "pierson" else None
            w_state = weight_advance(w_state, weight_delta(w_state.w, _k_hat(state)),
                                     neighbour_deltas(deltas.tolist()), dt,
                                     mass_gain(p.weights, mass))

        cmd = new_frozen(Command, v=v, omega=omega, point_velocity=(pvx, pvy), scale=scale,
                         guarded=guarded, braked=braked)
        k0, k1 = float(k_hat[0]), float(k_hat[1])
        new_state = new_frozen(AgentState, time=t, estimator=est_state, weight=w_state,
                               command=cmd.point_velocity, heading=th, k_hat=(k0, k1),
                               cell_neighbours=tuple(bounding.tolist()), blocked=blocked,
                               detour=detour, closest=closest, stalled=stalled)
        empty = cell.is_empty
        diag = {
            "empty_cell": empty,
            "fallback": fallback,
            "site_outside_cell": cell.boundary is not None and not cell.boundary.from_site,
            "neighbours_used": n_used,
            "neighbours_dropped": len(table) - n_used,
            "guarded": guarded,
            "braked": braked,
            "capped": capped,
            "saturation": scale,
        }
        if cut_m is not None:  # the limited-range law's cut (None: S was not cut after all)
            diag["cut_workspace"] = cut_ws
            diag["range_cut_m"] = float(cut_m)
        result: StepResult = new_frozen(
            StepResult, v=v, omega=omega, state=new_state, point=np.array([px, py]),
            cell=None if empty else cell, target=target, k_hat=k_hat, weight=w_state.w,
            delta=w_state.w - math.hypot(k0, k1), command=cmd, diagnostics=diag)
        return result


def _empty_room_cell(px: float, py: float, w: float, kind: str) -> RoomCell:
    """An empty ``RoomCell`` at P (m) of weight w (m^2)."""
    return RoomCell(0, np.array([px, py]), w, 0.0, 0.0, 0.0, np.full(2, np.nan),
                    np.empty((0, 3)), kind)


#: Target of an empty cell, by the code ``_cell_and_command`` returns.
_FALLBACKS = ("", "power-cell", "voronoi-cell", "hold")

#: The agent itself in the compiled step: (P x m, P y m, uncertainty radius r_i m, weight w_i m^2).
Site: TypeAlias = tuple[float, float, float, float]
#: Which neighbour rows are fresh: (t s, timeout s); a row is when t - stamp <= timeout.
Freshness: TypeAlias = tuple[float, float]
#: What ``_cell_and_command`` returns: (the cell, ``tracing.pack``-ed; the deltas of N_i m^2;
#: the sorted ids bounding the cell; the number of fresh rows; the fallback code (``_FALLBACKS``);
#: the target (m); the command, ``control.CommandValues``, NaN without one).
CellAndCommand: TypeAlias = tuple[PackedCell, FloatVector, IntVector, int, int, Point,
                                  CommandValues]


@njit(cache=True, export=True)
def _fresh_rows(self_id: int, fresh: Freshness, ids: IntVector, stamps: FloatVector) -> IntVector:
    """Rows of the neighbour table with another id and t - stamp <= timeout (s)."""
    t, timeout = fresh
    rows = np.empty(len(ids), dtype=np.int64)
    m = 0
    for k in range(len(ids)):
        if ids[k] != self_id and t - stamps[k] <= timeout:
            rows[m] = k
            m += 1
    return rows[:m]


@njit(cache=True, export=True)
def _generator_rows(rows: IntVector, weights: FloatVector) -> IntVector:
    """The rows of ``rows`` that are generators of the cell: those with a finite weight (a row
    of weight ``OBSTACLE_WEIGHT`` is a robot known only as an obstacle)."""
    out = np.empty(len(rows), dtype=np.int64)
    m = 0
    for a in range(len(rows)):
        if math.isfinite(weights[rows[a]]):
            out[m] = rows[a]
            m += 1
    if m == len(rows):
        return rows
    return out[:m]


@njit(cache=True)
def _guard_disks(rows: IntVector, positions: FloatMatrix, radii: FloatVector, rho: float,
                 r_i: float, r_max: float) -> tuple[FloatMatrix, FloatVector]:
    """The others' disks for the safety filter: centres (m, 2) and radii r_j + rho + r_i (m),
    r_j bounded to [0, r_max] (a non-finite r_j counts as r_max); a row whose position is not
    finite gives no disk (nothing is known of where that robot is)."""
    q = np.empty((len(rows), 2))
    rg = np.empty(len(rows))
    m = 0
    for a in range(len(rows)):
        k = rows[a]
        if not (math.isfinite(positions[k, 0]) and math.isfinite(positions[k, 1])):
            continue
        r_j = radii[k]
        if not r_j <= r_max:
            r_j = r_max
        if r_j < 0.0:
            r_j = 0.0
        q[m, 0], q[m, 1] = positions[k, 0], positions[k, 1]
        rg[m] = r_j + rho + r_i
        m += 1
    if m < len(rows):
        return q[:m].copy(), rg[:m].copy()
    return q, rg


@njit(cache=True)
def _safety_disks(rows: IntVector, positions: FloatMatrix, radii: FloatVector,
                  stamps: FloatVector, t: float, rho: float, r_i: float, r_max: float,
                  safety: SafetyConstants) -> tuple[FloatMatrix, FloatVector]:
    """What the safety layer takes of the fresh rows: ``_guard_disks``, and with the barrier
    filter (``safety[0]``) each radius grown by the row's age (t - stamp, s, >= 0) times P's top
    speed ``safety[3]`` (m/s): how far that robot may have moved since (the filter's sigma_j =
    r_i + r_j + age v_top is the radius less rho)."""
    q, rg = _guard_disks(rows, positions, radii, rho, r_i, r_max)
    if not safety[0]:
        return q, rg
    v_top = safety[3]
    m = 0
    for a in range(len(rows)):
        k = rows[a]
        if not (math.isfinite(positions[k, 0]) and math.isfinite(positions[k, 1])):
            continue  # dropped by _guard_disks
        rg[m] += v_top * max(0.0, t - stamps[k])
        m += 1
    return q, rg


@njit(cache=True)
def _guard_walls(edges: FloatMatrix, vertices: FloatMatrix, r_i: float) -> Walls:
    """The workspace's ``Walls`` for a robot whose P is known within r_i (m): every edge moved
    in by r_i, so that the true P's disk stays inside S."""
    moved = edges.copy()
    for k in range(moved.shape[0]):
        moved[k, 2] = edges[k, 2] - r_i
    return moved, vertices


@njit(cache=True, export=True)
def _cell_and_command(self_id: int, site: Site, prev: IntVector, table: NeighbourColumns,
                      fresh: Freshness, settings: TraceSettings, pose: Pose,
                      constants: CommandConstants, r_max: float,
                      with_command: bool, safety: SafetyConstants) -> CellAndCommand:
    """Steps 3-5 of the agent in one compiled call, on ``NeighbourArrays.columns``.

    The cell of P (``site``) among the fresh rows, the search starting from the ids in ``prev``
    (the last cell's neighbours); its target: the centroid, else the centroid of the power cell
    (r = 0), else of the Voronoi cell, else P (fallback code 0-3); and, if ``with_command``, the
    command toward it from ``pose`` (else NaN), guarded against the fresh rows' disks (radii
    bounded by r_max, m) and the workspace's edges (``_guard_disks``, ``_guard_walls``). N_i:
    the rows whose id is in ``prev`` or whose list names ``self_id`` (their deltas in table
    order). Returns a ``CellAndCommand``.
    """
    ids, positions, radii, weights, deltas, stamps, offsets, reported = table
    px, py, r_i, w_i = site
    rows = _fresh_rows(self_id, fresh, ids, stamps)
    guard_rows = rows
    rows = _generator_rows(rows, weights)
    m = len(rows)
    p = np.empty((m + 1, 2))
    r = np.empty(m + 1)
    w = np.empty(m + 1)
    p[0, 0], p[0, 1], r[0], w[0] = px, py, r_i, w_i
    d = np.empty(m)
    n_d = 0
    for a in range(m):
        k = rows[a]
        p[a + 1, 0], p[a + 1, 1] = positions[k, 0], positions[k, 1]
        r[a + 1], w[a + 1] = radii[k], weights[k]
        exchange = False
        for j in prev:
            if ids[k] == j:
                exchange = True
        for e in range(offsets[k], offsets[k + 1]):
            if reported[e] == self_id:
                exchange = True
        if exchange:
            d[n_d] = deltas[k]
            n_d += 1
    # The hint: where the last neighbours are in p (the last row of a repeated id).
    hint = np.empty(len(prev), dtype=np.int64)
    n_h = 0
    for j in prev:
        at = -1
        for a in range(m):
            if ids[rows[a]] == j:
                at = a + 1
        if at > 0:
            hint[n_h] = at
            n_h += 1
    edges, ws_vertices, scale, n_rays, n_nearest, offset, rtol = settings
    res = build(0, p, r, w, edges, ws_vertices, scale, n_rays, n_nearest, offset, rtol,
                hint[:n_h])
    code = 0
    target = res.centroid
    bounding = np.empty(0, dtype=np.int64)
    if res.status == OK:
        bounding = np.unique(ids[rows[res.neighbors - 1]])
    elif res.status == EMPTY:
        zeros = np.zeros(m + 1)
        none = np.empty(0, dtype=np.int64)
        code = 3
        target = p[0].copy()
        power = build(0, p, zeros, w, edges, ws_vertices, scale, n_rays, n_nearest, offset,
                      rtol, none)
        if power.status == OK:
            code, target = 1, power.centroid
        else:
            vor = build(0, p, zeros, zeros, edges, ws_vertices, scale, n_rays, n_nearest,
                        offset, rtol, none)
            if vor.status == OK:
                code, target = 2, vor.centroid
    cmd = (math.nan, math.nan, math.nan, math.nan, math.nan, False, False)
    if with_command and res.status <= OK:
        q, rg = _safety_disks(guard_rows, positions, radii, stamps, fresh[0], constants[3], r_i, r_max,
                              safety)
        cmd = _command_core(pose, (target[0], target[1]), constants, q, rg,
                            _guard_walls(edges, ws_vertices, r_i), safety)
    return pack(res), d[:n_d], bounding, m, code, (target[0], target[1]), cmd


@njit(cache=True, export=True)
def _table_command(self_id: int, r_i: float, table: NeighbourColumns, fresh: Freshness,
                   pose: Pose, target: Point, constants: CommandConstants, r_max: float,
                   walls: Walls, safety: SafetyConstants) -> CommandValues:
    """The guarded command from ``pose`` toward ``target`` (m) (``control._command_core``) among
    the fresh rows (radii bounded by r_max, m) inside the workspace's ``walls``, the agent's own
    uncertainty radius being r_i (m)."""
    ids, positions, radii, _, _, stamps, _, _ = table
    q, rg = _safety_disks(_fresh_rows(self_id, fresh, ids, stamps), positions, radii, stamps,
                          fresh[0], constants[3], r_i, r_max, safety)
    return _command_core(pose, target, constants, q, rg, _guard_walls(walls[0], walls[1], r_i),
                         safety)


def _k_hat(state: AgentState) -> tuple[float, float]:
    """The state's K_hat (1/s per axis), set by ``initial_state`` and every step."""
    return cast(tuple[float, float], state.k_hat)


def _finite3(name: str, value: Any) -> tuple[float, float, float]:
    try:
        a, b, c = value
        a, b, c = float(a), float(b), float(c)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected three numbers") from None
    if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(c)):
        raise ValueError(f"{name}: contains NaN or infinite values")
    return a, b, c


def _finite2(name: str, value: Any) -> tuple[float, float]:
    try:
        a, b = value
        a, b = float(a), float(b)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected two numbers") from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ValueError(f"{name}: contains NaN or infinite values")
    return a, b
