"""The PettingZoo environment over the lockstep world (simworld/coverage_env.py): PettingZoo's
own API test, the paper's law as reference policy, the reward as the cost's decrease."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pettingzoo")

from pettingzoo.test import parallel_api_test  # noqa: E402

from simworld.coverage_env import CoverageEnv, run_policy  # noqa: E402
from simworld.lockstep import run_lockstep  # noqa: E402
from swarm.mission.scenario import load_scenario  # noqa: E402


def test_passes_pettingzoo_parallel_api_test():
    parallel_api_test(CoverageEnv("turtlebot-2", duration_s=1.0), num_cycles=25)


def test_reference_policy_is_the_papers_law_and_rewards_sum_to_the_cost_decrease():
    env = CoverageEnv("turtlebot-2", duration_s=1.0)
    out = run_policy(env)
    rec = run_lockstep(load_scenario("turtlebot-2"), duration_s=1.0, frame_every_s=0)
    assert np.allclose(out["costs"], rec.cost, rtol=0, atol=1e-9)
    assert out["return"] == pytest.approx(rec.cost[0] - rec.cost[-1], abs=1e-9)


def test_observation_layout():
    env = CoverageEnv("paper-15", max_neighbours=3, duration_s=0.2)
    obs, infos = env.reset(seed=7)
    assert set(obs) == set(env.possible_agents) and len(obs) == 15
    x = obs["robot_1"]
    assert x.dtype == np.float32 and x.shape == (5 + 5 * 3 + 5,)
    v = env.view
    assert np.allclose(x[:3], v.measured[0], atol=1e-5)  # own measured pose
    assert x[9] == 1.0 and x[24] == 0.0  # a neighbour's flag; the cell is not empty
    assert np.hypot(*x[5:7]) <= np.hypot(*x[10:12]) <= np.hypot(*x[15:17])  # nearest first
    assert "reference_action" in infos["robot_1"]
    with pytest.raises(ValueError, match="not finite"):
        env.step({"robot_1": np.array([np.nan, 0.0])})


def test_a_worse_policy_earns_less():
    env = CoverageEnv("turtlebot-2", duration_s=3.0)
    paper = run_policy(env)
    still = run_policy(env, lambda obs, e: {a: np.zeros(2, np.float32) for a in e.agents})
    assert paper["return"] > still["return"]
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})
