"""Gain estimators: exact HNN flow, closed-loop convergence, the authors' explicit step, the base law."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm.estimation import (
    ESTIMATOR_NAMES,
    ExplicitHnnParams,
    GradientParams,
    HnnEstimator,
    HnnParams,
    HnnState,
    Measurement,
    gain_from_theta,
    make_estimator,
    measurement_from_centroid,
    measurement_from_command,
    neuron_flow,
)

RATES = (5, 10, 20, 50, 100)
GAINS = ((0.5, 0.5), (0.9, 0.9), (1.0, 1.2))
ALPHA, BETA = 3000.0, 1.0


# --------------------------------------------------------------------------- exact neuron flow


def _rk4_reference(x0, a, y, dt, alpha, beta, n=4000):
    """Fine classical Runge-Kutta solution of x' = -(a^2 alpha tanh(x / beta) - a y)."""
    h = dt / n
    x = x0
    g = lambda v: -(a * a * alpha * math.tanh(v / beta) - a * y)  # noqa: E731
    for _ in range(n):
        k1 = g(x)
        k2 = g(x + 0.5 * h * k1)
        k3 = g(x + 0.5 * h * k2)
        k4 = g(x + h * k3)
        x += h * (k1 + 2 * k2 + 2 * k3 + k4) / 6
    return x


@pytest.mark.parametrize(
    "x0, a, y, dt, alpha, beta",
    [
        (1e-4, 0.3, 0.3 / 0.9, 0.1, 3000.0, 1.0),  # the paper's network, 10 Hz, 0.3 m/s
        (0.5, -0.2, 0.1, 0.05, 2.0, 0.5),  # far from equilibrium, non-linear region
        (-1.0, 0.1, -0.05, 0.5, 1.5, 2.0),
        (2.0, 0.05, 0.3, 0.2, 3.0, 1.0),  # |y / a| = 6 > alpha: no equilibrium
        (0.0, 0.01, -0.2, 1.0, 5.0, 0.2),  # no equilibrium, negative direction
    ],
)
def test_neuron_flow_matches_fine_reference_integration(x0, a, y, dt, alpha, beta):
    got = neuron_flow(x0, a, y, dt, alpha, beta)
    ref = _rk4_reference(x0, a, y, dt, alpha, beta)
    assert got == pytest.approx(ref, rel=1e-8, abs=1e-12)


finite = dict(allow_nan=False, allow_infinity=False)


@settings(max_examples=300, deadline=None)
@given(
    x0=st.floats(-3.0, 3.0, **finite),
    a=st.floats(-2.0, 2.0, **finite),
    theta=st.floats(-5.0, 5.0, **finite),
    dt=st.floats(1e-4, 1.0, **finite),
)
def test_neuron_flow_never_overshoots_and_is_a_semigroup(x0, a, theta, dt):
    # The exact flow stays between x0 and the equilibrium and composes: two half steps = one step.
    y = a * theta  # consistent measurement, equilibrium s* = theta
    x1 = neuron_flow(x0, a, y, dt, ALPHA, BETA)
    assert math.isfinite(x1)
    if a == 0.0:
        assert x1 == x0
        return
    x_star = BETA * math.atanh(theta / ALPHA)
    lo, hi = min(x0, x_star), max(x0, x_star)
    assert lo - 1e-15 <= x1 <= hi + 1e-15
    half = neuron_flow(neuron_flow(x0, a, y, dt / 2, ALPHA, BETA), a, y, dt / 2, ALPHA, BETA)
    scale = max(abs(x0 - x_star), 1e-300)
    assert abs(half - x1) <= 1e-9 * scale + 1e-15


def test_neuron_flow_is_stable_for_huge_stiffness():
    # rate * dt = 3000 * 0.65^2 * 0.2 ~ 250: one exact step lands on the equilibrium.
    x = neuron_flow(1e-4, 0.65, 0.65 / 0.9, 0.2, ALPHA, BETA)
    assert ALPHA * math.tanh(x / BETA) == pytest.approx(1 / 0.9, rel=1e-12)
    # rate * dt ~ 1e9: still no overflow or NaN.
    x = neuron_flow(5.0, 100.0, 50.0, 1.0, ALPHA, BETA)
    assert ALPHA * math.tanh(x / BETA) == pytest.approx(0.5, rel=1e-12)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(x0=math.nan), "x0"),
        (dict(a=math.inf), "a"),
        (dict(y=math.nan), "y"),
        (dict(dt=-0.1), "dt"),
        (dict(alpha=0.0), "alpha"),
        (dict(beta=-1.0), "beta"),
    ],
)
def test_neuron_flow_rejects_bad_input(kwargs, name):
    args = dict(x0=0.0, a=0.1, y=0.1, dt=0.1, alpha=ALPHA, beta=BETA) | kwargs
    with pytest.raises(ValueError, match=name):
        neuron_flow(**args)


# --------------------------------------------------------------------------- closed loop


def _target(t: float, kind: str) -> np.ndarray:
    """Persistently exciting target (m): a step every 4 s, or a point moving on a circle."""
    if kind == "steps":
        pts = ((0.0, 0.0), (0.25, -0.2), (-0.1, 0.2), (0.2, 0.15), (-0.2, -0.1))
        return np.array(pts[int(t // 4.0) % len(pts)], dtype=float)
    return 0.3 * np.array([math.cos(0.8 * t), math.sin(0.8 * t)])


def closed_loop(estimator, k_true, rate, kind="steps", duration=20.0, kp=1.0):
    """Holonomic P with pdot = K_true Kp (C - P) held over each step; returns K_hat per step.

    y = P - C and pdot belong to the same instant (the start of the step), as eqs. 23-24 require.
    Speeds stay below 0.65 m/s.
    """
    dt = 1.0 / rate
    k_true = np.asarray(k_true, dtype=float)
    p = np.array([0.2, -0.2])
    state = estimator.initial_state()
    out = np.empty((int(round(duration * rate)), 2))
    for k in range(out.shape[0]):
        c = _target(k * dt, kind)
        pdot = k_true * kp * (c - p)
        assert np.linalg.norm(pdot) <= 0.65
        state = estimator.step(state, measurement_from_centroid(p, c, pdot), dt)
        out[k] = estimator.gain(state)
        p = p + dt * pdot
    return out


def settling_time(k_hat, k_true, rate, tol=0.01):
    """Time (s) after which every axis stays within tol of the true gain; inf if never."""
    err = np.abs(k_hat / np.asarray(k_true) - 1.0).max(axis=1)
    bad = np.flatnonzero(err > tol)
    if bad.size == 0:
        return 0.0
    if bad[-1] == len(err) - 1:
        return math.inf
    return (bad[-1] + 1) / rate


@pytest.mark.parametrize("kind", ["steps", "circle"])
@pytest.mark.parametrize("k_true", GAINS)
@pytest.mark.parametrize("rate", RATES)
def test_hnn_converges_within_one_percent_at_every_rate(rate, k_true, kind):
    k_hat = closed_loop(make_estimator("hnn"), k_true, rate, kind, duration=12.0)
    n = len(k_hat)
    err = np.abs(k_hat / np.asarray(k_true) - 1.0)
    assert settling_time(k_hat, k_true, rate) < 3.0
    assert err[n // 4 :].max() < 0.01  # and stays there through all later target changes


@pytest.mark.parametrize("lag", [False, True])
def test_authors_explicit_step_fails_where_exact_step_converges(lag):
    # The authors' rate (10 Hz) and true gain (0.9): dt * rate of the neuron reaches ~100 > 2.
    k_true, rate = (0.9, 0.9), 10
    exact = closed_loop(make_estimator("hnn"), k_true, rate)
    explicit = closed_loop(make_estimator("explicit", {"lag": lag}), k_true, rate)
    assert np.abs(exact[-1] / 0.9 - 1.0).max() < 1e-6
    final_err = np.abs(explicit[-1] / 0.9 - 1.0).max()
    assert not np.all(np.isfinite(explicit[-1])) or final_err > 0.05


def test_explicit_step_is_fine_when_it_is_not_stiff():
    # Same scheme, small alpha: dt * rate << 2, so it converges; the failure above is the stiffness.
    est = make_estimator("explicit", {"alpha": 30.0, "x0": (0.01, 0.01)})
    k_hat = closed_loop(est, (0.9, 0.9), 10, duration=40.0)
    assert np.abs(k_hat[-1] / 0.9 - 1.0).max() < 0.01


def test_explicit_lag_biases_the_estimate_towards_k_one_minus_k_dt():
    # Stable regime (small alpha), lag on: y from the previous step paired with the current pdot.
    # Toward a fixed target P_k - C = (1 - K dt)^k (P_0 - C), so the ratio it sees is 1 / (K (1 - K dt)).
    rate, k = 10, 0.9
    est = make_estimator("explicit", {"alpha": 10.0, "x0": (0.1, 0.1), "lag": True})
    dt = 1.0 / rate
    p, c = np.array([1.2, -1.2]), np.zeros(2)
    state = est.initial_state()
    for _ in range(80):
        pdot = k * (c - p)
        state = est.step(state, measurement_from_centroid(p, c, pdot), dt)
        p = p + dt * pdot
    assert est.gain(state) == pytest.approx([k * (1 - k * dt)] * 2, rel=1e-3)


@pytest.mark.parametrize("rate", [5, 20, 100])
def test_base_estimator_converges_but_slower(rate):
    # Same model, same start, exact integration of both: the gradient law at its default gain takes
    # seconds where the HNN at alpha = 3000 takes a fraction of a second (measured: 6-11 s vs < 2 s).
    for k_true in GAINS:
        hnn = closed_loop(make_estimator("hnn"), k_true, rate, "circle", duration=16.0)
        base = closed_loop(make_estimator("base"), k_true, rate, "circle", duration=16.0)
        t_hnn, t_base = settling_time(hnn, k_true, rate), settling_time(base, k_true, rate)
        assert t_base < 14.0
        assert np.abs(base[-1] / np.asarray(k_true) - 1.0).max() < 0.01
        assert t_hnn < t_base


def test_hnn_with_measurement_noise_stays_bounded_and_close():
    # Noise 5 mm/s on pdot and 2 mm on y: the fast HNN follows each sample, so it is noisier than a
    # slow filter, but it remains finite and near the true gain.
    rng = np.random.default_rng(7)
    est = make_estimator("hnn")
    rate, k_true = 10, np.array([0.9, 0.9])
    dt, p, state, errs = 1.0 / rate, np.array([0.2, -0.2]), est.initial_state(), []
    for k in range(400):
        c = _target(k * dt, "steps")
        pdot = k_true * (c - p)
        m = measurement_from_centroid(p + rng.normal(0, 0.002, 2), c, pdot + rng.normal(0, 0.005, 2))
        state = est.step(state, m, dt)
        assert np.all(np.isfinite(est.gain(state)))
        errs.append(np.abs(est.gain(state) / k_true - 1.0).max())
        p = p + dt * pdot
    assert np.median(errs[200:]) < 0.1


def test_no_motion_means_no_change():
    est = make_estimator("hnn")
    s0 = est.initial_state()
    s1 = est.step(s0, Measurement(pdot=(0.0, 0.0), y=(0.3, -0.2)), 0.1)
    assert s1 == s0
    assert est.gain(s0) == pytest.approx([1 / (ALPHA * math.tanh(1e-4))] * 2)


def test_dt_zero_is_identity_and_state_is_immutable():
    est = make_estimator("hnn")
    s0 = est.initial_state()
    m = Measurement(pdot=(0.3, 0.1), y=(-0.3, -0.1))
    assert est.step(s0, m, 0.0) == s0
    with pytest.raises(AttributeError):
        s0.x = (0.0, 0.0)  # type: ignore[misc]


# --------------------------------------------------------------------------- model helpers


def test_measurement_from_command_matches_eq_24_when_unsaturated_and_stays_exact_when_saturated():
    p, c, kp, k = np.array([0.2, 0.1]), np.array([1.0, -0.5]), 2.0, 0.8
    u = kp * (c - p)
    m1 = measurement_from_centroid(p, c, k * u)
    m2 = measurement_from_command(u, k * u, kp)
    assert m1.y == pytest.approx(m2.y)
    u_sat = 0.3 * u  # saturation shortened the command; y = P - C would now be inconsistent
    m3 = measurement_from_command(u_sat, k * u_sat, kp)
    est = HnnEstimator()
    s = est.step(est.initial_state(), m3, 0.1)
    assert est.gain(s) == pytest.approx([k * kp] * 2, rel=1e-9)


def test_gain_from_theta_is_bounded_near_zero():
    g = gain_from_theta([0.0, -1e-9], 1e-3)
    assert g.tolist() == [1e3, -1e3]
    assert gain_from_theta([2.0, -0.5], 1e-3) == pytest.approx([0.5, -2.0])


@pytest.mark.parametrize(
    "build, name",
    [
        (lambda: Measurement(pdot=(math.nan, 0.0), y=(0.0, 0.0)), "pdot"),
        (lambda: Measurement(pdot=(0.0, 0.0), y=(0.0, 0.0, 1.0)), "y"),
        (lambda: HnnParams(alpha=-1.0), "alpha"),
        (lambda: HnnParams(beta=0.0), "beta"),
        (lambda: HnnParams(x0=(math.inf, 0.0)), "x0"),
        (lambda: GradientParams(gamma=0.0), "gamma"),
        (lambda: GradientParams(theta0=(0.0, 0.3)), "theta0"),
        (lambda: ExplicitHnnParams(lag="yes"), "lag"),
        (lambda: measurement_from_command((1.0, 1.0), (0.5, 0.5), kp=0.0), "kp"),
        (lambda: make_estimator("kalman"), "name"),
        (lambda: make_estimator("hnn", {"gamma": 3.0}), "params"),
        (lambda: make_estimator("hnn", GradientParams()), "params"),
        (lambda: gain_from_theta([1.0, 1.0], 0.0), "theta_floor"),
    ],
)
def test_bad_input_raises_value_error_naming_the_argument(build, name):
    with pytest.raises(ValueError, match=name):
        build()


@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
def test_every_estimator_validates_step_arguments(name):
    est = make_estimator(name)
    s = est.initial_state()
    m = Measurement(pdot=(0.1, 0.1), y=(-0.1, -0.1))
    with pytest.raises(ValueError, match="dt"):
        est.step(s, m, -0.01)
    with pytest.raises(ValueError, match="dt"):
        est.step(s, m, math.nan)
    with pytest.raises(ValueError, match="measurement"):
        est.step(s, ((0.1, 0.1), (0.1, 0.1)), 0.1)
    with pytest.raises(ValueError, match="state"):
        est.step(HnnState(x=(0.0, 0.0)) if name != "hnn" else object(), m, 0.1)


def test_registry_builds_each_named_estimator_with_overrides():
    assert set(ESTIMATOR_NAMES) == {"hnn", "base", "explicit", "wls"}
    assert make_estimator("hnn", {"alpha": 6000.0}).params.alpha == 6000.0
    assert make_estimator("base", GradientParams(gamma=5.0)).params.gamma == 5.0
    for name in ESTIMATOR_NAMES:
        est = make_estimator(name)
        assert est.name == name
        assert est.gain(est.initial_state()) == pytest.approx([1 / 0.3] * 2, rel=1e-6)
