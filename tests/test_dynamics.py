"""Tests of simworld.world.dynamics: exact unicycle integration, eq. 14, the actuation gain, limits
(the kinematic maps it shares with the robot, over arrays of robots: swarm.control's, and
swarm.angles.wrap_angle)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from simworld.world.dynamics import (
    World,
    actuate,
    apply_actuation_gain,
    integrate_unicycle,
    offset_velocity,
    step_poses,
    substep_count,
)
from swarm.angles import wrap_angle
from swarm.control import _saturate_core, offset_point, saturate, unicycle_from_point_velocity

L = 0.1


def unicycle_command(poses, u, l):
    """Eq. 14 for every robot: (v, omega) rows from the velocities u of P."""
    return np.stack(unicycle_from_point_velocity(u, np.asarray(poses)[..., 2], l), axis=-1)


def saturate_rows(commands, v_max, omega_max):
    """``saturate`` of (v, omega) rows."""
    v, omega, _ = saturate(commands[..., 0], commands[..., 1], v_max, omega_max)
    return np.stack([v, omega], axis=-1)


def _angle_diff(a, b):
    return np.abs(wrap_angle(np.asarray(a) - np.asarray(b)))


def _rk4(f, state: np.ndarray, dt: float, steps: int) -> np.ndarray:
    h = dt / steps
    s = state.copy()
    for _ in range(steps):
        k1 = f(s)
        k2 = f(s + 0.5 * h * k1)
        k3 = f(s + 0.5 * h * k2)
        k4 = f(s + h * k3)
        s = s + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return s


def _unicycle_rhs(commands):
    def f(s):
        return np.column_stack([commands[:, 0] * np.cos(s[:, 2]), commands[:, 0] * np.sin(s[:, 2]), commands[:, 1]])

    return f


@pytest.fixture
def random_case():
    rng = np.random.default_rng(7)
    n = 24
    poses = np.column_stack([rng.uniform(-5, 5, n), rng.uniform(-5, 5, n), rng.uniform(-math.pi, math.pi, n)])
    commands = np.column_stack([rng.uniform(-0.65, 0.65, n), rng.uniform(-3.0, 3.0, n)])
    commands[:3, 1] = 0.0  # straight lines
    commands[3, 0] = 0.0  # turning on the spot
    return poses, commands


def test_exact_integration_matches_fine_rk4(random_case):
    poses, commands = random_case
    dt = 0.7  # long enough for turns of about 2 rad
    exact = integrate_unicycle(poses, commands, dt)
    reference = _rk4(_unicycle_rhs(commands), poses, dt, 4000)
    assert np.max(np.abs(exact[:, :2] - reference[:, :2])) < 1e-11
    assert np.max(_angle_diff(exact[:, 2], reference[:, 2])) < 1e-11


def test_exact_integration_matches_arc_formula_and_composes(random_case):
    poses, commands = random_case
    turning = commands[:, 1] != 0.0
    p, c = poses[turning], commands[turning]
    dt = 0.37
    out = integrate_unicycle(p, c, dt)
    th1 = p[:, 2] + c[:, 1] * dt
    radius = c[:, 0] / c[:, 1]
    assert np.allclose(out[:, 0], p[:, 0] + radius * (np.sin(th1) - np.sin(p[:, 2])), atol=1e-13)
    assert np.allclose(out[:, 1], p[:, 1] - radius * (np.cos(th1) - np.cos(p[:, 2])), atol=1e-13)
    # Two held steps make the same arc as one step of the summed length.
    two = integrate_unicycle(integrate_unicycle(poses, commands, 0.2), commands, 0.5)
    one = integrate_unicycle(poses, commands, 0.7)
    assert np.max(np.abs(two[:, :2] - one[:, :2])) < 1e-13
    assert np.max(_angle_diff(two[:, 2], one[:, 2])) < 1e-13


@pytest.mark.parametrize("omega", [0.0, 1e-300, 1e-12, -1e-9, 3e-7, -2e-5])
def test_straight_line_limit_is_accurate(omega):
    pose = np.array([[1.0, -2.0, 0.9]])
    v, dt = 0.6, 0.05
    out = integrate_unicycle(pose, np.array([[v, omega]]), dt)
    a = omega * dt
    th = pose[0, 2]
    # Taylor series of the exact arc in a = omega dt (terms up to a^2, remainder < a^3).
    dx = v * dt * (math.cos(th) - a / 2 * math.sin(th) - a * a / 6 * math.cos(th))
    dy = v * dt * (math.sin(th) + a / 2 * math.cos(th) - a * a / 6 * math.sin(th))
    assert abs(out[0, 0] - (1.0 + dx)) < 1e-15
    assert abs(out[0, 1] - (-2.0 + dy)) < 1e-15
    assert abs(out[0, 2] - (th + a)) < 1e-15


def test_no_jump_across_series_threshold():
    pose = np.array([[0.0, 0.0, 0.3]])
    dt = 1.0
    # half-angle omega dt / 2 just below and just above the switch of sin(a)/a to its series
    below = integrate_unicycle(pose, np.array([[1.0, 2 * 0.99999999e-4]]), dt)
    above = integrate_unicycle(pose, np.array([[1.0, 2 * 1.00000001e-4]]), dt)
    assert np.max(np.abs(below[0, :2] - above[0, :2])) < 1e-11


def test_wrap_angle_range():
    angles = np.linspace(-20.0, 20.0, 4001)
    w = wrap_angle(angles)
    assert np.all(w >= -math.pi) and np.all(w < math.pi)
    assert np.allclose(np.cos(w), np.cos(angles)) and np.allclose(np.sin(w), np.sin(angles))


def test_offset_point_and_eq14_are_inverse(random_case):
    poses, commands = random_case
    p = offset_point(poses, L)
    assert np.allclose(p[:, 0], poses[:, 0] + L * np.cos(poses[:, 2]))
    assert np.allclose(p[:, 1], poses[:, 1] + L * np.sin(poses[:, 2]))
    u = offset_velocity(poses, commands, L)
    assert np.allclose(unicycle_command(poses, u, L), commands, atol=1e-13)
    # eq. 14 written out for one robot
    th = poses[5, 2]
    m = np.array([[math.cos(th), math.sin(th)], [-math.sin(th) / L, math.cos(th) / L]])
    assert np.allclose(unicycle_from_point_velocity(u[5], poses[5, 2], L), m @ u[5])


def test_offset_velocity_is_derivative_of_offset_point(random_case):
    poses, commands = random_case
    h = 1e-6
    fd = (offset_point(integrate_unicycle(poses, commands, h), L)
          - offset_point(integrate_unicycle(poses, commands, -h), L)) / (2 * h)
    assert np.allclose(fd, offset_velocity(poses, commands, L), atol=1e-8)


def test_gain_scales_the_velocity_of_p_per_world_axis(random_case):
    poses, commands = random_case
    gains = np.column_stack([np.linspace(0.3, 1.5, len(poses)), np.linspace(1.2, 0.4, len(poses))])
    executed = apply_actuation_gain(poses, commands, gains, L)
    assert np.allclose(offset_velocity(poses, executed, L), gains * offset_velocity(poses, commands, L), atol=1e-13)
    # The nominal gain passes the command through; an isotropic gain scales v and omega alike.
    assert np.allclose(apply_actuation_gain(poses, commands, [1.0, 1.0], L), commands, atol=1e-13)
    assert np.allclose(apply_actuation_gain(poses, commands, [0.5, 0.5], L), 0.5 * commands, atol=1e-13)
    # An anisotropic gain does change the wheel commands.
    assert not np.allclose(apply_actuation_gain(poses, commands, [1.0, 0.5], L), commands)


def test_world_p_velocity_is_k_times_commanded_over_a_short_step():
    poses = np.array([[1.0, 1.0, 0.3], [2.0, 0.5, -2.0], [0.0, 0.0, 1.4]])
    gains = np.array([[0.5, 0.5], [1.0, 0.6], [0.9, 1.3]])
    world = World(poses, gains, l=L, physics_hz=1000.0)
    # Commands chosen from a desired P velocity by eq. 14, as the agent's control law does.
    u = np.array([[0.2, -0.1], [-0.15, 0.1], [0.05, 0.2]])
    commands = unicycle_command(poses, u, L)
    p0 = world.offset_points()
    dt = 1e-3
    world.step(commands, dt)
    measured = (world.offset_points() - p0) / dt
    assert np.allclose(measured, gains * u, atol=1e-3 * np.abs(u).max())
    assert world.time == pytest.approx(dt)


def test_isotropic_gain_is_exact_whatever_the_physics_rate(random_case):
    poses, commands = random_case
    commands = saturate_rows(commands, 0.5, 2.0)  # stay inside the limits for a clean comparison
    gains = np.full((len(poses), 2), 0.7)
    coarse = World(poses, gains, l=L, physics_hz=1.0)
    fine = World(poses, gains, l=L, physics_hz=1000.0)
    a, b = coarse.step(commands, 0.4), fine.step(commands, 0.4)
    exact = integrate_unicycle(poses, 0.7 * commands, 0.4)
    assert np.max(np.abs(a[:, :2] - exact[:, :2])) < 1e-13
    assert np.max(np.abs(b[:, :2] - exact[:, :2])) < 1e-12
    assert np.max(_angle_diff(b[:, 2], exact[:, 2])) < 1e-12


def test_anisotropic_gain_converges_to_the_continuous_model(random_case):
    poses, commands = random_case
    gains = np.array([1.0, 0.5])
    dt = 0.5

    def rhs(s):
        executed = actuate(s, commands, gains, L, 0.65, math.pi)
        return _unicycle_rhs(executed)(s)

    reference = _rk4(rhs, poses, dt, 500)
    errors = []
    for hz in (10.0, 100.0, 1000.0):
        out, _ = step_poses(poses, commands, gains, dt, l=L, substeps=substep_count(dt, hz))
        errors.append(np.max(np.abs(out[:, :2] - reference[:, :2])))
    assert errors[2] < 1e-3
    assert errors[1] < errors[0] / 5 and errors[2] < errors[1] / 5  # first order in the sub-step


def test_saturate_respects_limits_and_keeps_p_direction(random_case):
    poses, _ = random_case
    rng = np.random.default_rng(3)
    n = len(poses)
    sign = rng.choice([-1.0, 1.0], size=(n, 2))
    commands = sign * np.column_stack([rng.uniform(0.0, 3.0, n), rng.uniform(0.0, 12.0, n)])
    commands[::2, 0] = sign[::2, 0] * rng.uniform(0.7, 3.0, len(commands[::2]))  # v over its limit
    commands[1::2, 1] = sign[1::2, 1] * rng.uniform(3.2, 12.0, len(commands[1::2]))  # omega over
    out = saturate_rows(commands, 0.65, math.pi)
    assert np.all(np.abs(out[:, 0]) <= 0.65 + 1e-15) and np.all(np.abs(out[:, 1]) <= math.pi + 1e-15)
    # every one of these commands exceeds a limit, so one limit is active after saturation
    assert np.all((np.isclose(np.abs(out[:, 0]), 0.65)) | np.isclose(np.abs(out[:, 1]), math.pi))
    assert np.allclose(out[:, 0] * commands[:, 1], out[:, 1] * commands[:, 0])  # v : omega kept
    u_in, u_out = offset_velocity(poses, commands, L), offset_velocity(poses, out, L)
    cross = u_in[:, 0] * u_out[:, 1] - u_in[:, 1] * u_out[:, 0]
    assert np.allclose(cross, 0.0, atol=1e-12) and np.all(np.einsum("ij,ij->i", u_in, u_out) > 0)
    small = np.array([[0.3, -1.0], [-0.65, math.pi], [0.0, 0.0]])
    assert np.array_equal(saturate_rows(small, 0.65, math.pi), small)
    # no limits (as the world allows them)
    assert all(_saturate_core(v, w, math.inf, math.inf) == (v, w, 1.0) for v, w in commands.tolist())


def test_world_executes_within_limits_after_the_gain():
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 1.0]])
    gains = np.array([[2.0, 2.0], [1.0, 1.0]])  # a strong robot would exceed the limit
    world = World(poses, gains, l=L, v_max=0.65, omega_max=math.pi)
    world.step(np.array([[0.5, 0.0], [0.1, 0.2]]), 0.05)
    ex = world.executed
    assert ex[0, 0] == pytest.approx(0.65) and ex[0, 1] == pytest.approx(0.0, abs=1e-15)
    assert np.allclose(ex[1], [0.1, 0.2])
    assert np.allclose(world.offset_velocities(), offset_velocity(world.poses, ex, L))


def test_substep_count():
    assert substep_count(0.05, 200.0) == 10
    assert substep_count(0.1, 200.0) == 20
    assert substep_count(0.05, 30.0) == 2
    assert substep_count(0.05, 1.0) == 1


def test_world_is_deterministic_and_guards_its_inputs():
    rng = np.random.default_rng(11)
    poses = np.column_stack([rng.uniform(0, 3, 5), rng.uniform(0, 3, 5), rng.uniform(-3, 3, 5)])
    cmds = [np.column_stack([rng.uniform(-1, 1, 5), rng.uniform(-4, 4, 5)]) for _ in range(20)]
    runs = []
    for _ in range(2):
        w = World(poses, [1.0, 0.7], l=L)
        for c in cmds:
            w.step(c, 0.05)
        runs.append(w.poses)
    assert np.array_equal(runs[0], runs[1])
    w = World(poses, [1.0, 0.7], l=L)
    with pytest.raises(ValueError, match="commands"):
        w.step(np.zeros((4, 2)), 0.05)
    with pytest.raises(ValueError, match="dt"):
        w.step(np.zeros((5, 2)), -0.1)
    with pytest.raises(ValueError, match="gains"):
        World(poses, [1.0, 0.0], l=L)
    with pytest.raises(ValueError, match="poses"):
        World(poses[:, :2], [1.0, 1.0], l=L)
    with pytest.raises(ValueError, match="l: must be > 0"):
        World(poses, [1.0, 1.0], l=0.0)


def test_wrap_angle_is_one_function_for_floats_arrays_and_the_world_kernel():
    """The same results, bit for bit (sign of zero included), for a float, for an array element
    and in the world's compiled kernel, and the same as np.mod's wrap."""
    from simworld.world.dynamics import _wrap_angle

    rng = np.random.default_rng(12)
    x = np.concatenate([rng.uniform(-50.0, 50.0, 2000), [0.0, -0.0, math.pi, -math.pi, 3 * math.pi,
                                                         np.nextafter(math.pi, 0.0), 1e-300]])
    arr = wrap_angle(x)
    assert np.array_equal(arr.view(np.int64),
                          (np.mod(x + np.pi, 2.0 * np.pi) - np.pi).view(np.int64))
    for k, v in enumerate(x.tolist()):
        f = wrap_angle(v)
        assert type(f) is float
        assert np.float64(f).view(np.int64) == arr[k].view(np.int64)
        assert np.float64(_wrap_angle(v)).view(np.int64) == arr[k].view(np.int64)
