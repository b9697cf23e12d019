"""Point-offset control (eqs. 8-9, 14-15): kinematics, saturation, the safety layer, no NaN."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm.control import (
    Command,
    ControlParams,
    axle_centre,
    coverage_velocity,
    offset_point,
    point_velocity,
    saturate,
    unicycle_command,
    unicycle_from_point_velocity,
)
from swarm.estimation import make_estimator, measurement_from_command
from swarm.geometry import Workspace

finite = dict(allow_nan=False, allow_infinity=False)
coord = st.floats(-5.0, 5.0, **finite)
angle = st.floats(-10.0, 10.0, **finite)
speed = st.floats(-3.0, 3.0, **finite)


def unicycle_exact(pose, v, omega, t):
    """Exact unicycle pose after time t at constant (v, omega) (chord form, no 0/0 at omega = 0)."""
    x, y, th = pose
    half = 0.5 * omega * t
    chord = v * t * (math.sin(half) / half if abs(half) > 1e-8 else 1.0 - half * half / 6.0)
    return np.array([x + chord * math.cos(th + half), y + chord * math.sin(th + half), th + omega * t])


@settings(max_examples=200, deadline=None)
@given(x=coord, y=coord, th=angle, v=speed, omega=speed, l=st.floats(0.02, 0.5))
def test_eq_14_matches_finite_difference_of_the_offset_point(x, y, th, v, omega, l):
    pose = np.array([x, y, th])
    eps = 1e-6
    p_plus = offset_point(unicycle_exact(pose, v, omega, eps), l)
    p_minus = offset_point(unicycle_exact(pose, v, omega, -eps), l)
    fd = (p_plus - p_minus) / (2 * eps)
    assert point_velocity(v, omega, th, l) == pytest.approx(fd, abs=1e-6)
    # eq. 14 is the inverse map: the (v, omega) that produce this point velocity are (v, omega).
    v2, w2 = unicycle_from_point_velocity(fd, th, l)
    assert (v2, w2) == pytest.approx((v, omega), abs=1e-5)


@settings(max_examples=200, deadline=None)
@given(ux=speed, uy=speed, th=angle, l=st.floats(0.02, 0.5))
def test_eq_14_then_its_inverse_is_identity(ux, uy, th, l):
    v, w = unicycle_from_point_velocity((ux, uy), th, l)
    assert point_velocity(v, w, th, l) == pytest.approx([ux, uy], abs=1e-12)


@settings(max_examples=200, deadline=None)
@given(x=coord, y=coord, th=angle, l=st.floats(0.01, 1.0))
def test_offset_point_and_axle_centre_are_inverse(x, y, th, l):
    p = offset_point((x, y, th), l)
    assert np.linalg.norm(p - [x, y]) == pytest.approx(l)
    assert axle_centre(p, th, l) == pytest.approx([x, y], abs=1e-12)


def test_coverage_law_eq_9():
    assert coverage_velocity([1.0, 2.0], [2.0, 0.0], 0.5) == pytest.approx([0.5, -1.0])
    assert coverage_velocity([1.0, 2.0], [2.0, 0.0], (1.0, 2.0)) == pytest.approx([1.0, -4.0])


@settings(max_examples=300, deadline=None)
@given(v=st.floats(-20, 20, **finite), w=st.floats(-50, 50, **finite), th=angle)
def test_saturation_respects_limits_and_keeps_the_direction_of_p(v, w, th):
    p = ControlParams()
    vs, ws, scale = saturate(v, w, p.v_max, p.omega_max)
    assert abs(vs) <= p.v_max * (1 + 1e-12)
    assert abs(ws) <= p.omega_max * (1 + 1e-12)
    assert 0.0 < scale <= 1.0
    assert (vs, ws) == pytest.approx((scale * v, scale * w))
    if abs(v) <= p.v_max and abs(w) <= p.omega_max:
        assert scale == 1.0
    else:
        assert max(abs(vs) / p.v_max, abs(ws) / p.omega_max) == pytest.approx(1.0)  # as fast as allowed
    before = point_velocity(v, w, th, p.l)
    after = point_velocity(vs, ws, th, p.l)
    assert after == pytest.approx(scale * before, abs=1e-12)  # same direction of motion of P


def test_command_without_neighbours_is_eq_15_when_not_saturated():
    pose, target, p = (1.0, 2.0, 0.7), (1.2, 2.1), ControlParams()
    cmd = unicycle_command(pose, target, 0.1, p)
    point = offset_point(pose, p.l)
    u = p.kp * (np.asarray(target) - point)
    assert cmd.scale == 1.0 and not cmd.guarded
    assert (cmd.v, cmd.omega) == pytest.approx(unicycle_from_point_velocity(u, pose[2], p.l))
    assert cmd.point_velocity == pytest.approx(u)


def test_command_saturates_far_targets_but_still_heads_for_them():
    pose, target, p = (0.0, 0.0, 0.0), (3.0, 4.0), ControlParams()
    cmd = unicycle_command(pose, target, 0.1, p)
    assert abs(cmd.v) <= p.v_max + 1e-12 and abs(cmd.omega) <= p.omega_max + 1e-12
    assert cmd.scale < 1.0
    u = p.kp * (np.asarray(target) - offset_point(pose, p.l))
    pv = np.asarray(cmd.point_velocity)
    assert pv / np.linalg.norm(pv) == pytest.approx(u / np.linalg.norm(u))


def test_target_at_p_gives_zero_command_and_nan_target_raises():
    pose, p = (0.3, -0.2, 1.0), ControlParams()
    cmd = unicycle_command(pose, offset_point(pose, p.l), 0.1, p)  # empty cell: caller passes P
    assert (cmd.v, cmd.omega) == (0.0, 0.0)
    with pytest.raises(ValueError, match="target"):
        unicycle_command(pose, (math.nan, 0.0), 0.1, p)
    with pytest.raises(ValueError, match="target"):
        unicycle_command(pose, (0.0, math.inf), 0.1, p)


# --------------------------------------------------------------------------- collision guard


def test_filtered_command_keeps_the_constraint_after_saturation_and_no_disk_overlap_forms():
    # Drive straight at a parked robot known exactly (radius rho): the gap shrinks but never
    # closes.
    p = ControlParams()
    dt, pose = 0.1, np.array([0.0, 0.0, 0.0])
    other, r = np.array([[1.0, 0.0]]), np.array([p.rho])
    for _ in range(100):
        cmd = unicycle_command(pose, (2.0, 0.0), dt, p, other, r)
        assert isinstance(cmd, Command)
        pose = unicycle_exact(pose, cmd.v, cmd.omega, dt)
        gap = np.linalg.norm(offset_point(pose, p.l) - other[0]) - p.rho - r[0]
        assert gap >= -1e-9
    assert gap < 0.05  # it did get close (the filter keeps margin and bend: 0.03 m)


def _body_clearance(pose, ws, r_robot):
    """How far the robot body (the disk r_robot around the axle centre) is inside S (m)."""
    return float(np.min(ws.offsets - ws.normals @ np.asarray(pose[:2]) - r_robot))


def test_a_neighbour_published_on_the_robots_point_does_not_pin_it():
    # The pinning attack: a peer publishes a point on top of the robot's P and keeps it there.
    # The guard used to return (0, 0) for it; the robot now drives to its target 2.9 m away.
    p, dt, ws = ControlParams(), 0.05, Workspace.rectangle(0.0, 0.0, 10.0, 10.0)
    pose = np.array([2.0, 2.0, 0.7])
    fake, r = offset_point(pose, p.l)[None, :], np.array([0.1 + p.rho])
    target = np.array([4.0, 4.2])
    start = offset_point(pose, p.l)
    for _ in range(int(40 / dt)):
        cmd = unicycle_command(pose, target, dt, p, fake, r, ws)
        pose = unicycle_exact(pose, cmd.v, cmd.omega, dt)
    point = offset_point(pose, p.l)
    assert np.linalg.norm(point - start) > 2.8
    assert np.linalg.norm(point - target) < 0.01
    assert np.linalg.norm(point - fake[0]) > p.rho + r[0]  # out of the overlap


def test_a_robot_on_its_target_with_a_neighbour_on_it_moves_out_of_the_overlap():
    # Nothing to do but leave: the robot moves off the neighbour and stops where the disks part.
    p, dt, ws = ControlParams(), 0.05, Workspace.rectangle(0.0, 0.0, 10.0, 10.0)
    pose = np.array([5.0, 3.0, 0.0])
    q, r = offset_point(pose, p.l)[None, :], np.array([0.1 + p.rho])
    for _ in range(int(40 / dt)):
        point = offset_point(pose, p.l)
        cmd = unicycle_command(pose, point, dt, p, q, r, ws)  # target = P: a zero coverage command
        pose = unicycle_exact(pose, cmd.v, cmd.omega, dt)
    gap = np.linalg.norm(offset_point(pose, p.l) - q[0]) - p.rho - r[0]
    assert -1e-3 < gap < 0.05


def test_a_neighbour_disk_pushing_toward_the_wall_never_pushes_the_body_out():
    # A big disk (a peer claiming a 1 m radius) overlaps the robot from inside the workspace
    # and the target lies behind it: the escape points straight at the wall. Without walls the
    # body ends 0.63 m outside S (robot 6 of the issue); with them it stops at the wall.
    p, dt = ControlParams(), 0.05
    ws = Workspace.rectangle(0.0, 0.0, 10.0, 10.0)
    q, r = np.array([[1.0, 5.0]]), np.array([1.0 + p.rho])
    worst = {}
    for walls in (ws, None):
        pose = np.array([0.5, 5.0, 0.0])
        worst[walls is None] = math.inf
        for _ in range(int(40 / dt)):
            cmd = unicycle_command(pose, (3.0, 5.0), dt, p, q, r, walls)
            pose = unicycle_exact(pose, cmd.v, cmd.omega, dt)
            worst[walls is None] = min(worst[walls is None], _body_clearance(pose, ws, p.r_robot))
    assert worst[False] >= -1e-9  # the body never left S
    assert worst[True] < -0.5


def test_a_neighbour_disk_beside_the_robot_near_a_wall_is_left_along_the_wall():
    p, dt = ControlParams(), 0.05
    ws = Workspace.rectangle(0.0, 0.0, 10.0, 10.0)
    q, r = np.array([[1.0, 5.0]]), np.array([1.0 + p.rho])
    pose, worst = np.array([0.5, 5.0, 0.0]), math.inf
    for _ in range(int(40 / dt)):
        cmd = unicycle_command(pose, (3.0, 5.3), dt, p, q, r, ws)
        pose = unicycle_exact(pose, cmd.v, cmd.omega, dt)
        worst = min(worst, _body_clearance(pose, ws, p.r_robot))
    assert worst >= 0.0
    assert np.linalg.norm(offset_point(pose, p.l) - q[0]) >= p.rho + r[0]  # out, and around it
    assert np.linalg.norm(offset_point(pose, p.l) - (3.0, 5.3)) < 0.01


def test_command_feeds_a_consistent_measurement_to_the_estimator():
    # A unicycle whose actuation is 0.9 of the command; saturation active; the estimator sees
    # y = -u_sent / Kp and the offset point's actual velocity at the same instant.
    p, dt, k = ControlParams(), 0.1, 0.9
    est = make_estimator("hnn")
    state, pose = est.initial_state(), np.array([0.0, 0.0, 0.3])
    for step in range(60):
        target = (2.0, 1.0) if step < 30 else (0.0, 1.5)
        cmd = unicycle_command(pose, target, dt, p)
        pdot = point_velocity(k * cmd.v, k * cmd.omega, pose[2], p.l)
        state = est.step(state, measurement_from_command(cmd.point_velocity, pdot, p.kp), dt)
        pose = unicycle_exact(pose, k * cmd.v, k * cmd.omega, dt)
    assert est.gain(state) == pytest.approx([k, k], rel=1e-9)


@pytest.mark.parametrize(
    "call, name",
    [
        (lambda: ControlParams(l=0.0), "l"),
        (lambda: ControlParams(kp=-1.0), "kp"),
        (lambda: ControlParams(kp=(1.0, 0.0)), "kp"),
        (lambda: ControlParams(v_max=math.nan), "v_max"),
        (lambda: ControlParams(omega_max=0.0), "omega_max"),
        (lambda: ControlParams(r_robot=-0.1), "r_robot"),
        (lambda: offset_point((0.0, 0.0), 0.1), "pose"),
        (lambda: offset_point((0.0, math.nan, 0.0), 0.1), "pose"),
        (lambda: unicycle_command((0.0, 0.0, 0.0), (1.0, 1.0), 0.0), "dt"),
        (lambda: unicycle_command((0.0, 0.0, 0.0), (1.0, 1.0), -0.1), "dt"),
        (lambda: unicycle_command((0.0, 0.0, 0.0), (1.0, 1.0), 0.1, params=None), "params"),
        (lambda: unicycle_command((0, 0, 0), (1, 1), 0.1, others=[[1.0, 1.0]], radii=[0.1, 0.2]), "radii"),
        (lambda: unicycle_command((0, 0, 0), (1, 1), 0.1, others=[[1.0, math.nan]], radii=[0.1]), "others"),
        (lambda: unicycle_command((0, 0, 0), (1, 1), 0.1, others=[[1.0, 1.0]], radii=[-0.1]), "radii"),
        (lambda: unicycle_command((0, 0, 0), (1, 1), math.inf, others=[[1, 0]], radii=[0.3]),
         "dt"),
        (lambda: unicycle_command((0, 0, 0), (1, 1), 0.1, others=[[1, 0]], radii=[0.3],
                                  workspace=[[0, 0], [1, 1]]), "workspace"),
        (lambda: unicycle_command((0, 0, 0), (1, 1), 0.1, safety="on"), "safety"),
        (lambda: ControlParams(v_escape=0.0), "v_escape"),
        (lambda: ControlParams(v_escape=-0.1), "v_escape"),
        (lambda: saturate(1.0, math.nan, 0.65, 3.0), "omega"),
        (lambda: unicycle_from_point_velocity((1.0, 0.0), 0.0, -0.1), "l"),
        (lambda: point_velocity(1.0, 0.0, math.nan, 0.1), "theta"),
        (lambda: offset_point(np.zeros((4, 2)), 0.1), "pose"),
        (lambda: offset_point([[0.0, 0.0, 0.0], [0.0, math.inf, 0.0]], 0.1), "pose"),
        (lambda: offset_point(np.zeros((4, 3)), 0.0), "l"),
        (lambda: saturate(np.ones(3), np.array([1.0, math.nan, 0.0]), 0.65, 3.0), "omega"),
        (lambda: saturate(np.ones(3), np.ones(3), 0.0, 3.0), "v_max"),
        (lambda: unicycle_from_point_velocity(np.ones((3, 1)), np.zeros(3), 0.1), "u"),
        (lambda: unicycle_from_point_velocity(np.ones((3, 2)), np.full(3, math.nan), 0.1), "theta"),
    ],
)
def test_bad_input_raises_value_error_naming_the_argument(call, name):
    with pytest.raises(ValueError, match=name):
        call()


def test_the_array_forms_run_the_one_robot_maps_on_every_row():
    """offset_point, unicycle_from_point_velocity and saturate over many robots (the simulator's
    calls) give, bit for bit, what they give for each robot alone; shapes broadcast."""
    rng = np.random.default_rng(5)
    poses = rng.uniform(-8.0, 8.0, (4, 5, 3))
    pts = offset_point(poses, 0.13)
    assert pts.shape == (4, 5, 2)
    for idx in np.ndindex(4, 5):
        assert np.array_equal(pts[idx], offset_point(tuple(poses[idx].tolist()), 0.13))
    u, th = rng.normal(size=(7, 2)), rng.uniform(-4.0, 4.0, 7)
    v, omega = unicycle_from_point_velocity(u, th, 0.2)
    assert [(a, b) for a, b in zip(v.tolist(), omega.tolist())] == \
        [unicycle_from_point_velocity(u[k], th[k], 0.2) for k in range(7)]
    v1, omega1 = unicycle_from_point_velocity(u[2], th, 0.2)  # one velocity, many headings
    assert v1.shape == (7,) and v1[2] == v[2] and omega1[2] == omega[2]
    vs, ws = rng.normal(scale=2.0, size=50), rng.normal(scale=6.0, size=50)
    out = saturate(vs, ws, 0.65, 3.0)
    assert [tuple(col) for col in np.column_stack(out).tolist()] == \
        [saturate(a, b, 0.65, 3.0) for a, b in zip(vs.tolist(), ws.tolist())]
    assert np.all((out[2] > 0.0) & (out[2] <= 1.0)) and np.sum(out[2] < 1.0) > 25  # most saturate
