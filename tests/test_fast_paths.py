"""The compiled / scalar fast paths against the plain numpy reference formulas they replace.

Each reference below is the previous implementation, kept verbatim (numpy on small arrays, scalar
Python for the neuron). The fast paths must agree to ~1e-12 on random inputs; in practice they are
bit-identical on the development machine, but the test does not rely on that.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from simworld.world.dynamics import World, actuate, integrate_unicycle, step_poses, substep_count
from simworld.world.localisation import LocalisationNoise, squash_to_disk
from swarm.control import ControlParams, unicycle_command
from swarm.estimation import HnnEstimator, HnnParams, HnnState, Measurement, neuron_flow
from swarm.estimation.model import as_pair, as_vector2
from swarm.weights import STALL_STEP, WeightParams, WeightState, performance, weight_rate, weight_step

TOL = 1e-12


def close(a, b, tol=TOL) -> bool:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return bool(np.all(np.abs(a - b) <= tol * np.maximum(1.0, np.abs(b))))


# --------------------------------------------------------------------------- references


def ref_command(pose, target, dt, params):
    """The command without a safety layer: eqs. 9, 14, saturation."""
    x, y, th = (float(v) for v in pose)
    l = params.l
    p = np.array([x + l * math.cos(th), y + l * math.sin(th)])
    k = np.asarray(params.kp, dtype=float)
    u = k * (np.asarray(target, dtype=float) - p)
    ug = u
    c, s = math.cos(th), math.sin(th)
    v, omega = c * ug[0] + s * ug[1], (-s * ug[0] + c * ug[1]) / l
    scale = 1.0
    if abs(v) > params.v_max:
        scale = params.v_max / abs(v)
    if abs(omega) * scale > params.omega_max:
        scale = params.omega_max / abs(omega)
    v, omega = v * scale, omega * scale
    pv = (c * v - s * l * omega, s * v + c * l * omega)
    return v, omega, pv, scale, not np.array_equal(ug, u)


def ref_log_sinh_exp(z):
    d = math.exp(z)
    if z < -20.0:
        return z + d * d / 6.0
    if d < 20.0:
        return math.log(math.sinh(d))
    return d - math.log(2.0) + math.log1p(-math.exp(-2.0 * d))


def ref_dlog_sinh_exp(z):
    d = math.exp(z)
    if z < -20.0:
        return 1.0 + d * d / 3.0
    return d / math.tanh(d)


def ref_solve(z0, kappa, target):
    hi, lo = z0, target - 2.0 * math.exp(z0)
    z = min(max(target, lo), hi)
    for _ in range(200):
        f = ref_log_sinh_exp(z) + kappa * math.exp(z) - target
        if f == 0.0:
            return z
        if f > 0.0:
            hi = z
        else:
            lo = z
        zn = z - f / (ref_dlog_sinh_exp(z) + kappa * math.exp(z))
        if not lo < zn < hi:
            zn = 0.5 * (lo + hi)
        if abs(zn - z) <= 4e-16 * max(1.0, abs(z)):
            return zn
        z = zn
    return z


def ref_rk4(x0, w, i, dt, alpha, beta):
    load = (abs(i) + w * alpha) / beta * dt
    n = 2000
    if math.isfinite(load):
        n = int(min(2000, max(1, math.ceil(load / 0.05))))
    h, wa = dt / n, w * alpha

    def g(x):
        return -(wa * math.tanh(x / beta) + i)

    x = x0
    for _ in range(n):
        k1 = g(x)
        k2 = g(x + 0.5 * h * k1)
        k3 = g(x + 0.5 * h * k2)
        k4 = g(x + h * k3)
        x += h * (k1 + 2.0 * k2 + 2.0 * k3 + k4) / 6.0
    return x


def ref_neuron_flow(x0, a, y, dt, alpha, beta):
    u0, w = x0 / beta, a * a
    if dt == 0.0 or w == 0.0:
        return x0
    k = (y / a) / alpha
    if not abs(k) < 1.0:
        return ref_rk4(x0, w, -a * y, dt, alpha, beta)
    u_star = math.atanh(k)
    d0 = u0 - u_star
    if d0 == 0.0:
        return x0
    sign = 1.0 if d0 > 0.0 else -1.0
    kappa = sign * k
    z0 = math.log(abs(d0))
    target = ref_log_sinh_exp(z0) + kappa * abs(d0) - w * alpha * (1.0 - k) * (1.0 + k) / beta * dt
    if not target > -745.0:
        return beta * u_star
    return beta * (u_star + sign * min(math.exp(ref_solve(z0, kappa, target)), abs(d0)))


def ref_gain(x, params):
    t = params.alpha * np.tanh(np.asarray(x, dtype=float) / params.beta)
    return np.where(t < 0.0, -1.0, 1.0) / np.maximum(np.abs(t), params.theta_floor)


def ref_step_poses(poses, commands, gains, dt, l, v_max, omega_max, substeps):
    p = np.asarray(poses, dtype=float)
    executed = np.zeros(p.shape[:-1] + (2,))
    for _ in range(substeps):
        executed = actuate(p, commands, gains, l, v_max, omega_max)
        p = integrate_unicycle(p, executed, dt / substeps)
    return p, executed


# --------------------------------------------------------------------------- control


def test_unicycle_command_matches_reference():
    rng = np.random.default_rng(22)
    for trial in range(2000):
        params = ControlParams(kp=(1.0, 1.0) if trial % 3 == 0 else float(rng.uniform(0.2, 3.0)),
                               l=float(rng.uniform(0.05, 0.3)))
        pose = (float(rng.uniform(-2, 2)), float(rng.uniform(-2, 2)), float(rng.uniform(-7, 7)))
        target = rng.uniform(-2.5, 2.5, size=2)
        cmd = unicycle_command(pose, target, 0.05, params, safety=None)
        v, omega, pv, scale, guarded = ref_command(pose, target, 0.05, params)
        assert close([cmd.v, cmd.omega, *cmd.point_velocity, cmd.scale], [v, omega, *pv, scale])
        assert cmd.guarded == guarded
        assert type(cmd.v) is float and type(cmd.point_velocity[0]) is float


def test_unicycle_command_accepts_the_same_pose_and_target_types():
    p = ControlParams()
    ref = unicycle_command((1.0, 2.0, 0.5), (1.5, 2.5), 0.1, p)
    for pose in ([1, 2, 0.5], np.array([1.0, 2.0, 0.5]), (np.float64(1.0), 2.0, 0.5)):
        for target in ([1.5, 2.5], np.array([1.5, 2.5]), (1.5, np.float64(2.5))):
            assert unicycle_command(pose, target, 0.1, p) == ref


@pytest.mark.parametrize(
    "value",
    [(1.0, 2.0), (1, 2), [1.0, 2.0], np.array([1.0, 2.0]), np.array([1, 2]), (np.float64(1.0), 2.0),
     np.array([1.0, 2.0], dtype=np.float32), (True, 1.0), "ab", (1.0,), (1.0, 2.0, 3.0), np.ones((2, 1)),
     (math.nan, 1.0), (1.0, math.inf), np.array([math.nan, 0.0]), (np.float64(math.nan), 0.0), None],
)
def test_as_pair_accepts_and_rejects_exactly_like_as_vector2(value):
    try:
        expected = tuple(float(v) for v in as_vector2("arg", value))
    except ValueError as err:
        with pytest.raises(ValueError) as got:
            as_pair("arg", value)
        assert str(got.value) == str(err)
    else:
        got = as_pair("arg", value)
        assert got == expected and all(type(v) is float for v in got)


# --------------------------------------------------------------------------- estimation


def test_neuron_flow_matches_the_scalar_reference():
    rng = np.random.default_rng(23)
    for _ in range(20000):
        x0 = float(rng.normal() * 10.0 ** rng.integers(-6, 1))
        a = float(rng.normal() * 10.0 ** rng.integers(-4, 1))
        y = a * float(rng.normal() * 10.0 ** rng.integers(-2, 4)) if rng.random() < 0.8 else float(rng.normal())
        dt = float(10.0 ** rng.uniform(-4, 0))
        alpha, beta = float(rng.choice([3000.0, 1.5, 30.0])), float(rng.choice([1.0, 0.5, 2.0]))
        got = neuron_flow(x0, a, y, dt, alpha, beta)
        assert close(got, ref_neuron_flow(x0, a, y, dt, alpha, beta))


def test_neuron_flow_huge_rk4_load_uses_the_substep_cap():
    # No equilibrium and a finite load / 0.05 far beyond int64: the cap of 2000 sub-steps.
    args = (1.0, 1e-3, 1e303, 1.0, 1.0, 1.0)
    assert close(neuron_flow(*args), ref_neuron_flow(*args))


def test_hnn_step_theta_and_gain_match_the_reference():
    rng = np.random.default_rng(24)
    for _ in range(500):
        params = HnnParams(alpha=float(rng.choice([3000.0, 30.0])), beta=float(rng.choice([1.0, 0.5])))
        est = HnnEstimator(params)
        state = HnnState(x=tuple(rng.normal(scale=0.01, size=2)))
        m = Measurement(pdot=tuple(rng.normal(scale=0.3, size=2)), y=tuple(rng.normal(scale=0.3, size=2)))
        new = est.step(state, m, 0.05)
        ref = [ref_neuron_flow(state.x[k], -m.pdot[k], m.y[k], 0.05, params.alpha, params.beta) for k in range(2)]
        assert close(new.x, ref)
        assert isinstance(new, HnnState) and all(type(v) is float for v in new.x)
        assert new == HnnState(x=new.x)
        assert close(est.theta(new), params.output(new.x))
        assert close(est.gain(new), ref_gain(new.x, params))


def test_hnn_step_reports_the_overflow_of_x0_over_beta():
    est = HnnEstimator(HnnParams(beta=1e-300))
    with pytest.raises(ValueError, match="x0"):
        est.step(HnnState(x=(0.0, 1e10)), Measurement(pdot=(0.1, 0.1), y=(0.1, 0.1)), 0.1)


# --------------------------------------------------------------------------- weights


@pytest.mark.parametrize("n", [0, 1, 2, 7, 8, 9, 15, 16, 17, 127, 128, 129, 300])
def test_weight_rate_sums_in_numpys_order(n):
    rng = np.random.default_rng(n)
    for _ in range(50):
        d = (rng.normal(size=n) * 10.0 ** rng.integers(-6, 6, size=n)).tolist()
        d_i = float(rng.normal())
        ref = -0.2 * float(np.sum(d_i - np.asarray(d, dtype=float)))
        assert weight_rate(d_i, d) == ref
        assert weight_rate(d_i, np.asarray(d)) == ref


def test_weight_step_and_performance_match_the_reference():
    rng = np.random.default_rng(25)
    for law in ("paper", "pierson"):
        params = WeightParams(law=law)
        state = WeightState(w=0.3)
        for _ in range(200):
            k_hat = rng.uniform(0.3, 2.0, size=2)
            deltas = rng.normal(size=int(rng.integers(0, 8))).tolist()
            mass = float(rng.uniform(0.0, 3.0))
            new = weight_step(state, tuple(k_hat), deltas, 0.05, params, mass)
            f = performance(k_hat)
            # numpy's norm is another formula, whose last bit depends on the machine's BLAS
            # kernel: equal within 2 ulp (relative 4.5e-16).
            assert f == pytest.approx(float(np.linalg.norm(k_hat)), rel=4.5e-16, abs=0.0)
            gain = params.k_w if law == "paper" else params.k_w / max(mass, params.mass_floor)
            rate = -gain * float(np.sum((state.w - f) - np.asarray(deltas, dtype=float)))
            prev = rate if state.rate is None else state.rate
            n = len(deltas)
            if n and 0.05 * gain * n > STALL_STEP:  # [22]'s law on a near-empty cell
                held = float(np.sum(deltas)) / n - (state.w - f)
                assert new.w == pytest.approx(state.w + held * -np.expm1(-gain * n * 0.05),
                                              rel=1e-12, abs=1e-12)
                assert new.rate == rate
            else:
                assert new == WeightState(w=state.w + 0.5 * 0.05 * (rate + prev), rate=rate)
            state = new


def test_weight_step_still_refuses_an_overflowing_weight():
    with pytest.raises(ValueError, match="w"):
        weight_step(WeightState(w=1e308), (1.0, 1.0), [-1e308], 10.0)


# --------------------------------------------------------------------------- dynamics, localisation


def test_world_step_matches_the_vectorised_reference():
    rng = np.random.default_rng(26)
    for _trial in range(20):
        n = int(rng.integers(1, 20))
        poses = np.column_stack([rng.uniform(-5, 5, n), rng.uniform(-5, 5, n), rng.uniform(-4, 4, n)])
        gains = rng.uniform(0.3, 2.0, size=(n, 2))
        hz = float(rng.choice([1.0, 30.0, 200.0, 1000.0]))
        world = World(poses, gains, l=0.1, physics_hz=hz)
        p = world.poses
        for _ in range(10):
            cmds = np.column_stack([rng.uniform(-1.5, 1.5, n), rng.uniform(-6, 6, n)])
            cmds[: n // 3, 1] = rng.choice([0.0, 1e-9, -3e-5], size=n // 3)  # straight-line limit
            dt = float(rng.choice([0.05, 0.1, 0.37]))
            got = world.step(cmds, dt)
            p, ex = ref_step_poses(p, cmds, gains, dt, 0.1, world.v_max, world.omega_max,
                                   substep_count(dt, hz))
            assert close(got, p) and close(world.executed, ex)
            p = got


def test_step_poses_broadcasts_like_the_reference():
    rng = np.random.default_rng(27)
    poses = rng.uniform(-1, 1, size=(4, 3))
    cmds = rng.uniform(-1, 1, size=(4, 2))
    cases = [
        (poses, cmds, [1.0, 0.5]),
        (poses[0], cmds[0], [0.7, 1.3]),
        (poses, cmds[0], 0.8),
        (poses[None, :, :].repeat(2, axis=0), cmds, rng.uniform(0.5, 1.5, size=(2, 4, 2))),
        (poses.T.copy().T, cmds, np.full((4, 2), 1.1)),  # Fortran-ordered poses
    ]
    for p, c, g in cases:
        got, ex = step_poses(p, c, g, 0.3, l=0.1, substeps=7)
        ref, ref_ex = ref_step_poses(p, c, g, 0.3, 0.1, 0.65, math.pi, 7)
        assert got.shape == ref.shape and ex.shape == ref_ex.shape
        assert close(got, ref) and close(ex, ref_ex)


def test_localisation_measure_matches_the_array_formulas():
    radii = np.array([0.1, 0.0, 0.3, 0.05, 0.2])
    for heading_bound in (0.0, 0.05, math.pi):
        loc = LocalisationNoise(radii, seed=3, spread=2.0, heading_bound=heading_bound)
        truth = np.column_stack([np.linspace(0, 4, 5), np.linspace(1, -1, 5), np.linspace(-3.1, 3.1, 5)])
        for _ in range(300):
            loc.advance(0.05)
            z = loc.spread * math.sqrt(2.0) * loc._s[:, :, 1]
            pos = squash_to_disk(z[:, :2], radii)
            head = heading_bound * z[:, 2] / np.sqrt(1.0 + z[:, 2] * z[:, 2])
            ref = truth.copy()
            ref[:, :2] += pos
            ref[:, 2] = np.mod(ref[:, 2] + head + np.pi, 2.0 * np.pi) - np.pi
            assert close(loc.position_error, pos) and close(loc.heading_error, head)
            assert close(loc.measure(truth), ref)
