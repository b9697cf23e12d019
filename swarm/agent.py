"""One control step of one robot: the whole algorithm of the paper, pure and clock-free.

Lockstep simulation, agent processes and hardware all call ``Agent.step``; nothing else decides a
command. Per step, for robot i with measured pose (x, y, th) and measured twist (v, omega):

1. P = (x + l cos th, y + l sin th) is the generator point of the cell and the controlled point
   (eq. 14). The measured twist (v, omega) is what the wheels executed over the last step; mapped
   with the heading at which that step's command was issued, pdot = R(th) (v, l omega) is P's
   velocity at the same instant as the command.
2. Estimator (eqs. 10-13, 23-29): the sample pairs that pdot with y = -u / Kp, u the velocity of P
   commanded over the same step (equal to P - C of eq. 24 when no limit or guard shortened it), so
   y and pdot belong to the same instant and point. An axis whose commanded speed is below
   ``min_excitation`` is not updated (A = 0 carries no information, and measurement noise alone
   would drive theta to 0).
3. Neighbours older than ``neighbour_timeout_s`` leave the computation; the GPVD cell of P among
   the others' generator points, uncertainty radii and weights (eq. 1).
4. Weight (eqs. 30-31) from what was published this step (own delta before the updates, the
   neighbours' deltas): N_i = the neighbours whose constraint bounded i's last cell, plus those
   that report i among theirs, so that N is symmetric and sum_i w_i is conserved (eq. 38).
5. Control (eqs. 9, 14-15): u = Kp (C - P) toward the mass centroid C (eq. 5), collision guard with
   rho = l + r_robot against the others' disks, saturation keeping the direction of P's motion.
   An empty cell falls back to the centroid of the robot's power cell (r = 0), then of its
   ordinary Voronoi cell, which always exists and contains P: overlapping robots move apart and
   their guaranteed cells reappear. A site outside its own cell simply moves toward the centroid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .control import ControlParams, Command, unicycle_command
from .estimation import Measurement, make_estimator
from .estimation.model import new_frozen
from .geometry import Cell, Workspace, build_cell, gpvd_cell
from .weights import WeightParams, WeightState, weight_step


@dataclass(frozen=True)
class AgentParams:
    """Parameters of one agent: control (eqs. 9, 14), weight law (eq. 31), estimator (eq. 13).

    estimator: "hnn", "base" or "explicit" (``swarm.estimation.make_estimator``) with optional
    overrides ``estimator_params`` (a dict or a params object). min_excitation (m/s): commanded
    speed of P below which an axis of the estimator is not updated. neighbour_timeout_s (s):
    neighbour information older than this is dropped. period_s (s): the control period, the
    horizon over which a command holds (the collision guard's look-ahead).
    """

    control: ControlParams = ControlParams()
    weights: WeightParams = WeightParams()
    estimator: str = "hnn"
    estimator_params: Any = None
    min_excitation: float = 1e-3
    neighbour_timeout_s: float = 1.0
    period_s: float = 0.05

    def __post_init__(self) -> None:
        if not (math.isfinite(self.period_s) and self.period_s > 0):
            raise ValueError(f"period_s: must be > 0, got {self.period_s!r}")
        if not (math.isfinite(self.min_excitation) and self.min_excitation >= 0):
            raise ValueError(f"min_excitation: must be >= 0, got {self.min_excitation!r}")
        if not (math.isfinite(self.neighbour_timeout_s) and self.neighbour_timeout_s > 0):
            raise ValueError(f"neighbour_timeout_s: must be > 0, got {self.neighbour_timeout_s!r}")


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


@dataclass(frozen=True)
class AgentState:
    """Internal state carried from one step to the next."""

    time: float | None
    estimator: Any
    weight: WeightState
    command: tuple[float, float] = (0.0, 0.0)  # velocity of P commanded at the last step (m/s)
    heading: float = 0.0  # measured heading when that command was issued (rad)
    k_hat: tuple[float, float] | None = None  # the estimator's gain output for ``estimator``
    cell_neighbours: tuple[int, ...] = ()  # ids bounding the last cell (the search hint)


@dataclass(frozen=True)
class StepResult:
    """The command (v m/s, omega rad/s), the new state, and what the step computed."""

    v: float
    omega: float
    state: AgentState
    point: np.ndarray  # P, the generator point (m)
    cell: Cell | None  # None when the cell is empty
    target: np.ndarray  # where P is driven (m)
    k_hat: np.ndarray  # estimated gain per axis (1/s)
    weight: float  # m^2
    delta: float  # m^2
    command: Command
    diagnostics: dict = field(default_factory=dict)


class Agent:
    """The algorithm of one robot ``id`` in workspace ``ws`` under ``density`` (None: uniform)."""

    def __init__(self, id: int, params: AgentParams, ws: Workspace, density=None) -> None:
        if not isinstance(params, AgentParams):
            raise ValueError(f"params: expected AgentParams, got {type(params).__name__}")
        if not isinstance(ws, Workspace):
            raise ValueError(f"ws: expected a Workspace, got {type(ws).__name__}")
        self.id = int(id)
        self.params = params
        self.ws = ws
        self.density = density
        self.estimator = make_estimator(params.estimator, params.estimator_params)
        kp = params.control.kp
        self._kp = kp if isinstance(kp, tuple) else (kp, kp)

    def initial_state(self, weight: float = 0.0) -> AgentState:
        """State before the first step, with initial weight w_i(0) (m^2)."""
        est = self.estimator.initial_state()
        return AgentState(time=None, estimator=est, weight=WeightState(w=float(weight)),
                          k_hat=tuple(float(v) for v in self.estimator.gain(est)))

    def delta(self, state: AgentState) -> float:
        """delta_i = w_i - f(K_hat_i) of eq. 30 (m^2): what the agent tells its neighbours."""
        return state.weight.w - math.hypot(*state.k_hat)

    def step(self, state: AgentState, pose, twist, radius: float, neighbours, t: float
             ) -> StepResult:
        """One control step at time t (s) from measured pose (x, y, th), measured twist
        (v, omega) over the last step, own uncertainty radius (m) and the neighbour table."""
        p = self.params
        cp = p.control
        x, y, th = _finite3("pose", pose)
        v_meas, w_meas = _finite2("twist", twist)
        r_i = float(radius)
        if not (math.isfinite(r_i) and r_i >= 0):
            raise ValueError(f"radius: must be finite and >= 0, got {radius!r}")
        c, s = math.cos(th), math.sin(th)
        point = np.array([x + cp.l * c, y + cp.l * s])
        dt = 0.0 if state.time is None else float(t) - state.time
        if dt < 0 or not math.isfinite(dt):
            raise ValueError(f"t: must not go back in time ({t!r} after {state.time!r})")

        # 2. Weight law (eqs. 30-31) on exactly what was published at this step: the agent's
        # delta from its weight and K_hat before this step's updates, the neighbours' deltas, and
        # N_i from the published neighbour lists, so that N is symmetric and the exchange is
        # antisymmetric: sum_i w_i is conserved (eq. 38).
        fresh = [n for n in neighbours
                 if n.id != self.id and float(t) - n.stamp <= p.neighbour_timeout_s]
        k_hat_pub = state.k_hat
        mine = set(state.cell_neighbours)
        deltas = [nb.delta for nb in fresh if nb.id in mine or self.id in nb.neighbours]

        # 3. Estimator: pdot over the last step against the command of that step.
        est_state = state.estimator
        if dt > 0:
            kp = self._kp
            live = [abs(u) >= p.min_excitation for u in state.command]
            if live[0] or live[1]:
                # P's velocity at the instant the command was issued: the executed twist mapped
                # with that instant's heading, the same rotation that produced the command.
                c0, s0 = math.cos(state.heading), math.sin(state.heading)
                pdot = (c0 * v_meas - s0 * cp.l * w_meas, s0 * v_meas + c0 * cp.l * w_meas)
                # Finite floats by construction, so the sample skips its per-field checks.
                sample = new_frozen(
                    Measurement,
                    pdot=(pdot[0] if live[0] else 0.0, pdot[1] if live[1] else 0.0),
                    y=(-state.command[0] / kp[0] if live[0] else 0.0,
                       -state.command[1] / kp[1] if live[1] else 0.0))
                est_state = self.estimator.step(est_state, sample, dt)
        k_hat = self.estimator.gain(est_state) if est_state is not state.estimator \
            else np.asarray(state.k_hat)

        # 4. The cell of P among the fresh neighbours, with the published weights.
        positions = np.array([(point[0], point[1])] + [nb.position for nb in fresh], dtype=float)
        radii = np.array([r_i] + [nb.radius for nb in fresh], dtype=float)
        weights = np.array([state.weight.w] + [nb.weight for nb in fresh], dtype=float)
        index = {nb.id: k for k, nb in enumerate(fresh, start=1)}
        hint = [index[j] for j in state.cell_neighbours if j in index]
        cell = build_cell(0, positions, radii, weights, self.ws, hint)
        target, fallback = self._target(cell, positions, radii, weights)
        bounding = {fresh[k - 1].id for k in cell.neighbors}
        mass = cell.mass(self.density) if p.weights.law == "pierson" else None
        w_state = weight_step(state.weight, k_hat_pub, deltas, dt, p.weights, mass) if dt > 0 \
            else state.weight

        # 5. Control toward the target.
        others = positions[1:]
        guard_r = radii[1:] + cp.rho + r_i
        cmd = unicycle_command((x, y, th), target, p.period_s, cp,
                               others=others if len(others) else None,
                               radii=guard_r if len(others) else None)
        new_state = AgentState(time=float(t), estimator=est_state, weight=w_state,
                               command=cmd.point_velocity, heading=th,
                               k_hat=(float(k_hat[0]), float(k_hat[1])),
                               cell_neighbours=tuple(sorted(bounding)))
        delta = w_state.w - math.hypot(float(k_hat[0]), float(k_hat[1]))
        diag = {
            "empty_cell": cell.is_empty,
            "fallback": fallback,
            "site_outside_cell": (not cell.is_empty) and not _contains(cell, point),
            "neighbours_used": len(fresh),
            "neighbours_dropped": len(neighbours) - len(fresh),
            "guarded": cmd.guarded,
            "saturation": cmd.scale,
        }
        return StepResult(v=cmd.v, omega=cmd.omega, state=new_state, point=point,
                          cell=None if cell.is_empty else cell, target=target, k_hat=k_hat,
                          weight=w_state.w, delta=delta, command=cmd, diagnostics=diag)

    def _target(self, cell: Cell, positions, radii, weights) -> tuple[np.ndarray, str]:
        """Mass centroid of the cell; for an empty cell the power cell's, then Voronoi's."""
        if not cell.is_empty:
            c = cell.centroid if self.density is None else cell.mass_centroid(self.density)
            if math.isfinite(c[0]) and math.isfinite(c[1]):
                return c, ""
            return cell.centroid, "uniform-centroid"
        power = gpvd_cell(0, positions, np.zeros_like(radii), weights, self.ws)
        if not power.is_empty:
            return power.centroid, "power-cell"
        vor = gpvd_cell(0, positions, np.zeros_like(radii), np.zeros_like(weights), self.ws)
        if not vor.is_empty:
            return vor.centroid, "voronoi-cell"
        return positions[0].copy(), "hold"


def _contains(cell: Cell, point: np.ndarray) -> bool:
    """Whether P satisfies eq. 1 of its own cell (the boundary's pole is P exactly then)."""
    return cell.boundary is not None and cell.boundary.from_site


def _finite3(name, value) -> tuple[float, float, float]:
    try:
        a, b, c = value
        a, b, c = float(a), float(b), float(c)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected three numbers") from None
    if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(c)):
        raise ValueError(f"{name}: contains NaN or infinite values")
    return a, b, c


def _finite2(name, value) -> tuple[float, float]:
    try:
        a, b = value
        a, b = float(a), float(b)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected two numbers") from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ValueError(f"{name}: contains NaN or infinite values")
    return a, b
