"""Point-offset control (eqs. 8-9, 14-15): kinematics, saturation, collision guard, no NaN."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from swarm.control import (
    Command,
    ControlParams,
    axle_centre,
    collision_guard,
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


def test_guard_in_contact_removes_the_approach_component_and_lets_sideways_motion_pass():
    rho, dt = 0.25, 0.1
    p = np.zeros(2)
    other, r = np.array([[0.5, 0.0]]), np.array([0.25])  # gap = 0.5 - 0.25 - 0.25 = 0 exactly
    u = collision_guard(p, [0.5, 0.4], other, r, rho, dt)
    assert u.tolist() == [0.0, 0.4]
    u = collision_guard(p, [-0.5, 0.4], other, r, rho, dt)  # moving away: untouched
    assert u.tolist() == [-0.5, 0.4]


def test_guard_in_an_overlap_moves_apart_at_a_bounded_speed():
    rho, dt = 0.21, 0.1
    p = np.zeros(2)
    # overlap 0.01 m: restored within one step, 0.1 m/s away from the neighbour, sideways free
    other, r = np.array([[0.3, 0.0]]), np.array([0.1])
    assert collision_guard(p, [0.5, 0.4], other, r, rho, dt) == pytest.approx([-0.1, 0.4])
    # overlap 1 mm: 0.01 m/s suffice, and that is all the guard asks for
    other = np.array([[0.309, 0.0]])
    assert collision_guard(p, [0.5, 0.0], other, r, rho, dt) == pytest.approx([-0.01, 0.0])
    # a deep overlap is left at v_escape, not faster; a robot at rest starts moving
    other = np.array([[0.1, 0.0]])
    assert collision_guard(p, [0.0, 0.0], other, r, rho, dt) == pytest.approx([-0.1, 0.0])
    assert collision_guard(p, [0.0, 0.0], other, r, rho, dt, v_escape=0.25) == \
        pytest.approx([-0.25, 0.0])
    assert collision_guard(p, [-0.5, 0.4], other, r, rho, dt) == pytest.approx([-0.5, 0.4])


def test_guard_between_two_overlapping_neighbours_backs_out_of_the_wedge():
    rho, dt = 0.21, 0.1
    others = np.array([[0.25, 0.1], [0.25, -0.1]])
    r = np.array([0.1, 0.1])  # both overlap P's disk by 0.04 m
    u = collision_guard(np.zeros(2), [1.0, 0.0], others, r, rho, dt)
    n = others / np.linalg.norm(others, axis=1)[:, None]
    assert n @ u == pytest.approx([-0.1, -0.1])  # both gaps reopen at 0.1 m/s
    assert u[0] < 0 and abs(u[1]) < 1e-12


def test_guard_between_opposite_overlaps_takes_the_least_violating_velocity():
    # Overlapped from the left and the right: no velocity leaves both. The least common
    # relaxation (0.1 m/s) leaves u_x = 0, and the sideways part of u passes.
    others, r = np.array([[0.3, 0.0], [-0.3, 0.0]]), np.array([0.1, 0.1])
    u = collision_guard(np.zeros(2), [0.5, 0.4], others, r, 0.21, 0.1)
    assert u == pytest.approx([0.0, 0.4], abs=1e-9)


def test_guard_with_a_neighbour_on_p_escapes_along_the_command_never_freezes():
    # A neighbour on P gives no direction: it counts as lying behind the escape direction, the
    # command itself (toward the target). A command faster than v_escape passes unchanged.
    p = [1.0, 1.0]
    assert collision_guard(p, [0.3, 0.2], [[1.0, 1.0]], [0.1], 0.21, 0.1).tolist() == [0.3, 0.2]
    assert collision_guard(p, [0.03, 0.04], [[1.0, 1.0]], [0.1], 0.21, 0.1) == \
        pytest.approx([0.06, 0.08])  # stretched to 0.1 m/s
    # At rest: away from the nearest edge of S (here the bottom one, y = 0.5 from P), else +x.
    ws = Workspace.rectangle(0.0, 0.5, 10.0, 10.0)
    assert collision_guard(p, [0.0, 0.0], [[1.0, 1.0]], [0.1], 0.21, 0.1, ws) == \
        pytest.approx([0.0, 0.1])
    assert collision_guard(p, [0.0, 0.0], [[1.0, 1.0]], [0.1], 0.21, 0.1) == \
        pytest.approx([0.1, 0.0])


def test_guard_keeps_p_inside_the_workspace_and_brings_it_back():
    ws, rho, dt = Workspace.rectangle(0.0, 0.0, 10.0, 10.0), 0.21, 0.1
    # 0.09 m from the margin: at most 0.9 m/s toward the wall, along it free
    assert collision_guard([0.3, 5.0], [-2.0, 0.5], None, None, rho, dt, ws) == \
        pytest.approx([-0.9, 0.5])
    # across the margin by 0.05 m (localisation jump): back in at 0.1 m/s
    assert collision_guard([0.16, 5.0], [-2.0, 0.5], None, None, rho, dt, ws) == \
        pytest.approx([0.1, 0.5])
    # a corner: both walls
    assert collision_guard([0.2, 0.2], [-1.0, -1.0], None, None, rho, dt, ws) == \
        pytest.approx([0.1, 0.1])
    # without a workspace the same commands pass
    assert collision_guard([0.3, 5.0], [-2.0, 0.5], None, None, rho, dt).tolist() == [-2.0, 0.5]


def test_an_overlap_never_pushes_p_through_a_wall():
    # A disk overlapping from inside pushes P toward the wall, which P's disk already touches:
    # the wall is kept exactly, the overlap's demand is relaxed; sliding along the wall is free.
    ws = Workspace.rectangle(0.0, 0.0, 10.0, 10.0)
    u = collision_guard([0.21, 5.0], [0.0, 0.3], [[0.5, 5.0]], [0.3], 0.21, 0.1, ws)
    assert u[0] == pytest.approx(0.0, abs=1e-9) and u[1] == pytest.approx(0.3)
    u = collision_guard([0.21, 5.0], [-1.0, 0.0], [[0.5, 5.1]], [0.3], 0.21, 0.1, ws)
    assert u[0] >= -1e-9  # not outward


def test_a_disk_that_covers_the_whole_workspace_is_ignored():
    # It excludes no position of S: obeying it could only freeze or scatter the robot.
    ws = Workspace.rectangle(0.0, 0.0, 10.0, 10.0)
    u = collision_guard([2.0, 2.0], [0.3, 0.2], [[5.0, 5.0]], [1e4], 0.21, 0.1, ws)
    assert u.tolist() == [0.3, 0.2]
    # without the workspace the guard cannot tell, and leaves the disk (bounded speed)
    u = collision_guard([2.0, 2.0], [0.3, 0.2], [[5.0, 5.0]], [1e4], 0.21, 0.1)
    assert np.linalg.norm(u) < 1.0 and u @ np.array([3.0, 3.0]) < 0


def _guard_rows(p, q, r, rho, dt, ws, v_escape=0.1):
    """The guard's half-planes n . u <= c (numpy reference) and which are walls."""
    d = q - p
    dist = np.linalg.norm(d, axis=1)
    normals, gaps = d / dist[:, None], dist - rho - r
    hard = np.zeros(len(q), dtype=bool)
    if ws is not None:
        normals = np.vstack([normals, ws.normals])
        gaps = np.concatenate([gaps, ws.offsets - ws.normals @ p - rho])
        hard = np.concatenate([hard, np.ones(len(ws.offsets), dtype=bool)])
    c = np.where(gaps >= 0, gaps / dt, np.maximum(gaps / dt, -v_escape))
    return normals, c, hard


def _least_relaxation(normals, c, soft):
    """min t with {u : normals u <= c + t soft} not empty (scipy's LP), or None if unbounded."""
    from scipy.optimize import linprog

    a = np.column_stack([normals, -soft.astype(float)])
    res = linprog([0.0, 0.0, 1.0], A_ub=a, b_ub=c, bounds=[(None, None)] * 3, method="highs")
    return float(res.x[2]) if res.status == 0 else None


@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(1, 5),
    ux=speed,
    uy=speed,
    walls=st.booleans(),
)
def test_guard_result_is_the_nearest_velocity_of_the_set_or_of_its_least_relaxation(
        seed, n, ux, uy, walls):
    rng = np.random.default_rng(seed)
    rho, dt = 0.21, 0.1
    ws = Workspace.rectangle(-0.5, -0.5, 3.0, 3.0) if walls else None
    p = np.zeros(2)
    others = rng.uniform(-0.6, 0.6, size=(n, 2))
    assume(np.all(np.linalg.norm(others, axis=1) > 1e-3))
    r = rng.uniform(0.0, 0.2, size=n)
    u = np.array([ux, uy])
    g = collision_guard(p, u, others, r, rho, dt, ws)
    normals, c, hard = _guard_rows(p, others, r, rho, dt, ws)
    t = _least_relaxation(normals, c, ~hard)  # the walls alone can be met here
    if t is None or t <= 1e-9:
        t = 0.0  # the set is not empty: g must lie in it
    bound = c + np.where(hard, 0.0, t)
    assert np.all(normals @ g <= bound + 1e-7)
    assert np.all(normals[hard] @ g <= c[hard] + 1e-9)  # the walls hold exactly
    # No velocity of the (relaxed) set among many samples is closer to u.
    samples = rng.uniform(-3.5, 3.5, size=(4000, 2))
    samples = np.vstack([samples, g + rng.normal(scale=1e-3, size=(500, 2))])
    ok = np.all(samples @ normals.T <= bound, axis=1)
    if ok.any():
        assert np.linalg.norm(g - u) <= np.min(np.linalg.norm(samples[ok] - u, axis=1)) + 1e-7
    if t == 0.0 and np.all(c >= 0):
        assert np.linalg.norm(g) <= np.linalg.norm(u) + 1e-12  # 0 is feasible: never longer


def test_guarded_command_keeps_the_constraint_after_saturation_and_no_disk_overlap_forms():
    # Drive straight at a parked neighbour: the gap shrinks but never closes.
    p = ControlParams()
    dt, pose = 0.1, np.array([0.0, 0.0, 0.0])
    other, r = np.array([[1.0, 0.0]]), np.array([0.1])
    for _ in range(100):
        cmd = unicycle_command(pose, (2.0, 0.0), dt, p, other, r)
        assert isinstance(cmd, Command)
        pose = unicycle_exact(pose, cmd.v, cmd.omega, dt)
        gap = np.linalg.norm(offset_point(pose, p.l) - other[0]) - p.rho - r[0]
        assert gap >= -1e-9
    assert gap < 0.01  # it did get close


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
        (lambda: collision_guard([0, 0], [1, 0], [[1, 0]], [0.1], 0.2, math.inf), "dt"),
        (lambda: collision_guard([0, 0], [1, 0], [[1, 0]], [0.1], 0.2, 0.1, v_escape=0.0),
         "v_escape"),
        (lambda: collision_guard([0, 0], [1, 0], [[1, 0]], [0.1], 0.2, 0.1, [[0, 0], [1, 1]]),
         "workspace"),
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
