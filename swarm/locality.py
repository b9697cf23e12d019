"""The agent's locality certificate: was everything that could shape this step heard?

Pure. After ``Agent.step_table`` on the rows it heard (every robot within ``heard`` m of its point
P, plus any other rows), an agent certifies the step: the radius around P within which every
robot must have been heard for the step to be what it would have been with the whole fleet
heard. It is the largest of

- the cell's locality bound D_i (``swarm.geometry.locality``; for an empty cell the bound of the
  fallback whose centroid was taken: the power cell, then the Voronoi cell; 0 for holding), with
  the fleet-wide bounds on the others' radii and weights that a beacon gives (``FleetBounds``);
- the collision guard's reach: a robot's disk enters the guard only if its gap allows less than
  the commanded speed over one period, so none beyond ``2 rho + r_i + r_j + dt |u|`` can
  (``guard_reach``).

The step is certified when that radius is at most ``heard``. docs/fleet.md ("Local gossip")
says how the lockstep world and the agents use it.

With a radio of limited range (``range_step``), a step whose cell needs more than the radio can
reach is recomputed under the limited-range law of Cortes, Martinez and Bullo (2005): the cell
cut to the disk about P whose locality bound is the radius heard (``geometry.cut_radius``,
``geometry.cut_workspace``), which is then certified from the robots heard alone
(docs/geometry.md, "The limited-range cut").
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from .agent import Agent, AgentState, NeighbourArrays, StepResult
from .geometry import (
    Cell,
    Workspace,
    build_cell,
    cell_locality_radius,
    cell_reach,
    cut_radius,
    locality_radius,
    workspace_reach,
)

#: What a step that needs more than the radio's range does: "cut" (the limited-range law,
#: ``range_step``) or "hold" (uncertified, counted, and the robot held for the step).
RANGE_LAWS = ("cut", "hold")


@dataclass(frozen=True)
class FleetBounds:
    """Bounds on every robot's uncertainty radius (m) and weight (m^2), fleet-wide: what a
    beacon of every robot's radius and weight gives."""

    r_max: float
    w_max: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.r_max) and self.r_max >= 0):
            raise ValueError(f"r_max: must be finite and >= 0, got {self.r_max!r}")
        if not math.isfinite(self.w_max):
            raise ValueError(f"w_max: must be finite, got {self.w_max!r}")


def fleet_bounds(radii: ArrayLike, weights: ArrayLike) -> FleetBounds:
    """The ``FleetBounds`` of the fleet's radii (m) and weights (m^2), one per robot."""
    r = np.asarray(radii, dtype=float)
    w = np.asarray(weights, dtype=float)
    if r.size == 0 or w.size == 0:
        raise ValueError("radii, weights: need at least one robot")
    return FleetBounds(float(np.max(r)), float(np.max(w)))


@dataclass(frozen=True)
class Certificate:
    """``needed`` (m): every robot within this distance of P must have been heard; ``heard``
    (m): the radius within which every robot was; ``certified``: needed <= heard."""

    needed: float
    heard: float

    @property
    def certified(self) -> bool:
        return self.needed <= self.heard


def guard_reach(agent: Agent, result: StepResult, r_i: float, bounds: FleetBounds) -> float:
    """Distance (m) from P beyond which no robot's disk can change the guarded command: its
    gap allows more than the larger of the nominal and the guarded speed over one period."""
    cp = agent.params.control
    kx, ky = (cp.kp, cp.kp) if isinstance(cp.kp, float) else cp.kp
    px, py = float(result.point[0]), float(result.point[1])
    tx, ty = float(result.target[0]), float(result.target[1])
    speed = math.hypot(kx * (tx - px), ky * (ty - py))
    cmd = result.command
    guarded = math.hypot(*cmd.point_velocity)
    if guarded > 0.0:
        if not cmd.scale > 0.0:
            return math.inf
        guarded /= cmd.scale  # the guard's output before saturation scaled it
    r_j = min(bounds.r_max, agent.params.r_max)
    reach = 2.0 * cp.rho + r_i + r_j + agent.params.period_s * max(speed, guarded)
    return reach * (1.0 + 1e-9) + 1e-9


def _fresh(agent: Agent, table: NeighbourArrays, t: float) -> np.ndarray:
    """Rows of the table the step used: another id, not older than the timeout."""
    mask = (table.ids != agent.id) & (t - table.stamps <= agent.params.neighbour_timeout_s)
    return np.flatnonzero(mask)


def cell_radius(agent: Agent, state: AgentState, result: StepResult, table: NeighbourArrays,
                r_i: float, t: float, bounds: FleetBounds) -> float:
    """The locality bound (m) of the cell whose centroid the step took: the cell's D_i, or for
    an empty cell that of its fallback (recomputed from the same rows), 0 when holding. In a
    room with obstacles: inf (the bound is derived for Euclidean cells; every robot is heard).
    A step of the limited-range law (``diagnostics["cut_workspace"]``): the cells of the cut
    workspace, whose reach is at most that workspace's from P."""
    w_i = state.weight.w
    if agent.ws.has_obstacles:
        return math.inf
    cut: Workspace | None = result.diagnostics.get("cut_workspace")
    ws = agent.ws if cut is None else cut
    cap = math.inf if cut is None else workspace_reach(cut, result.point)
    if isinstance(result.cell, Cell):
        if cut is None:
            return cell_locality_radius(result.cell, r_i, bounds.r_max, max(bounds.w_max, w_i))
        if result.cell.is_empty:
            return 0.0
        return locality_radius(min(cell_reach(result.cell), cap), r_i, result.cell.weight,
                               bounds.r_max, max(bounds.w_max, w_i))
    fallback = result.diagnostics.get("fallback", "")
    if fallback not in ("power-cell", "voronoi-cell"):
        return 0.0
    got = fallback_radius(agent, state, result.point, table, t, bounds, fallback, ws, cap)
    # The cell the step used cannot be empty; if it is, trust nothing heard.
    return math.inf if got is None else got[0]


def _generators(agent: Agent, state: AgentState, point: ArrayLike, table: NeighbourArrays,
                r_i: float, t: float, kind: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """P (first row) and the fresh rows of ``table`` as generators (points m, radii m, weights
    m^2) of the cell ``kind``: "cell" (eq. 1 with the radii), "power-cell" (r = 0) or
    "voronoi-cell" (r = w = 0)."""
    rows = _fresh(agent, table, t)
    p = np.vstack([np.asarray(point, dtype=float).reshape(1, 2), table.positions[rows]])
    zeros = np.zeros(len(p))
    r = np.concatenate([[r_i], table.radii[rows]]) if kind == "cell" else zeros
    w = zeros if kind == "voronoi-cell" else np.concatenate([[state.weight.w],
                                                             table.weights[rows]])
    return p, r, w


def fallback_radius(agent: Agent, state: AgentState, point: ArrayLike, table: NeighbourArrays,
                    t: float, bounds: FleetBounds, kind: str, ws: Workspace | None = None,
                    cap: float = math.inf,
                    w_cell: float | None = None) -> tuple[float, float, float] | None:
    """(D (m), area (m^2), reach (m)) of the fallback cell ``kind`` ("power-cell" or
    "voronoi-cell") of P among the fresh rows of ``table``, in ``ws`` (default the agent's),
    its reach capped at ``cap`` (m); None when that cell is empty. ``w_cell`` (m^2): the own
    weight the power cell is built with (default the state's; D always takes the state's)."""
    w_i = state.weight.w
    p, r, w = _generators(agent, state, point, table, 0.0, t, kind)
    if w_cell is not None and kind == "power-cell":
        w[0] = float(w_cell)
    cell = build_cell(0, p, r, w, agent.ws if ws is None else ws)
    if cell.is_empty:
        return None
    reach = min(cell_reach(cell), cap)
    if kind == "voronoi-cell":
        return locality_radius(reach, 0.0, 0.0, 0.0, 0.0), cell.area, reach
    return locality_radius(reach, 0.0, w_i, 0.0, max(bounds.w_max, w_i)), cell.area, reach


def empty_witness(agent: Agent, state: AgentState, point: ArrayLike, table: NeighbourArrays,
                  r_i: float, t: float, kind: str, hint: float = math.inf,
                  ws: Workspace | None = None) -> float:
    """A radius (m) about P within which the fresh rows of ``table`` already make the cell
    ``kind`` ("cell" or "power-cell"; ``_generators``) empty: hearing every robot within it
    proves the emptiness that sends the step to the next fallback (docs/geometry.md,
    "Selecting ahead"). The rows within ``hint`` (m, the last witness) are tried first, else
    the fewest nearest rows (bisection: more rows only shrink a cell); 0 when the rows do not
    make it empty. The cells are those of ``ws`` (default the agent's)."""
    space = agent.ws if ws is None else ws
    p, r, w = _generators(agent, state, point, table, r_i, t, kind)
    d = np.hypot(p[1:, 0] - p[0, 0], p[1:, 1] - p[0, 1])
    order = np.argsort(d, kind="stable")
    d = d[order]
    keep = np.concatenate([[0], order + 1])
    p, r, w = p[keep], r[keep], w[keep]

    def empty(k: int) -> bool:  # the cell among P and its k nearest rows
        return build_cell(0, p[:k + 1], r[:k + 1], w[:k + 1], space).is_empty

    m = len(d)
    if m == 0:
        return 0.0
    k = int(np.searchsorted(d, hint, side="right")) if math.isfinite(hint) else m
    if 0 < k < m and empty(k):
        return float(d[k - 1]) * (1.0 + 1e-9) + 1e-9
    if not empty(m):
        return 0.0
    lo, hi = 0, m  # the cell among the lo nearest is not empty, among the hi nearest it is
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if empty(mid):
            hi = mid
        else:
            lo = mid
    return float(d[hi - 1]) * (1.0 + 1e-9) + 1e-9

def certify(agent: Agent, state: AgentState, result: StepResult, table: NeighbourArrays,
            r_i: float, t: float, bounds: FleetBounds, heard: float) -> Certificate:
    """The ``Certificate`` of a step ``result`` that ``agent`` computed from ``state`` and
    ``table`` at time t (s) with own radius r_i (m), every robot within ``heard`` m of P being
    in the table (inf: the whole fleet)."""
    needed = max(cell_radius(agent, state, result, table, r_i, t, bounds),
                 guard_reach(agent, result, r_i, bounds))
    return Certificate(needed, float(heard))


@dataclass(frozen=True)
class RangeStep:
    """A step under a radio of limited range: the ``result`` taken and its ``certificate``;
    ``wanted`` (m): the radius the paper's (uncut) cell needed, what to subscribe to;
    ``cut_m`` (m): the cut radius of the limited-range law, None when the step was not cut."""

    result: StepResult
    certificate: Certificate
    wanted: float
    cut_m: float | None = None


def range_step(agent: Agent, state: AgentState, step: Callable[[float | None], StepResult],
               table: Callable[[StepResult], NeighbourArrays], r_i: float, t: float,
               bounds: FleetBounds, heard: float, limit: float | None) -> RangeStep:
    """One step of ``agent`` from ``state`` at t (s), own radius r_i (m), every robot within
    ``heard`` m of P heard, under a radio that never delivers beyond ``limit`` m (None: no
    limit). ``step(cut_m)`` computes the step (``Agent.step_table`` with that ``cut_m``);
    ``table(result)`` gives the rows it used, for ``certify``.

    The paper's step is taken when it is certified, or when it needs no more than ``limit``
    (hearing wider would certify it: not the radio's doing). Otherwise the limited-range law:
    the step again with the cell cut at rho = ``geometry.cut_radius(min(heard, limit), ...)``,
    certified from the same rows (it is, unless the collision guard reaches farther than
    ``heard``: then the certificate says so and the caller holds the robot)."""
    res = step(None)
    cert = certify(agent, state, res, table(res), r_i, t, bounds, heard)
    if cert.certified or limit is None or cert.needed <= limit or agent.ws.has_obstacles:
        return RangeStep(res, cert, cert.needed)
    w_i = float(state.weight.w)
    rho = cut_radius(min(heard, limit), r_i, w_i, bounds.r_max, max(bounds.w_max, w_i))
    if not (rho > 0.0 and math.isfinite(rho)):
        return RangeStep(res, cert, cert.needed)
    cut = step(rho)
    if cut.diagnostics.get("cut_workspace") is None:  # P too far outside S to cut at rho
        return RangeStep(res, cert, cert.needed)
    return RangeStep(cut, certify(agent, state, cut, table(cut), r_i, t, bounds, heard),
                     cert.needed, rho)


#: The heard (subscribed) radius over the largest radius the steps wanted (room for a cell
#: that grows between two steps); the lockstep world and the agents' subscriptions.
HEARD_FACTOR = 1.25
#: Seconds over which the largest radius a step wanted sets the next heard radius.
NEEDED_MEMORY_S = 1.0
#: A cell (or the fallback taken) whose area, shrinking as over the last step, would vanish
#: within this many seconds is at risk of emptying: the next fallbacks' bounds are wanted.
EMPTY_HORIZON_S = 1.0
#: The rise of a step's want since the last step is added again this many times (a cell that
#: grows keeps growing until the next selection).
GROWTH_STEPS = 1.0
#: A rise of the own weight (m^2) above this fraction of the cell's area (m^2) in one step is
#: a jump: the next cell, built with the new weight, is bounded ahead.
WEIGHT_JUMP = 0.05


@dataclass
class Foresight:
    """The selection rule of local gossip for one agent (docs/geometry.md, "Selecting
    ahead"): what each step wants kept heard, and from it the radius to hear next.

    A step wants the largest of its certificate's need; the witness of every emptiness it
    skipped (an empty cell falls back to the power cell: the rows that empty the cell must
    stay heard, ``empty_witness``); the bounds of the fallbacks still to come when what it
    took is at risk of emptying within ``horizon_s`` (``fallback_radius``); and that total
    plus its rise since the last step (a cell that grows keeps growing). The heard radius is
    the largest over the last ``memory_s`` times ``factor`` plus ``margin`` (m: how far two
    robots close before the next selection is in force); inf until the first step."""

    margin: float
    factor: float = HEARD_FACTOR
    memory_s: float = NEEDED_MEMORY_S
    horizon_s: float = EMPTY_HORIZON_S
    _wants: deque[tuple[float, float]] = field(default_factory=deque)
    #: The last step: (time s, fallback, area m^2 of what it took, base want m).
    _last: tuple[float, str, float, float] | None = None
    _hints: dict[str, float] = field(default_factory=dict)  # the last witness per level (m)
    #: The fleet bounds the last step's want assumed (None before the first step).
    assumed: FleetBounds | None = None

    def want(self, agent: Agent, state: AgentState, result: StepResult,
             rows: Callable[[], NeighbourArrays], r_i: float, t: float, bounds: FleetBounds,
             needed: float, floor: float = 0.0, cap: float = math.inf) -> float:
        """Record and return the radius (m) the step ``result`` of ``agent`` at t (s), from
        ``state`` with own radius r_i (m), wants kept heard; ``rows()`` gives the rows it used
        (read only for an empty cell or one at risk), ``needed`` (m) its certificate's need,
        ``floor`` (m) a radius wanted for another reason, ``cap`` (m) the most worth hearing
        (a radio's range)."""
        base = float(needed)
        fallback = str(result.diagnostics.get("fallback", ""))
        cut: Workspace | None = result.diagnostics.get("cut_workspace")
        ws = agent.ws if cut is None else cut
        cell = result.cell
        prev, self._last = self._last, None
        if math.isfinite(base) and not agent.ws.has_obstacles and fallback != "hold" \
                and (isinstance(cell, Cell) or fallback in ("power-cell", "voronoi-cell")):
            table = None
            area = cell.area if isinstance(cell, Cell) and not cell.is_empty else math.nan
            if fallback in ("power-cell", "voronoi-cell"):
                table = rows()
                skipped = "cell" if fallback == "power-cell" else "power-cell"
                wit = empty_witness(agent, state, result.point, table, r_i, t, skipped,
                                    self._hints.get(skipped, math.inf), ws)
                self._hints[skipped] = wit
                base = max(base, wit)
                got = fallback_radius(agent, state, result.point, table, t, bounds, fallback,
                                      ws)
                area = math.nan if got is None else got[1]
                base = max(base, self._reappear(agent, state, result, table, r_i, t, bounds,
                                                fallback, got, ws))
            w_next = float(result.weight)
            if fallback == "" and isinstance(cell, Cell) and not cell.is_empty \
                    and w_next - float(state.weight.w) > WEIGHT_JUMP * cell.area:
                # The next step's cell takes the weight this step set: when it jumped, the
                # cell among the same rows with it (a larger own weight only widens the cell).
                table = rows() if table is None else table
                p, r, w = _generators(agent, state, result.point, table, r_i, t, "cell")
                w[0] = w_next
                base = max(base, cell_locality_radius(build_cell(0, p, r, w, ws), r_i,
                                                      bounds.r_max, max(bounds.w_max, w_next)))
            if _at_risk(prev, t, fallback, area, self.horizon_s):
                table = rows() if table is None else table
                later = ("power-cell",) if fallback == "" else \
                    ("voronoi-cell",) if fallback == "power-cell" else ()
                for kind in later:
                    got = fallback_radius(agent, state, result.point, table, t, bounds, kind,
                                          ws)
                    if got is not None:
                        base = max(base, got[0])
            self._last = (t, fallback, area, base)
        wanted = base
        if prev is not None and self._last is not None and prev[1] == fallback and prev[0] < t:
            wanted += GROWTH_STEPS * max(0.0, base - prev[3])  # the rise, once more
        wanted = min(max(wanted, float(floor)), float(cap))
        self.assumed = bounds
        self._wants.append((t, wanted))
        while self._wants and t - self._wants[0][0] > self.memory_s:
            self._wants.popleft()
        return wanted

    @staticmethod
    def _reappear(agent: Agent, state: AgentState, result: StepResult, table: NeighbourArrays,
                  r_i: float, t: float, bounds: FleetBounds, fallback: str,
                  got: tuple[float, float, float] | None, ws: Workspace) -> float:
        """A bound (m) of the D of the emptied level should it reappear: the cell within the
        power cell taken (its reach, the cell's formula), or, on the Voronoi fallback, the
        power cell within the one built with the own weight raised to w_max (not empty:
        P then satisfies every constraint)."""
        w_i = float(state.weight.w)
        w_max = max(bounds.w_max, w_i)
        if fallback == "power-cell":
            return 0.0 if got is None else locality_radius(got[2], r_i, w_i, bounds.r_max,
                                                           w_max)
        raised = fallback_radius(agent, state, result.point, table, t, bounds, "power-cell",
                                 ws, w_cell=w_max)
        return 0.0 if raised is None else raised[0]

    def radius(self) -> float:
        """The radius (m) to hear at the next step: inf before the first."""
        if not self._wants:
            return math.inf
        return max(w for _, w in self._wants) * self.factor + self.margin

    def beyond(self, r_j: float, w_j: float) -> float:
        """How much farther (m) than ``radius`` a robot of radius r_j (m) and weight w_j (m^2)
        must be heard when it exceeds the bounds the last step assumed: D grows by at most
        r_j - r_max and sqrt(w_j - w_max) (sqrt(x + y) <= sqrt(x) + sqrt(y)), times the
        factor; 0 within them (a beacon's bounds, or the table's in the lockstep world)."""
        b = self.assumed
        if b is None:
            return 0.0
        return self.factor * (max(0.0, float(r_j) - b.r_max)
                              + math.sqrt(max(0.0, float(w_j) - b.w_max)))


def _at_risk(last: tuple[float, str, float, float] | None, t: float, fallback: str,
             area: float, horizon_s: float) -> bool:
    """Whether what a step at t (s) took (``fallback``, area m^2) may empty within
    ``horizon_s``: it shrank since the ``last`` step (time, fallback, area, want) by enough to
    vanish at that pace within it, or the last step took something else."""
    if last is None or last[1] != fallback or not math.isfinite(area):
        return True
    t0, _, a0, _ = last
    if not (math.isfinite(a0) and t > t0):
        return True
    return area <= (a0 - area) * horizon_s / (t - t0)
