"""The lockstep world one control step at a time, for notebooks and learning environments.

``LockstepStepper`` holds what ``simworld.lockstep.run_lockstep`` holds (the world, the bounded
localisation error, one ``Agent`` per robot, the published weights and deltas) and advances it one
control period per ``step``. Without an argument a step applies every agent's own command (the
paper's law), so a run of steps reproduces ``run_lockstep`` bit for bit
(tests/test_stepping.py). With ``point_velocities`` (n, 2), m/s, P's velocity of each robot comes
from the caller instead: it is turned into (v, omega) by eq. 15, saturated as the agents saturate
theirs, and becomes the command the agent's estimator pairs with the motion it measures next
(so K_hat keeps learning from what was really commanded). The world is the scenario's
``[sensing]`` one (``simworld.world.kobuki.make_world``, as ``run_lockstep``'s): the agents
measure the twist its drive and sensors give.

Each step returns a ``StepView``: what the agents computed at the step's time (cells, centroids,
weights, their own commands) and the coverage cost H of eq. 7 as ``run_lockstep`` records it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from simworld.world.kobuki import make_world
from simworld.world.localisation import LocalisationNoise
from swarm.agent import Agent, AgentState, NeighbourArrays, StepResult
from swarm.config import DEFAULT_ESTIMATOR
from swarm.control import offset_point, point_velocity, saturate, unicycle_from_point_velocity
from swarm.geometry import Cell, workspace_mass
from swarm.mission.build import agent_params_of, density_of, workspace_of
from swarm.mission.scenario import Scenario
from swarm.rooms import RoomCell


@dataclass(frozen=True)
class StepView:
    """The fleet at step ``k`` (time ``t``, s), in scenario order (n robots).

    poses (n, 3) true (x, y, theta); measured (n, 3) what the agents saw; points (n, 2) P (m);
    targets (n, 2) centroids C (m); point_velocities (n, 2) the P velocity each agent's own law
    commands (m/s); commands (n, 2) its (v m/s, omega rad/s); k_hat (n, 2) 1/s; weights, areas
    (m^2), masses (n,); cells (None for an empty one); cost: H of eq. 7 (sum of the cells' second
    moments minus weight times mass).
    """

    k: int
    t: float
    poses: np.ndarray
    measured: np.ndarray
    points: np.ndarray
    targets: np.ndarray
    point_velocities: np.ndarray
    commands: np.ndarray
    k_hat: np.ndarray
    weights: np.ndarray
    areas: np.ndarray
    masses: np.ndarray
    cells: tuple[Cell | RoomCell | None, ...]
    cost: float


class LockstepStepper:
    """Scenario ``sc`` under ``estimator`` and ``weight_law``, one control step per ``step``
    (``seed``: the localisation noise's and the Kobuki sensors', default the scenario's)."""

    def __init__(self, sc: Scenario, estimator: str = DEFAULT_ESTIMATOR, weight_law: str = "paper",
                 seed: int | None = None) -> None:
        self.scenario = sc
        self.estimator = estimator
        self.weight_law = weight_law
        self.seed = sc.seed if seed is None else int(seed)
        self.dt = float(sc.dt)
        self.ids = sc.ids()
        self.radii = sc.radii()
        self.workspace = workspace_of(sc)
        self.density = density_of(sc)
        self.workspace_mass = (self.workspace.area if self.density is None
                               else workspace_mass(self.workspace, self.density))
        self._params = agent_params_of(sc, estimator, weight_law)
        self.reset()

    @property
    def n(self) -> int:
        return len(self.ids)

    @property
    def n_steps(self) -> int:
        """Steps in the scenario's duration (``run_lockstep``'s default length)."""
        return int(round(self.scenario.duration_s / self.dt))

    def reset(self) -> StepView:
        """Back to the scenario's initial poses and states; the view of step 0."""
        sc = self.scenario
        # the [sensing] table's drive and sensors, their noise on the stepper's seed
        self.world = make_world(sc if self.seed == sc.seed else dataclasses.replace(sc, seed=self.seed))
        self.noise = LocalisationNoise(self.radii, self.seed, ids=self.ids,
                                       tau_s=sc.localisation.tau_s, spread=sc.localisation.spread,
                                       heading_bound=sc.localisation.heading_bound_rad,
                                       grid_s=sc.dt, drift=sc.localisation.drift)
        self.agents = [Agent(int(i), self._params, self.workspace, self.density) for i in self.ids]
        self.states: list[AgentState] = [a.initial_state(0.0) for a in self.agents]
        self._published_w = [s.weight.w for s in self.states]
        self._published_d = [a.delta(s) for a, s in zip(self.agents, self.states)]
        self._twist = np.zeros((self.n, 2))
        self.k = 0
        self.view = self._compute()
        return self.view

    def step(self, point_velocities: np.ndarray | None = None) -> StepView:
        """Advance one control period: apply the agents' own commands (None) or the P velocities
        given (n, 2) m/s; the view of the next step."""
        pr = self.scenario.params
        view = self.view
        if point_velocities is None:
            commands = view.commands
        else:
            u = np.asarray(point_velocities, dtype=float).reshape(self.n, 2)
            if not np.all(np.isfinite(u)):
                raise ValueError("point_velocities: contain NaN or infinite values")
            th = view.measured[:, 2]
            v, omega = unicycle_from_point_velocity(u, th, pr.l)
            v, omega, _ = saturate(v, omega, pr.v_max, pr.omega_max)
            commands = np.column_stack([v, omega])
            # the estimator pairs its next measured motion with what was really commanded
            self.states = [dataclasses.replace(
                s, command=tuple(point_velocity(float(v[i]), float(omega[i]), float(th[i]),
                                                pr.l).tolist()))
                for i, s in enumerate(self.states)]
        self.world.step(np.array(commands), self.dt)
        self.noise.advance(self.dt)
        self._twist = self.world.measured_twist
        self.k += 1
        self.view = self._compute()
        return self.view

    def _compute(self) -> StepView:
        """Every agent's step at the current time, as ``run_lockstep`` runs it."""
        t = self.k * self.dt
        l = self.scenario.params.l
        measured = self.noise.measure(self.world.poses)
        points = offset_point(measured, l)
        table = NeighbourArrays(self.ids, points, self.radii, self._published_w,
                                self._published_d, np.full(self.n, t),
                                [s.cell_neighbours for s in self.states])
        poses_k, twists_k, radii_k = measured.tolist(), self._twist.tolist(), self.radii.tolist()
        results: list[StepResult] = [
            self.agents[i].step_table(self.states[i], poses_k[i], twists_k[i], radii_k[i], table, t)
            for i in range(self.n)]
        cost, areas, masses = 0.0, [], []
        for i, res in enumerate(results):
            self.states[i] = res.state
            cell = res.cell
            if cell is None:
                areas.append(0.0)
                masses.append(0.0)
                continue
            if self.density is None:
                mass, second = cell.area, cell.second
            else:
                m = cell.moments(self.density)
                mass, second = m.mass, m.second
            cost += second - cell.weight * mass
            areas.append(cell.area)
            masses.append(mass)
        self._published_w = [r.weight for r in results]
        self._published_d = [r.delta for r in results]
        return StepView(
            k=self.k, t=t, poses=self.world.poses.copy(), measured=np.asarray(measured),
            points=np.array([r.point for r in results]),
            targets=np.array([r.target for r in results]),
            point_velocities=np.array([r.command.point_velocity for r in results]),
            commands=np.array([(r.v, r.omega) for r in results]),
            k_hat=np.array([r.k_hat for r in results]),
            weights=np.array(self._published_w), areas=np.array(areas), masses=np.array(masses),
            cells=tuple(r.cell for r in results), cost=float(cost))
