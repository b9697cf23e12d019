"""Tests of simworld.world.localisation: bounded, seeded, time-correlated localisation error."""

from __future__ import annotations

import math

import numpy as np
import pytest

from simworld.world.localisation import LocalisationNoise, smooth_ou_transition, squash_to_disk


def _run(model: LocalisationNoise, steps: int, dt: float) -> np.ndarray:
    out = np.empty((steps, model.n, 2))
    for k in range(steps):
        model.advance(dt)
        out[k] = model.position_error
    return out


@pytest.mark.parametrize("dt, spread", [(0.05, 1.0), (10.0, 1.0), (0.05, 30.0), (3.0, 1000.0)])
def test_error_always_inside_the_uncertainty_radius(dt, spread):
    radii = np.array([0.1, 0.1, 0.05, 0.3, 0.0, 1e-3, 0.1, 0.2])
    model = LocalisationNoise(radii, seed=4, spread=spread, tau_s=2.0)
    errors = _run(model, 6000, dt)
    norms = np.linalg.norm(errors, axis=2)
    assert np.all(norms[:, radii > 0] < radii[radii > 0])
    assert np.all(norms[:, radii == 0] == 0.0)
    # it is not trivially small either: the error reaches far into the disk
    assert np.all(norms[:, radii > 0].max(axis=0) > 0.8 * radii[radii > 0])


def test_measured_pose_is_within_radius_of_truth():
    rng = np.random.default_rng(0)
    n = 12
    radii = rng.uniform(0.02, 0.2, n)
    model = LocalisationNoise(radii, seed=9, heading_bound=0.05)
    truth = np.column_stack([rng.uniform(0, 10, n), rng.uniform(0, 10, n), rng.uniform(-math.pi, math.pi, n)])
    for _ in range(2000):
        model.advance(0.05)
        truth[:, 2] += 0.01
        measured = model.measure(truth)
        assert np.all(np.hypot(*(measured[:, :2] - truth[:, :2]).T) < radii)
        dth = np.mod(measured[:, 2] - truth[:, 2] + math.pi, 2 * math.pi) - math.pi
        assert np.all(np.abs(dth) < 0.05)
        assert np.all(measured[:, 2] >= -math.pi) and np.all(measured[:, 2] < math.pi)
    with pytest.raises(ValueError, match="true_poses"):
        model.measure(truth[:3])


def test_heading_is_exact_by_default():
    model = LocalisationNoise([0.1, 0.1], seed=1)
    truth = np.array([[1.0, 2.0, 0.5], [3.0, 4.0, -1.0]])
    for _ in range(50):
        model.advance(0.1)
        assert np.array_equal(model.measure(truth)[:, 2], truth[:, 2])


def test_same_seed_same_errors_other_seed_other_errors():
    radii = [0.1, 0.1, 0.1]
    a = _run(LocalisationNoise(radii, seed=123), 300, 0.05)
    b = _run(LocalisationNoise(radii, seed=123), 300, 0.05)
    c = _run(LocalisationNoise(radii, seed=124), 300, 0.05)
    assert np.array_equal(a, b)
    assert np.min(np.abs(a - c).max(axis=0)) > 1e-3  # every robot differs under the other seed


def test_robot_stream_depends_on_its_id_not_on_the_fleet():
    pair = _run(LocalisationNoise([0.1, 0.2], seed=5, ids=[3, 7]), 700, 0.05)
    alone = _run(LocalisationNoise([0.2], seed=5, ids=[7]), 700, 0.05)
    assert np.array_equal(pair[:, 1], alone[:, 0])
    swapped = _run(LocalisationNoise([0.2, 0.1], seed=5, ids=[7, 3]), 700, 0.05)
    assert np.array_equal(swapped[:, 0], pair[:, 1]) and np.array_equal(swapped[:, 1], pair[:, 0])


def test_error_is_smooth_in_time_and_centred():
    radii = np.full(20, 0.1)
    model = LocalisationNoise(radii, seed=77, tau_s=5.0)
    dt = 0.05
    errors = _run(model, 20000, dt)  # 1000 s = 200 time constants
    first = np.linalg.norm(np.diff(errors, axis=0), axis=2)
    second = np.linalg.norm(np.diff(errors, n=2, axis=0), axis=2)
    # a drift: apparent velocity of the error about r / (2 tau), far below robot speeds ...
    assert first.mean() / dt < 0.1 / 5.0
    # ... and differentiable: second differences are much smaller than first differences
    # (a rough random walk would give a ratio near sqrt(2))
    assert second.mean() < 0.3 * first.mean()
    assert np.all(np.abs(errors.mean(axis=0)) < 0.3 * 0.1)
    # correlation at a lag of 2 tau: (1 + 2) exp(-2) = 0.41 for the latent process
    x = errors[:, :, 0]
    lag = 200
    corr = np.mean(x[:-lag] * x[lag:]) / np.mean(x * x)
    assert 0.25 < corr < 0.6


def test_statistics_do_not_depend_on_the_step_size():
    radii = np.full(40, 0.1)
    fine = _run(LocalisationNoise(radii, seed=2, tau_s=1.0), 8000, 0.05)  # 400 s
    coarse = _run(LocalisationNoise(radii, seed=3, tau_s=1.0), 800, 0.5)  # 400 s
    rms_fine = np.sqrt(np.mean(np.sum(fine**2, axis=2)))
    rms_coarse = np.sqrt(np.mean(np.sum(coarse**2, axis=2)))
    assert rms_fine == pytest.approx(rms_coarse, rel=0.1)
    assert 0.05 < rms_fine < 0.09  # about 0.7 r for spread 1


def test_zero_step_keeps_the_error():
    model = LocalisationNoise([0.1, 0.05], seed=8)
    before = model.position_error
    model.advance(0.0)
    assert np.array_equal(model.position_error, before)
    model.advance(0.05)
    assert not np.array_equal(model.position_error, before)
    assert model.time == pytest.approx(0.05)


def test_squash_to_disk():
    z = np.array([[0.0, 0.0], [1e-6, -2e-6], [3.0, 4.0], [1e6, -1e6], [-1e150, 0.0]])
    e = squash_to_disk(z, 0.1)
    norms = np.linalg.norm(e, axis=1)
    assert np.all(norms <= 0.1)
    assert np.allclose(e[1], 0.1 * z[1])  # linear near the centre
    assert norms[2] == pytest.approx(0.1 * 5 / math.sqrt(26))
    assert np.allclose(e[2] / norms[2], [0.6, 0.8])  # direction preserved


@pytest.mark.parametrize("dt", [1e-6, 0.05, 1.0, 7.0, 100.0])
def test_transition_is_exact_and_keeps_the_stationary_law(dt):
    tau = 5.0
    phi, chol = smooth_ou_transition(dt, tau)
    stationary = np.array([[1.0, 0.5], [0.5, 0.5]])
    assert np.allclose(phi @ stationary @ phi.T + chol @ chol.T, stationary, rtol=0, atol=1e-14)
    # noise covariance against a direct quadrature of int_0^dt Phi(s) B B^T Phi(s)^T ds
    s = np.linspace(0.0, dt, 20001)
    h = s / tau
    g = (2.0 / tau) * np.exp(-2.0 * h)
    q = np.array([[np.trapezoid(g, s), np.trapezoid(g * h, s)], [np.trapezoid(g * h, s), np.trapezoid(g * h * h, s)]])
    scale = max(np.abs(q).max(), 1e-300)
    assert np.allclose(chol @ chol.T, q, rtol=1e-6, atol=1e-7 * scale)
    assert np.allclose(phi, np.exp(-dt / tau) * np.array([[1.0, 0.0], [dt / tau, 1.0]]))
    zero_phi, zero_chol = smooth_ou_transition(0.0, tau)
    assert np.array_equal(zero_phi, np.eye(2)) and np.array_equal(zero_chol, np.zeros((2, 2)))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(radii=[0.1, -0.1], seed=1), "radii"),
        (dict(radii=[0.1, float("nan")], seed=1), "radii"),
        (dict(radii=[0.1], seed=-1), "seed"),
        (dict(radii=[0.1], seed=1.5), "seed"),
        (dict(radii=[0.1], seed=True), "seed"),
        (dict(radii=[0.1, 0.1], seed=1, ids=[2, 2]), "ids"),
        (dict(radii=[0.1, 0.1], seed=1, ids=[2]), "ids"),
        (dict(radii=[0.1], seed=1, tau_s=0.0), "tau_s"),
        (dict(radii=[0.1], seed=1, spread=-1.0), "spread"),
        (dict(radii=[0.1], seed=1, heading_bound=4.0), "heading_bound"),
        (dict(radii=[0.1], seed=1, grid_s=0.0), "grid_s"),
        (dict(radii=[0.1], seed=1, grid_s=math.inf), "grid_s"),
    ],
)
def test_bad_arguments_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        LocalisationNoise(**kwargs)
    if match == "radii":
        return
    with pytest.raises(ValueError, match="dt"):
        LocalisationNoise([0.1], seed=1).advance(-1.0)


def test_a_grid_gives_one_realisation_whatever_the_sampling_rate():
    """The lockstep world samples at the control rate, the world process at three times it:
    with the control period as the grid both see the same error at the same times."""
    radii = np.array([0.1, 0.2, 0.05])
    kw = dict(seed=11, ids=[1, 5, 9], heading_bound=0.1)
    coarse = LocalisationNoise(radii, grid_s=0.05, **kw)
    fine = LocalisationNoise(radii, grid_s=0.05, **kw)
    plain = LocalisationNoise(radii, **kw)  # no grid, stepped at the grid's own period
    for _k in range(400):
        for j in range(3):
            fine.advance(0.05 / 3)
            if j < 2:  # between grid points: interpolated, still inside the disk
                assert np.all(np.linalg.norm(fine.position_error, axis=1) < radii)
        coarse.advance(0.05)
        plain.advance(0.05)
        assert np.array_equal(coarse.position_error, plain.position_error)
        assert np.allclose(fine.position_error, coarse.position_error, rtol=0, atol=1e-12)
        assert np.allclose(fine.heading_error, coarse.heading_error, rtol=0, atol=1e-12)
    # and between grid points the error moves smoothly from one to the next
    a = LocalisationNoise(radii, grid_s=0.05, **kw)
    a.advance(0.05)
    e0 = a.position_error
    a.advance(0.05)
    e1 = a.position_error
    b = LocalisationNoise(radii, grid_s=0.05, **kw)
    b.advance(0.075)
    mid = b.position_error
    assert np.all(np.linalg.norm(mid - 0.5 * (e0 + e1), axis=1) < 1e-3 * radii)
    # whereas without a grid the realisation depends on the step
    other = LocalisationNoise(radii, **kw)
    for _ in range(3):
        other.advance(0.05 / 3)
    assert not np.allclose(other.position_error, e0, atol=1e-6)


@pytest.mark.parametrize("grid_s", [None, 0.05])
def test_without_drift_the_first_error_is_kept(grid_s):
    drifting = LocalisationNoise([0.1, 0.05, 0.2], seed=3, grid_s=grid_s)
    frozen = LocalisationNoise([0.1, 0.05, 0.2], seed=3, grid_s=grid_s, drift=False)
    first = frozen.position_error
    assert np.array_equal(first, drifting.position_error)  # the same draw at t = 0
    assert np.all(np.hypot(*first.T) < [0.1, 0.05, 0.2]) and np.all(np.hypot(*first.T) > 0.0)
    for _ in range(40):
        frozen.advance(0.05)
        drifting.advance(0.05)
        assert np.array_equal(frozen.position_error, first)
        truth = np.array([[1.0, 2.0, 0.3], [0.0, 0.5, -1.0], [4.0, 4.0, 3.0]])
        assert np.array_equal(frozen.measure(truth)[:, :2], truth[:, :2] + first)
    assert frozen.time == pytest.approx(2.0)
    assert not np.allclose(drifting.position_error, first)  # the default drifts
