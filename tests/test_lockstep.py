"""The lockstep fleet simulation: determinism, conservation, convergence (short runs)."""

import numpy as np
import pytest

from simworld.lockstep import run_lockstep
from simworld.run import with_sensing
from swarm.mission.build import density_of
from swarm.mission.scenario import load_scenario


@pytest.fixture(scope="module")
def turtlebots():
    """The paper's setting: its HNN on the executed twists (Corollary 1 holds exactly)."""
    return run_lockstep(with_sensing(load_scenario("turtlebot-2"), "ideal"), "hnn",
                        duration_s=40.0, frame_every_s=0)


def test_same_seed_same_run():
    sc = load_scenario("paper-15")  # the defaults: wls on the Kobuki's noisy measurements
    assert sc.sensing.preset == "kobuki"
    a = run_lockstep(sc, duration_s=1.0, frame_every_s=0)
    b = run_lockstep(sc, duration_s=1.0, frame_every_s=0)
    for name in ("poses", "points", "k_hat", "weights", "cost"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_weights_sum_is_conserved_and_estimates_converge(turtlebots):
    rec = turtlebots
    assert np.allclose(rec.weights.sum(axis=1), 0.0, atol=1e-12)
    assert np.allclose(rec.k_hat[-1], rec.true_gain, rtol=1e-3)


def test_corollary_1_deltas_meet_and_weights_follow_the_gains(turtlebots):
    rec = turtlebots
    d = rec.deltas[-1]
    assert np.ptp(d) < 1e-3
    f = np.linalg.norm(rec.true_gain, axis=1)
    assert rec.weights[-1, 0] - rec.weights[-1, 1] == pytest.approx(f[0] - f[1], abs=2e-3)


def test_degraded_robot_gets_the_smaller_region(turtlebots):
    rec = turtlebots
    assert rec.areas[-1, 0] < rec.areas[-1, 1]
    assert rec.position_error[-1].max() < 0.02
    # The cost decreases overall (eq. 7 with l = d^2).
    assert rec.cost[-1] < rec.cost[0]


def test_paper_15_short_run_is_sane():
    rec = run_lockstep(load_scenario("paper-15"), duration_s=3.0, frame_every_s=1.0)
    assert np.all(np.isfinite(rec.poses)) and np.all(np.isfinite(rec.commands))
    assert np.allclose(rec.weights.sum(axis=1), 0.0, atol=1e-12)
    assert np.abs(rec.commands[:, :, 0]).max() <= 0.65 + 1e-9
    assert len(rec.frames) >= 3 and len(rec.cells) == 15
    # Cells of one step never overlap: the areas fit in the workspace.
    assert np.all(rec.areas.sum(axis=1) <= rec.workspace.area + 1e-9)


def test_hotspot_density_is_converted():
    gm = density_of(load_scenario("hotspot-15"))
    assert gm is not None and np.all(gm.weights > 0)
