"""A PettingZoo ``ParallelEnv`` over the lockstep world: learn a coverage policy and compare it
with the paper's law (``pip install -e '.[rl]'``; docs/api.md).

One agent per robot (``robot_<id>``), one environment step per control period of the scenario.

* Action: the velocity of the robot's point P (m/s, a (2,) float32 box of +-v_max per axis). It
  is driven as the paper drives its own command: eq. 15 to (v, omega), then the common
  saturation; the robot's estimator pairs it with the motion it measures (simworld/stepping.py).
* Observation (float32): the robot's own measured pose (x, y m, theta rad), uncertainty radius
  r_i (m) and weight w_i (m^2); the ``max_neighbours`` nearest other robots by P, each as the
  offset of their P from ours (m), their r_j and w_j and 1 (rows of zeros when there are
  fewer); its own cell's summary: area (m^2), mass, the offset of its centroid C from P (m) and
  1 when the cell is empty.
* Reward: the decrease of the fleet's coverage cost H (eq. 7, as ``run_lockstep`` records it)
  over the step, the same for every robot (a cooperative task).
* The episode is truncated after the scenario's duration (or ``duration_s``); nothing
  terminates it earlier.

``reference_actions()`` is the paper's law: every robot's own command (collision guard and
saturation included) as a P velocity, so a learned policy can be run against it on the same
seed. ``infos[agent]["reference_action"]`` holds the same after each step.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from simworld.stepping import LockstepStepper, StepView
from swarm.config import DEFAULT_ESTIMATOR
from swarm.mission.scenario import Scenario, load_scenario

OWN, NEIGHBOUR, CELL = 5, 5, 5
"""Observation entries: own pose, r and w; per neighbour; of the cell summary."""


class CoverageEnv(ParallelEnv):
    """The coverage task of ``scenario`` (a Scenario, a bundled name or a TOML path) under
    ``estimator`` (see the module docstring)."""

    metadata = {"name": "swarm_coverage_v0", "render_modes": []}

    def __init__(self, scenario: Scenario | str = "paper-15", estimator: str = DEFAULT_ESTIMATOR,
                 max_neighbours: int = 6, duration_s: float | None = None) -> None:
        sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        if max_neighbours < 0:
            raise ValueError(f"max_neighbours: must be >= 0, got {max_neighbours}")
        self.scenario, self.estimator = sc, estimator
        self.max_neighbours = int(max_neighbours)
        self._stepper = LockstepStepper(sc, estimator)
        dt = self._stepper.dt
        self.max_steps = self._stepper.n_steps if duration_s is None \
            else max(1, int(round(float(duration_s) / dt)))
        self.possible_agents = [f"robot_{int(i)}" for i in self._stepper.ids]
        self.agents: list[str] = []
        self._obs_space = spaces.Box(-np.inf, np.inf, (OWN + NEIGHBOUR * self.max_neighbours + CELL,),
                                     np.float32)
        v = float(sc.params.v_max)
        self._act_space = spaces.Box(-v, v, (2,), np.float32)
        self._cost = 0.0

    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Box:
        return self._act_space

    @property
    def view(self) -> StepView:
        """The lockstep world's current step (simworld.stepping.StepView)."""
        return self._stepper.view

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Back to the scenario's start; ``seed`` reseeds the localisation noise and the Kobuki
        sensors (default: the scenario's seed)."""
        if seed is not None:
            self._stepper = LockstepStepper(self.scenario, self.estimator, seed=seed)
        view = self._stepper.reset()
        self.agents = list(self.possible_agents)
        self._cost = view.cost
        return self._observations(view), self._infos(view)

    def reference_actions(self) -> dict[str, np.ndarray]:
        """The paper's law at the current step: each robot's own command as P's velocity (m/s,
        float64: in float32 the law would be rounded, 1e-8 m/s)."""
        pv = self.view.point_velocities
        return {a: pv[i] for i, a in enumerate(self.possible_agents) if a in self.agents}

    def step(self, actions: dict[str, Any]) -> tuple[dict[str, np.ndarray], dict[str, float],
                                                     dict[str, bool], dict[str, bool],
                                                     dict[str, dict[str, Any]]]:
        """Apply each robot's P velocity (a robot without one follows the paper's law)."""
        if not self.agents:
            raise RuntimeError("step() after the episode ended: call reset()")
        u = self.view.point_velocities.copy()
        low, high = self._act_space.low.astype(float), self._act_space.high.astype(float)
        for i, agent in enumerate(self.possible_agents):
            if agent in actions and actions[agent] is not None:
                a = np.asarray(actions[agent], dtype=float).reshape(2)
                if not np.all(np.isfinite(a)):
                    raise ValueError(f"actions[{agent!r}]: not finite: {a}")
                u[i] = np.clip(a, low, high)
        view = self._stepper.step(u)
        reward = float(self._cost - view.cost)
        self._cost = view.cost
        done = self._stepper.k >= self.max_steps
        obs = self._observations(view)
        rewards = {a: reward for a in self.agents}
        terminations = {a: False for a in self.agents}
        truncations = {a: done for a in self.agents}
        infos = self._infos(view)
        if done:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def _observations(self, view: StepView) -> dict[str, np.ndarray]:
        n, k = len(self.possible_agents), self.max_neighbours
        p = view.points
        radii = self._stepper.radii
        out = {}
        for i, agent in enumerate(self.possible_agents):
            x = np.zeros(self._obs_space.shape, dtype=np.float64)
            x[0:3] = view.measured[i]
            x[3], x[4] = radii[i], view.weights[i]
            if k and n > 1:
                d = p - p[i]
                dist = np.hypot(d[:, 0], d[:, 1])
                dist[i] = np.inf
                nearest = np.argsort(dist, kind="stable")[:min(k, n - 1)]
                for row, j in enumerate(nearest):
                    base = OWN + NEIGHBOUR * row
                    x[base:base + NEIGHBOUR] = (d[j, 0], d[j, 1], radii[j], view.weights[j], 1.0)
            c = OWN + NEIGHBOUR * k
            empty = view.cells[i] is None
            off = (0.0, 0.0) if empty else tuple(view.targets[i] - p[i])
            x[c:c + CELL] = (view.areas[i], view.masses[i], off[0], off[1], float(empty))
            out[agent] = x.astype(np.float32)
        return out

    def _infos(self, view: StepView) -> dict[str, dict[str, Any]]:
        pv = view.point_velocities
        return {a: {"cost": view.cost, "t": view.t, "reference_action": pv[i].copy()}
                for i, a in enumerate(self.possible_agents) if a in self.agents}


def run_policy(env: CoverageEnv, policy: Any = None, seed: int | None = None) -> dict[str, Any]:
    """One episode under ``policy(observations, env) -> actions`` (None: the paper's law);
    the rewards' sum (= H at the start minus H at the end) and the cost at every step."""
    obs, _ = env.reset(seed=seed)
    costs, total = [env.view.cost], 0.0
    while env.agents:
        actions = env.reference_actions() if policy is None else policy(obs, env)
        obs, rewards, _, _, _ = env.step(actions)
        total += next(iter(rewards.values()))
        costs.append(env.view.cost)
    return {"return": total, "costs": np.array(costs)}
