"""Weight laws (eqs. 30-31) and [22]'s mass-normalised form: trapezoid, conservation, Corollary 1."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm.weights import (
    WeightParams,
    WeightState,
    fleet_weight_step,
    performance,
    weight_delta,
    weight_rate,
    weight_step,
)


def ring_with_chords(n: int) -> np.ndarray:
    """Connected symmetric neighbour matrix: a ring plus a chord from every third robot."""
    adj = np.zeros((n, n))
    for i in range(n):
        adj[i, (i + 1) % n] = adj[(i + 1) % n, i] = 1.0
        if i % 3 == 0:
            j = (i + n // 2) % n
            if j != i:
                adj[i, j] = adj[j, i] = 1.0
    return adj


def simulate_weights(w0, k_hat, adj, dt, steps, params=None, masses=None):
    params = WeightParams() if params is None else params
    w, rate = np.asarray(w0, dtype=float), None
    for _ in range(steps):
        w, rate = fleet_weight_step(w, rate, k_hat, adj, dt, params, masses)
    return w


def test_delta_and_rate_follow_eqs_30_and_31():
    assert performance([3.0, 4.0]) == pytest.approx(5.0)
    assert weight_delta(2.0, [3.0, 4.0]) == pytest.approx(-3.0)
    # -k_w * ((d_i - d_1) + (d_i - d_2)) with d_i = 1, neighbours 0.5 and 2
    assert weight_rate(1.0, [0.5, 2.0]) == pytest.approx(-0.2 * (0.5 - 1.0))
    assert weight_rate(1.0, []) == 0.0
    p = WeightParams(law="pierson")
    assert weight_rate(1.0, [0.5, 2.0], p, mass=0.5) == pytest.approx(-0.2 / 0.5 * (0.5 - 1.0))


def test_weight_step_is_the_trapezoid_of_previous_and_current_rate():
    dt, k_hat = 0.1, [0.9, 0.9]
    s0 = WeightState(w=0.0)
    s1 = weight_step(s0, k_hat, [0.3, -0.2], dt)
    r1 = weight_rate(weight_delta(0.0, k_hat), [0.3, -0.2])
    assert s1.rate == pytest.approx(r1)
    assert s1.w == pytest.approx(dt * r1)  # first step: no previous rate, Euler
    s2 = weight_step(s1, k_hat, [0.1, 0.4], dt)
    r2 = weight_rate(weight_delta(s1.w, k_hat), [0.1, 0.4])
    assert s2.w == pytest.approx(s1.w + dt * (r1 + r2) / 2)


def test_fleet_helper_matches_per_agent_steps():
    rng = np.random.default_rng(3)
    n = 6
    adj = ring_with_chords(n)
    k_hat = rng.uniform(0.4, 1.3, size=(n, 2))
    w = rng.normal(size=n)
    states = [WeightState(float(v)) for v in w]
    wf, rate = w, None
    for _ in range(5):
        deltas = [weight_delta(s.w, k) for s, k in zip(states, k_hat)]
        states = [
            weight_step(states[i], k_hat[i], [deltas[j] for j in range(n) if adj[i, j]], 0.1)
            for i in range(n)
        ]
        wf, rate = fleet_weight_step(wf, rate, k_hat, adj, 0.1)
    assert wf == pytest.approx([s.w for s in states], abs=1e-12)


@settings(max_examples=100, deadline=None)
@given(
    n=st.integers(2, 12),
    seed=st.integers(0, 2**31 - 1),
    dt=st.floats(0.01, 0.2),
)
def test_sum_of_weights_is_conserved_with_symmetric_neighbours(n, seed, dt):
    rng = np.random.default_rng(seed)
    upper = np.triu(rng.random((n, n)) < 0.5, 1)
    adj = (upper | upper.T).astype(float)
    w, rate = rng.normal(size=n), None
    total = w.sum()
    for _ in range(20):
        k_hat = rng.uniform(0.2, 2.0, size=(n, 2))  # gains may change every step
        w, rate = fleet_weight_step(w, rate, k_hat, adj, dt)
    assert w.sum() == pytest.approx(total, abs=1e-10)


def test_pierson_law_conserves_the_mass_weighted_sum():
    rng = np.random.default_rng(5)
    n = 8
    adj = ring_with_chords(n)
    masses = rng.uniform(0.5, 3.0, size=n)
    k_hat = rng.uniform(0.4, 1.3, size=(n, 2))
    w0 = rng.normal(size=n)
    w, rate = w0, None
    for _ in range(50):
        w, rate = fleet_weight_step(w, rate, k_hat, adj, 0.1, WeightParams(law="pierson"), masses)
    assert masses @ w == pytest.approx(masses @ w0, abs=1e-10)
    assert abs(w.sum() - w0.sum()) > 1e-3  # with unequal masses the plain sum is not an invariant


@pytest.mark.parametrize("law", ["paper", "pierson"])
@pytest.mark.parametrize("dt", [0.05, 0.1, 0.2])
def test_corollary_1_deltas_agree_and_weight_gaps_match_performance_gaps(law, dt):
    n = 10
    adj = ring_with_chords(n)
    rng = np.random.default_rng(11)
    k_hat = np.full((n, 2), 1.0)
    k_hat[0] = [0.9, 0.9]  # one degraded robot, as in the paper's experiment
    k_hat[3] = [1.2, 1.0]
    w0 = rng.normal(scale=0.3, size=n)
    masses = rng.uniform(0.8, 2.0, size=n)
    w = simulate_weights(w0, k_hat, adj, dt, steps=int(round(150 / dt)), params=WeightParams(law=law), masses=masses)
    f = np.linalg.norm(k_hat, axis=1)
    delta = w - f
    assert np.ptp(delta) < 1e-6  # all deltas equal
    assert (w[:, None] - w[None, :]) == pytest.approx(f[:, None] - f[None, :], abs=1e-6)  # eq. 41
    if law == "paper":
        assert delta.mean() == pytest.approx((w0.sum() - f.sum()) / n, abs=1e-9)
    assert w[0] < w[1]  # the weak robot gets the smaller weight


def test_long_steps_converge_where_the_plain_trapezoid_would_not():
    # Two neighbours: Laplacian eigenvalue 2, so the trapezoid's bound is dt k_w 2 < 2, i.e.
    # dt < 1 / k_w = 5 s. Steps that long are stalls (dt k_w |N| > STALL_STEP) and are
    # integrated exactly, so both converge to Corollary 1's steady state.
    adj = np.array([[0.0, 1.0], [1.0, 0.0]])
    k_hat = np.array([[1.0, 1.0], [0.5, 0.5]])
    f = np.linalg.norm(k_hat, axis=1)
    for dt in (0.1, 4.5, 5.5):
        w = simulate_weights([1.0, -1.0], k_hat, adj, dt=dt, steps=4000 if dt < 1 else 400)
        assert np.ptp(w - f) < 1e-6


def test_pierson_with_an_empty_cell_uses_the_mass_floor():
    p = WeightParams(law="pierson", mass_floor=0.05)
    r = weight_rate(1.0, [0.0], p, mass=0.0)
    assert r == pytest.approx(-0.2 / 0.05)
    assert math.isfinite(r)


@pytest.mark.parametrize(
    "call, name",
    [
        (lambda: WeightParams(k_w=0.0), "k_w"),
        (lambda: WeightParams(law="median"), "law"),
        (lambda: WeightParams(mass_floor=-1.0), "mass_floor"),
        (lambda: WeightState(w=math.nan), "w"),
        (lambda: weight_delta(0.0, [1.0, math.nan]), "k_hat"),
        (lambda: weight_delta(0.0, [1.0]), "k_hat"),
        (lambda: weight_rate(0.0, [0.1, math.inf]), "neighbour_deltas"),
        (lambda: weight_rate(0.0, [[0.1]]), "neighbour_deltas"),
        (lambda: weight_rate(0.0, [0.1], WeightParams(law="pierson")), "mass"),
        (lambda: weight_rate(0.0, [0.1], WeightParams(law="pierson"), mass=-1.0), "mass"),
        (lambda: weight_step(WeightState(0.0), [1.0, 1.0], [0.0], -0.1), "dt"),
        (lambda: weight_step(0.0, [1.0, 1.0], [0.0], 0.1), "state"),
        (lambda: fleet_weight_step([0.0, 0.0], None, [[1, 1]], np.zeros((2, 2)), 0.1), "k_hat"),
        (lambda: fleet_weight_step([0.0, 0.0], None, np.ones((2, 2)), np.full((2, 2), 0.5), 0.1), "adjacency"),
        (lambda: fleet_weight_step([0.0, 0.0], None, np.ones((2, 2)), np.zeros((2, 2)), math.nan), "dt"),
        (lambda: fleet_weight_step([0.0, math.nan], None, np.ones((2, 2)), np.zeros((2, 2)), 0.1), "w"),
        (
            lambda: fleet_weight_step([0.0, 0.0], None, np.ones((2, 2)), np.zeros((2, 2)), 0.1,
                                      WeightParams(law="pierson")),
            "masses",
        ),
        (lambda: fleet_weight_step([0.0, 0.0], [0.0], np.ones((2, 2)), np.zeros((2, 2)), 0.1), "prev_rate"),
    ],
)
def test_bad_input_raises_value_error_naming_the_argument(call, name):
    with pytest.raises(ValueError, match=name):
        call()


def test_stalled_steps_stay_bounded_where_the_trapezoid_would_diverge():
    """A process descheduled for seconds at a time takes steps with dt k_w |N| > 2, where the
    trapezoid is unstable; the exact held-neighbour branch keeps the weights bounded and moving
    toward the neighbours' consensus."""
    from swarm.weights import STALL_STEP, weight_advance

    params = WeightParams(k_w=0.2)
    deltas = [-1.0, -0.5, 0.0, 0.5, 1.0, 1.5]  # mean 0.25
    state = WeightState(w=10.0)
    f_i = 1.0  # |K_hat_i|
    for dt in (3.0, 2.5, 3.0, 2.8, 3.0, 2.9, 3.0):  # dt k_w |N| = 3.0 .. 3.6
        assert dt * params.k_w * len(deltas) > STALL_STEP
        state = weight_advance(state, state.w - f_i, deltas, dt, params.k_w)
        assert abs(state.w) < 11.0
    # Held neighbours: w -> f_i + mean(deltas) = 1.25.
    assert abs(state.w - 1.25) < 1e-3
    # The trapezoid alone on the same steps grows without bound.
    w, prev = 10.0, None
    for dt in (3.0, 2.5, 3.0, 2.8, 3.0, 2.9, 3.0) * 3:
        rate = -params.k_w * sum((w - f_i) - d for d in deltas)
        w = w + 0.5 * dt * (rate + (rate if prev is None else prev))
        prev = rate
    assert abs(w) > 1e3


def test_fleet_step_takes_the_same_stall_branch():
    import numpy as np

    from swarm.weights import weight_advance

    w = np.array([3.0, -1.0, 0.5])
    k_hat = np.array([[1.0, 0.0], [0.6, 0.8], [0.0, 0.5]])
    adj = np.ones((3, 3))
    dt = 5.0
    wf, _ = fleet_weight_step(w, None, k_hat, adj, dt, WeightParams(k_w=0.2))
    delta = w - np.linalg.norm(k_hat, axis=1)
    for i in range(3):
        others = [float(delta[j]) for j in range(3) if j != i]
        one = weight_advance(WeightState(w=float(w[i])), float(delta[i]), others, dt, 0.2)
        assert abs(one.w - wf[i]) < 1e-12
