"""The lockstep world one step at a time (simworld/stepping.py): the paper's law gives
run_lockstep's numbers bit for bit; P velocities from outside drive the robots."""

from __future__ import annotations

import numpy as np
import pytest

from simworld.lockstep import run_lockstep
from simworld.stepping import LockstepStepper
from swarm.mission.scenario import load_scenario


@pytest.mark.parametrize("name", ["turtlebot-2", "paper-15"])
def test_steps_reproduce_run_lockstep_bit_for_bit(name):
    sc = load_scenario(name)
    rec = run_lockstep(sc, duration_s=0.5, frame_every_s=0)
    st = LockstepStepper(sc)
    views = [st.view] + [st.step() for _ in range(len(rec.t) - 1)]
    for k, v in enumerate(views):
        assert v.k == k and v.t == pytest.approx(rec.t[k])
        assert np.array_equal(v.poses, rec.poses[k])
        assert np.array_equal(v.points, rec.points[k])
        assert np.array_equal(v.targets, rec.targets[k])
        assert np.array_equal(v.k_hat, rec.k_hat[k])
        assert np.array_equal(v.weights, rec.weights[k])
        assert np.array_equal(v.commands, rec.commands[k])
        assert v.cost == rec.cost[k]
    again = st.reset()
    assert again.k == 0 and np.array_equal(again.poses, rec.poses[0])


def test_point_velocities_drive_the_points():
    sc = load_scenario("turtlebot-2")
    st = LockstepStepper(sc)
    # the agents' own P velocities, given back: the paper's law up to rounding
    ref = run_lockstep(sc, duration_s=0.5, frame_every_s=0)
    for k in range(1, len(ref.t)):
        v = st.step(st.view.point_velocities)
        assert np.allclose(v.poses, ref.poses[k], atol=1e-12)
    # standing still: the points stay (the world's motion is the commanded one)
    st.reset()
    p0 = st.view.poses.copy()
    for _ in range(5):
        v = st.step(np.zeros((st.n, 2)))
    assert np.allclose(v.poses, p0, atol=1e-12)
    # a push along +x moves P along +x, within the speed limit
    st.reset()
    start = st.view.points.copy()
    for _ in range(5):
        v = st.step(np.tile([0.05, 0.0], (st.n, 1)))
    moved = v.points - start
    assert np.all(moved[:, 0] > 0.0) and np.all(np.abs(moved[:, 1]) < moved[:, 0])
    with pytest.raises(ValueError, match="NaN"):
        st.step(np.full((st.n, 2), np.nan))
