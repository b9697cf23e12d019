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
from collections.abc import Callable
from dataclasses import dataclass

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
    rows = _fresh(agent, table, t)
    p = np.vstack([result.point[None, :], table.positions[rows]])
    zeros = np.zeros(len(p))
    w = zeros if fallback == "voronoi-cell" else np.concatenate([[w_i], table.weights[rows]])
    cell = build_cell(0, p, zeros, w, ws)
    if cell.is_empty:  # cannot happen for the cell the step used; then trust nothing heard
        return math.inf
    reach = min(cell_reach(cell), cap)
    if fallback == "voronoi-cell":
        return locality_radius(reach, 0.0, 0.0, 0.0, 0.0)
    return locality_radius(reach, 0.0, w_i, 0.0, max(bounds.w_max, w_i))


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
