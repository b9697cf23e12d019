"""The agent step: inputs, neighbours, fallbacks, estimator pairing, weight exchange."""

import math

import numpy as np
import pytest

from swarm.agent import Agent, AgentParams, Neighbour
from swarm.geometry import Workspace
from swarm.safety import SafetyParams

WS = Workspace.rectangle(0, 0, 10, 10)


def _agent(**kw):
    return Agent(1, AgentParams(**kw), WS)


def _nb(j, x, y, r=0.1, w=0.0, delta=0.0, stamp=0.0, nbs=()):
    return Neighbour(j, (x, y), r, w, delta, stamp, tuple(nbs))


def test_first_step_drives_toward_the_centroid():
    a = _agent()
    st = a.initial_state()
    res = a.step(st, (2.0, 2.0, 0.0), (0.0, 0.0), 0.1, [_nb(2, 8.0, 8.0)], 0.0)
    assert res.cell is not None and res.cell.area > 0
    # Target is the centroid of the lower-left GV cell; P moves toward it.
    assert np.allclose(res.target, res.cell.centroid)
    u = np.array(res.command.point_velocity)
    assert u @ (res.target - res.point) > 0
    assert res.state.time == 0.0 and res.diagnostics["neighbours_used"] == 1


def test_stale_and_own_entries_are_ignored():
    a = _agent(neighbour_timeout_s=0.5)
    st = a.initial_state()
    res = a.step(st, (2.0, 2.0, 0.0), (0.0, 0.0), 0.1,
                 [_nb(2, 8.0, 8.0, stamp=0.0), _nb(3, 2.5, 2.0, stamp=-1.0), _nb(1, 3, 3)], 0.2)
    assert res.diagnostics["neighbours_used"] == 1
    assert res.diagnostics["neighbours_dropped"] == 2


def test_empty_cell_falls_back_and_never_gives_nan():
    a = _agent()
    st = a.initial_state(weight=0.0)
    # A neighbour whose disk overlaps ours, with the same weight: both cells are empty.
    res = a.step(st, (5.0, 5.0, 0.0), (0.0, 0.0), 0.3, [_nb(2, 5.3, 5.0, r=0.3)], 0.0)
    assert res.cell is None and res.diagnostics["empty_cell"]
    assert res.diagnostics["fallback"] in ("power-cell", "voronoi-cell")
    assert np.all(np.isfinite(res.target)) and math.isfinite(res.v) and math.isfinite(res.omega)
    # The fallback moves P away from the overlapping neighbour.
    u = np.array(res.command.point_velocity)
    assert u[0] < 0


def test_site_outside_its_cell_moves_toward_the_cell():
    a = _agent()
    st = a.initial_state(weight=0.0)
    # A much heavier neighbour next to us pushes our cell away from our site.
    res = a.step(st, (5.0, 5.0, 0.0), (0.0, 0.0), 0.1, [_nb(2, 5.5, 5.0, w=1.5)], 0.0)
    assert res.cell is not None and res.diagnostics["site_outside_cell"]
    assert res.cell.polygon.distance(__import__("shapely").Point(res.point)) > 0
    u = np.array(res.command.point_velocity)
    assert u @ (res.target - res.point) > 0


@pytest.mark.parametrize("pose, twist, radius, name", [
    ((1.0, float("nan"), 0.0), (0.0, 0.0), 0.1, "pose"),
    ((1.0, 1.0, 0.0), (float("inf"), 0.0), 0.1, "twist"),
    ((1.0, 1.0, 0.0), (0.0, 0.0), -0.1, "radius"),
    ((1.0, 1.0), (0.0, 0.0), 0.1, "pose"),
])
def test_bad_inputs_raise_named_errors(pose, twist, radius, name):
    a = _agent()
    with pytest.raises(ValueError, match=name):
        a.step(a.initial_state(), pose, twist, radius, [], 0.0)


def test_time_must_not_go_back():
    a = _agent()
    res = a.step(a.initial_state(), (1, 1, 0), (0, 0), 0.1, [], 1.0)
    with pytest.raises(ValueError, match="t:"):
        a.step(res.state, (1, 1, 0), (0, 0), 0.1, [], 0.5)


def test_estimator_pairs_the_command_with_the_twist_it_produced():
    """A robot whose wheels execute K times the command: K_hat converges to K exactly."""
    a = _agent(period_s=0.05)
    st = a.initial_state()
    pose = np.array([1.0, 1.0, 0.3])
    gain, dt = 0.7, 0.05
    others = [_nb(2, 9.0, 9.0)]
    executed = (0.0, 0.0)
    for k in range(200):
        res = a.step(st, pose, executed, 0.1, others, k * dt)
        st = res.state
        v, om = gain * res.v, gain * res.omega
        executed = (v, om)
        # exact unicycle arc over dt
        th = pose[2]
        if abs(om) > 1e-12:
            pose = pose + [v / om * (math.sin(th + om * dt) - math.sin(th)),
                           -v / om * (math.cos(th + om * dt) - math.cos(th)), om * dt]
        else:
            pose = pose + [v * dt * math.cos(th), v * dt * math.sin(th), 0.0]
    assert np.allclose(res.k_hat, gain, rtol=1e-6)


def test_weight_exchange_uses_the_published_deltas():
    a = _agent()
    st = a.initial_state(weight=0.0)
    # First step: no published neighbour list yet, so only neighbours listing us count.
    res = a.step(st, (2, 2, 0), (0, 0), 0.1, [_nb(2, 6, 2, delta=-1.0, nbs=(1,))], 0.0)
    st = res.state
    res = a.step(st, (2, 2, 0), (0, 0), 0.1, [_nb(2, 6, 2, delta=-1.0, nbs=(1,))], 0.05)
    # rate = -k_w (delta_1 - delta_2) with delta_1 = 0 - |K_hat|
    d1 = -math.hypot(*st.k_hat)
    assert res.weight == pytest.approx(-0.2 * (d1 + 1.0) * 0.05)


def test_table_path_equals_the_neighbour_list_path():
    """step (a list of Neighbour) and step_table (columns, with the agent's own row) agree
    exactly, step after step, including stale rows, the weight exchange and the hint."""
    from swarm.agent import NeighbourArrays

    a = _agent(neighbour_timeout_s=0.5)
    rng = np.random.default_rng(4)
    st_list = st_table = a.initial_state(weight=0.1)
    pose = np.array([3.0, 4.0, 0.5])
    for k in range(12):
        t = 0.05 * k
        others = [_nb(j, *rng.uniform(0.5, 9.5, 2), r=0.1, w=float(rng.uniform(-0.2, 0.2)),
                      delta=float(rng.normal()), stamp=t - (0.8 if j == 5 else 0.0),
                      nbs=(1,) if j % 2 else ()) for j in range(2, 8)]
        own = _nb(1, 0.0, 0.0)
        res_l = a.step(st_list, tuple(pose), (0.1, 0.2), 0.1, others, t)
        table = NeighbourArrays.from_neighbours(others[:3] + [own] + others[3:])
        res_t = a.step_table(st_table, tuple(pose), (0.1, 0.2), 0.1, table, t)
        assert (res_l.v, res_l.omega, res_l.weight, res_l.delta) == \
            (res_t.v, res_t.omega, res_t.weight, res_t.delta)
        assert np.array_equal(res_l.target, res_t.target)
        assert res_l.state.cell_neighbours == res_t.state.cell_neighbours
        assert res_l.diagnostics["neighbours_used"] == res_t.diagnostics["neighbours_used"] == 5
        st_list, st_table = res_l.state, res_t.state
        pose = pose + [0.01, -0.01, 0.02]


def test_nan_neighbour_delta_is_a_named_error():
    a = _agent()
    st = a.step(a.initial_state(), (2, 2, 0), (0, 0), 0.1, [_nb(2, 6, 2, nbs=(1,))], 0.0).state
    with pytest.raises(ValueError, match="neighbour_deltas"):
        a.step(st, (2, 2, 0), (0, 0), 0.1, [_nb(2, 6, 2, delta=float("nan"), nbs=(1,))], 0.05)


# --------------------------------------------------------------------------- the collision guard


def _drive(agent, pose, others, seconds, dt=0.05):
    """Step ``agent`` for ``seconds`` from ``pose`` with the neighbours ``others(t, P)`` (a list
    of ``Neighbour``), integrating its commands exactly; returns the final pose, the smallest
    clearance (m) of the body (r_robot around the axle centre) to the walls of WS, and the
    diagnostics of every step."""
    st, twist, pose = agent.initial_state(), (0.0, 0.0), np.asarray(pose, dtype=float)
    clearance, diags = math.inf, []
    for k in range(int(round(seconds / dt))):
        t = k * dt
        point = pose[:2] + 0.1 * np.array([math.cos(pose[2]), math.sin(pose[2])])
        res = agent.step(st, pose, twist, 0.1, others(t, point), t)
        st, diags = res.state, diags + [res.diagnostics]
        v, om, th = res.v, res.omega, pose[2]
        if abs(om) > 1e-12:
            pose = pose + [v / om * (math.sin(th + om * dt) - math.sin(th)),
                           -v / om * (math.cos(th + om * dt) - math.cos(th)), om * dt]
        else:
            pose = pose + [v * dt * math.cos(th), v * dt * math.sin(th), 0.0]
        twist = (v, om)
        clearance = min(clearance, float(np.min(WS.offsets - WS.normals @ pose[:2] - 0.11)))
    return pose, clearance, diags


def _point(pose):
    return np.asarray(pose[:2]) + 0.1 * np.array([math.cos(pose[2]), math.sin(pose[2])])


def test_a_peer_publishing_on_the_robots_point_does_not_pin_it():
    # The issue's pinning: a peer publishes a point on top of robot 7's; the guard returned
    # (0, 0) for it and robot 7 moved 0.058 m in 40 s. Now it leaves toward its cell's centroid.
    a = Agent(7, AgentParams(period_s=0.05), WS)
    start_pose = (3.0, 3.0, 0.4)
    fake = tuple(_point(start_pose))

    def others(t, point):
        return [_nb(2, 8.0, 8.0, stamp=t), _nb(9, *fake, stamp=t, nbs=(7,))]

    pose, clearance, _ = _drive(a, start_pose, others, 40.0)
    assert np.linalg.norm(_point(pose) - fake) > 3.0  # moved 4.6 m, out of the overlap
    assert clearance > 0.0


def test_a_huge_radius_clamped_to_r_max_never_pushes_the_body_out_of_the_workspace():
    # Robot 6 of the issue: a peer near it claims a radius of 1e4 m. The guard believes at most
    # r_max (1 m): the disk still overlaps robot 6 and pushes it toward the wall, which holds.
    a = Agent(6, AgentParams(period_s=0.05), WS)

    def others(t, point):
        return [_nb(2, 8.0, 8.0, stamp=t), _nb(3, 8.0, 2.0, stamp=t),
                _nb(9, 1.2, 5.0, r=1e4, stamp=t, nbs=(6,))]

    pose, clearance, diags = _drive(a, (0.6, 5.0, 0.0), others, 40.0)
    assert any(d["guarded"] for d in diags)
    assert clearance >= 0.1 - 1e-9  # P's disk, widened by the own r_i = 0.1 m, stays in S
    # pinned between the wall and the disk: held short of the margin rho + r_i (barrier filter:
    # plus its margin and one period's bend of the path, then braked), never beyond it
    assert 0.21 + 0.1 <= _point(pose)[0] <= 0.21 + 0.1 + 0.03
    # with the filter off there is no safety layer: nothing is filtered, P drives into the disk
    g = Agent(6, AgentParams(period_s=0.05, safety=SafetyParams(enabled=False)), WS)
    pose, clearance, diags = _drive(g, (0.6, 5.0, 0.0), others, 40.0)
    assert not any(d["guarded"] or d["braked"] for d in diags)
    assert _point(pose)[0] > 1.0


def test_a_disk_covering_the_whole_workspace_is_ignored_by_the_guard():
    # With no bound (r_max = inf) the 1e4 m disk contains S: it says nothing of where the robot
    # is, so the guard leaves the command alone instead of freezing or scattering the robot.
    a = Agent(6, AgentParams(period_s=0.05, r_max=math.inf), WS)

    def others(t, point):
        return [_nb(2, 8.0, 8.0, stamp=t), _nb(9, 1.2, 5.0, r=1e4, stamp=t, nbs=(6,))]

    _, clearance, diags = _drive(a, (3.0, 5.0, 0.0), others, 5.0)
    assert not any(d["guarded"] for d in diags) and clearance > 0.0


def test_guard_disks_bound_the_radius_and_drop_unknown_positions():
    from swarm.agent import _guard_disks

    positions = np.array([[1.0, 1.0], [2.0, 2.0], [3.0, 3.0], [4.0, 4.0], [math.nan, 5.0],
                          [6.0, math.inf], [7.0, 7.0]])
    radii = np.array([0.1, 1e4, math.nan, -0.5, 0.1, 0.1, math.inf])
    q, rg = _guard_disks(np.arange(7, dtype=np.int64), positions, radii, 0.21, 0.05, 1.0)
    assert q.tolist() == [[1.0, 1.0], [2.0, 2.0], [3.0, 3.0], [4.0, 4.0], [7.0, 7.0]]
    assert rg.tolist() == [0.1 + 0.21 + 0.05, 1.0 + 0.21 + 0.05, 1.0 + 0.21 + 0.05,
                           0.0 + 0.21 + 0.05, 1.0 + 0.21 + 0.05]
    q, rg = _guard_disks(np.array([0, 1], dtype=np.int64), positions, radii, 0.21, 0.05,
                         math.inf)
    assert rg.tolist() == [0.1 + 0.21 + 0.05, 1e4 + 0.21 + 0.05]


def test_r_max_must_be_a_bound():
    for bad in (-0.1, math.nan):
        with pytest.raises(ValueError, match="r_max"):
            AgentParams(r_max=bad)
