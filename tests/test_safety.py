"""The barrier filter (swarm.safety): its rows hold, head-on pairs and corners, braking, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm.agent import Agent, AgentParams, Neighbour
from swarm.control import ControlParams, offset_point, unicycle_command
from swarm.geometry import Workspace
from swarm.safety import (
    BRAKED,
    FILTERED,
    FREE,
    SafetyParams,
    barrier_filter,
    filter_problem,
    path_bend,
    project,
    top_speed,
)

WS = Workspace([[0, 0], [10, 0], [10, 10], [0, 10]])
CP = ControlParams()  # l = 0.1, r_robot = 0.11, v_max = 0.65, omega_max = 3
RHO = CP.rho
DT = 0.05
V_TOP = top_speed(CP.v_max, CP.omega_max, CP.l)
ON = SafetyParams()


def _problem(point, heading, u, others=(), sigma=(), walls=True, params=ON, r_i=0.0):
    edges = WS.edge_rows.copy()
    edges[:, 2] -= r_i
    return filter_problem(point, heading, u, np.reshape(others, (-1, 2)), sigma, rho=RHO,
                          l=CP.l, dt=DT, v_max=CP.v_max, omega_max=CP.omega_max, v_escape=0.1,
                          params=params, edges=edges if walls else None,
                          vertices=WS.vertices if walls else None)


def _within_limits(u, heading):
    """u scaled into the velocity limits at ``heading``, as the agent does before filtering."""
    c, s = math.cos(heading), math.sin(heading)
    v, w = c * u[0] + s * u[1], (-s * u[0] + c * u[1]) / CP.l
    k = min(1.0, CP.v_max / max(abs(v), 1e-300), CP.omega_max / max(abs(w), 1e-300))
    return np.asarray(u) * k


coord = st.floats(0.3, 9.7)
speed = st.floats(-2.0, 2.0)


@settings(max_examples=300, deadline=None)
@given(px=coord, py=coord, th=st.floats(-math.pi, math.pi), ux=speed, uy=speed,
       others=st.lists(st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0),
                                 st.floats(0.0, 0.3)), max_size=6))
def test_the_filter_never_returns_a_velocity_that_violates_a_row_it_was_given(px, py, th, ux,
                                                                               uy, others):
    u = _within_limits((ux, uy), th)
    q = [(px + dx, py + dy) for dx, dy, _ in others]
    pr = _problem((px, py), th, u, q, [s for _, _, s in others])
    v, status = barrier_filter(pr)
    a, b = pr.rows()
    if status == BRAKED:
        assert v.tolist() == [0.0, 0.0]
        assert project(u, a, b) is None  # the exact solve finds no feasible velocity either
        return
    tol = 1e-9 * max(1.0, float(np.max(np.abs(b))))
    assert np.all(a @ v <= b + tol)
    if status == FREE:
        assert v.tolist() == list(u)
    else:
        assert status == FILTERED


@settings(max_examples=100, deadline=None)
@given(px=coord, py=coord, th=st.floats(-math.pi, math.pi), ux=speed, uy=speed,
       others=st.lists(st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)), max_size=5))
def test_the_exact_solve_is_the_qp_optimum_of_quadprog(px, py, th, ux, uy, others):
    pytest.importorskip("qpsolvers")
    pytest.importorskip("quadprog")
    u = _within_limits((ux, uy), th)
    pr = _problem((px, py), th, u, [(px + dx, py + dy) for dx, dy in others], [0.1] * len(others))
    a, b = pr.rows()
    exact = project(u, a, b)
    if exact is None:
        return
    qp = project(u, a, b, solver="quadprog")
    assert qp is not None
    assert np.linalg.norm(exact - u) <= np.linalg.norm(qp - u) + 1e-7


def _step_unicycle(pose, v, omega, dt):
    x, y, th = pose
    if abs(omega) > 1e-12:
        return np.array([x + v / omega * (math.sin(th + omega * dt) - math.sin(th)),
                         y - v / omega * (math.cos(th + omega * dt) - math.cos(th)),
                         th + omega * dt])
    return np.array([x + v * dt * math.cos(th), y + v * dt * math.sin(th), th])


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("offset", [0.0, 0.03])
def test_a_head_on_pair_at_top_speed_with_one_period_of_latency_never_touches(seed, offset):
    # Two robots drive at each other at full speed; each knows the other's P only as measured
    # (within r = 0.05 m) and published one period earlier; commands are held over the period
    # and integrated exactly. The certificate keeps the true points 2 rho apart (bodies far
    # apart); offset breaks the symmetry so that they also slide past each other.
    rng = np.random.default_rng(seed)
    r = 0.05
    safety = SafetyParams()
    poses = [np.array([2.0, 5.0, 0.0]), np.array([8.0, 5.0 + offset, math.pi])]
    targets = [(9.5, 5.0), (0.5, 5.0)]
    published: list[tuple[float, float] | None] = [None, None]
    closest_p, closest_body = math.inf, math.inf
    for _ in range(400):
        measured = []
        for pose in poses:
            e = rng.uniform(-1, 1, 2)
            e *= r * rng.uniform() / max(1.0, np.linalg.norm(e))
            measured.append(np.array([pose[0] + e[0], pose[1] + e[1], pose[2]]))
        commands = []
        for i in range(2):
            j = 1 - i
            seen = published[j]
            others = [] if seen is None else [seen]
            radii = [] if seen is None else [RHO + r + r + V_TOP * DT]  # age: one period
            cmd = unicycle_command(measured[i], targets[i], DT, CP, others, radii, WS, safety)
            commands.append(cmd)
        published = [tuple(offset_point(m, CP.l)) for m in measured]
        poses = [_step_unicycle(p, c.v, c.omega, DT) for p, c in zip(poses, commands)]
        p0, p1 = offset_point(poses[0], CP.l), offset_point(poses[1], CP.l)
        closest_p = min(closest_p, float(np.linalg.norm(p0 - p1)))
        closest_body = min(closest_body, float(np.linalg.norm(poses[0][:2] - poses[1][:2])))
    assert closest_body > 2 * CP.r_robot
    assert closest_p >= 2 * RHO
    if offset > 0:  # not a symmetric deadlock: they pass each other
        assert poses[0][0] > 5.0 > poses[1][0]


@pytest.mark.parametrize("corner", [(0, 0), (10, 0), (10, 10), (0, 10)])
@pytest.mark.parametrize("r_i", [0.0, 0.1])
def test_boundary_rows_hold_at_the_corners_of_s(corner, r_i):
    # Drive P at full speed into each corner: the rows of the two walls meet there, and the
    # body (r_robot around the axle centre) never leaves S, nor P's rho disk moved in by r_i.
    cx, cy = corner
    start = (5.0 + (cx - 5) * 0.6, 5.0 + (cy - 5) * 0.6)
    heading = math.atan2(cy - start[1], cx - start[0])
    pose = np.array([start[0], start[1], heading])
    safety = SafetyParams()
    for _ in range(300):
        cmd = unicycle_command(pose, (cx, cy), DT, CP, None, None, None, safety)
        p = offset_point(pose, CP.l)
        pr = _problem(p, pose[2], _within_limits(
            (CP.kp * (cx - p[0]), CP.kp * (cy - p[1])), pose[2]), r_i=r_i)
        v, _ = barrier_filter(pr)
        a, b = pr.rows()
        assert np.all(a @ v <= b + 1e-12)
        cmd = unicycle_command(pose, (cx, cy), DT, CP, np.zeros((0, 2)), np.zeros(0),
                               Workspace(WS.vertices) if r_i == 0 else _shrunk(r_i), safety)
        pose = _step_unicycle(pose, cmd.v, cmd.omega, DT)
        p = offset_point(pose, CP.l)
        assert np.all(WS.normals @ p - WS.offsets <= -RHO - r_i + 1e-12)
        assert np.all(WS.normals @ pose[:2] - WS.offsets <= -CP.r_robot)
    # it got there: within margin + bend + a few mm of the corner's limit
    limit = RHO + r_i + SafetyParams().margin + path_bend(CP.v_max, CP.omega_max, CP.l, DT)
    assert np.max(WS.normals @ p - WS.offsets) > -limit - 0.005


def _shrunk(r):
    return Workspace([[r, r], [10 - r, r], [10 - r, 10 - r], [r, 10 - r]])


def test_infeasible_rows_brake_and_are_counted():
    # Two neighbours believed to overlap P from opposite sides (a measurement jump): no velocity
    # leaves both, so the filter stops P and says so; the agent reports it.
    pr = _problem((5.0, 5.0), 0.0, (0.3, 0.0), [(5.5, 5.0), (4.5, 5.0)], [0.1, 0.1])
    v, status = barrier_filter(pr)
    assert status == BRAKED and v.tolist() == [0.0, 0.0]
    a, b = pr.rows()
    assert project(pr.u, a, b) is None
    agent = Agent(1, AgentParams(), WS)
    nbs = [Neighbour(2, (5.6, 5.0), 0.1, 0.0, 0.0, 0.0), Neighbour(3, (4.6, 5.0), 0.1, 0.0, 0.0, 0.0)]
    res = agent.step(agent.initial_state(), (4.9, 5.0, 0.0), (0.0, 0.0), 0.1, nbs, 0.0)
    assert res.diagnostics["braked"] and res.command.braked and res.diagnostics["guarded"]
    assert (res.v, res.omega) == (0.0, 0.0)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nan_or_infinite_neighbour_data_is_rejected_before_the_solver(bad):
    with pytest.raises(ValueError, match="others"):
        _problem((5.0, 5.0), 0.0, (0.3, 0.0), [(bad, 5.0)], [0.1])
    with pytest.raises(ValueError, match="sigma"):
        _problem((5.0, 5.0), 0.0, (0.3, 0.0), [(5.5, 5.0)], [bad])
    with pytest.raises(ValueError, match="u"):
        _problem((5.0, 5.0), 0.0, (bad, 0.0))
    # in the agent: a non-finite point or radius is refused by the cell computation before any
    # command (the node drops such samples first); a non-finite stamp leaves the row stale or
    # at age 0: the command stays finite
    agent = Agent(1, AgentParams(), WS)
    for nb in (Neighbour(2, (bad, 5.0), 0.1, 0.0, 0.0, 0.0),
               Neighbour(3, (5.0, 5.6), bad, 0.0, 0.0, 0.0)):
        with pytest.raises(ValueError, match="positions|radii"):
            agent.step(agent.initial_state(), (4.9, 5.0, 0.0), (0.0, 0.0), 0.1, [nb], 0.0)
    res = agent.step(agent.initial_state(), (4.9, 5.0, 0.0), (0.0, 0.0), 0.1,
                     [Neighbour(4, (5.6, 5.0), 0.1, 0.0, 0.0, bad)], 0.0)
    assert math.isfinite(res.v) and math.isfinite(res.omega)
    from swarm.agent import _safety_disks

    q, rg = _safety_disks(np.array([0, 1], dtype=np.int64), np.array([[1.0, 1.0], [bad, 2.0]]),
                          np.array([0.1, 0.1]), np.array([0.0, 0.0]), 0.0, RHO, 0.05, 1.0,
                          (True, 10.0, 0.01, V_TOP, 0.0))
    assert q.tolist() == [[1.0, 1.0]] and rg.tolist() == [pytest.approx(RHO + 0.15)]


def test_a_stale_neighbour_counts_with_how_far_it_may_have_moved():
    # The agent grows a row's radius by its age times P's top speed (0.5 s: 0.36 m); a
    # neighbour 0.9 m ahead, fresh, leaves a command at top speed alone, and heard 0.5 s ago it
    # slows P down.
    from swarm.agent import _safety_disks

    sc = (True, 10.0, 0.01, V_TOP, 0.0)
    rows, pos, radii = np.array([0], dtype=np.int64), np.array([[5.9, 5.0]]), np.array([0.0])
    for age in (0.0, 0.5):
        _, rg = _safety_disks(rows, pos, radii, np.array([0.0]), age, RHO, 0.0, 1.0, sc)
        assert rg[0] == pytest.approx(RHO + V_TOP * age)
    _, rg = _safety_disks(rows, pos, radii, np.array([0.0]), 0.5, RHO, 0.0, 1.0,
                          (False, 10.0, 0.01, V_TOP, 0.0))
    assert rg[0] == pytest.approx(RHO)  # the collision guard alone: no ageing

    def command(age):
        return unicycle_command((4.9, 5.0, 0.0), (9.0, 5.0), DT, CP, [(5.9, 5.0)],
                                [RHO + V_TOP * age], WS, SafetyParams())

    fresh, stale = command(0.0), command(0.5)
    assert fresh.point_velocity[0] == pytest.approx(CP.v_max) and not fresh.guarded
    assert 0.0 <= stale.point_velocity[0] < 0.5 * CP.v_max and stale.guarded


def test_safety_params_and_gain_bound():
    with pytest.raises(ValueError, match="gain"):
        SafetyParams(gain=0.0)
    with pytest.raises(ValueError, match="margin"):
        SafetyParams(margin=-0.1)
    with pytest.raises(ValueError, match="enabled"):
        SafetyParams(enabled=1)  # type: ignore[arg-type]
    from swarm.safety import safety_constants

    assert safety_constants(SafetyParams(gain=100.0), 0.65, 3.0, 0.1, 0.05)[1] == 20.0


def test_safety_tables_give_key_path_errors_in_the_scenario_and_the_agent_config():
    from swarm.config import parse_agent_config
    from swarm.mission.scenario import SafetySpec, parse_safety
    from swarm.validation import ConfigError

    assert parse_safety({}) == SafetySpec()
    assert parse_safety({"margin": 0.05}, default=SafetySpec(gain=4.0)) == \
        SafetySpec(gain=4.0, margin=0.05)
    for bad, key in (({"gain": 0.0}, "safety.gain"), ({"margin": -1.0}, "safety.margin"),
                     ({"enabled": 1}, "safety.enabled"), ({"speed": 1.0}, "speed")):
        with pytest.raises(ConfigError, match=key):
            parse_safety(bad)
        with pytest.raises(ConfigError, match=key):
            parse_agent_config({"fleet": "lab", "robot": 1, "scenario": "paper-15", "safety": bad})
    cfg = parse_agent_config({"fleet": "lab", "robot": 1, "scenario": "paper-15",
                             "safety": {"gain": 5.0}})
    assert cfg.safety == {"gain": 5.0}


def test_goal_mode_drives_p_to_its_goal_through_the_filter():
    # Two robots swap places head-on in goal mode: the filter keeps them apart, the deadlock
    # rule takes them round each other, and both arrive.
    a = Agent(1, AgentParams(), WS, goal=(7.0, 5.0))
    b = Agent(2, AgentParams(), WS, goal=(3.0, 5.0))
    poses = [np.array([2.9, 5.0, 0.0]), np.array([7.1, 5.0, math.pi])]
    states = [a.initial_state(), b.initial_state()]
    closest = math.inf
    for k in range(600):
        t = k * DT
        pts = [offset_point(p, CP.l) for p in poses]
        nbs = [Neighbour(2 - i, tuple(pts[1 - i]), 0.0, 0.0, 0.0, t) for i in range(2)]
        res = [ag.step(st, p, (0.0, 0.0), 0.0, [nb], t)
               for ag, st, p, nb in zip((a, b), states, poses, nbs)]
        states = [r.state for r in res]
        poses = [_step_unicycle(p, r.v, r.omega, DT) for p, r in zip(poses, res)]
        closest = min(closest, float(np.linalg.norm(poses[0][:2] - poses[1][:2])))
    assert closest > 2 * CP.r_robot
    for p, goal in zip(poses, ((7.0, 5.0), (3.0, 5.0))):
        assert np.linalg.norm(offset_point(p, CP.l) - goal) < 0.05


def test_the_summary_reports_true_distances_contacts_and_goals():
    from types import SimpleNamespace

    from simworld.outputs.report.summary import safety_section, true_clearance
    from swarm.mission.scenario import load_scenario

    poses = np.zeros((3, 3, 3))
    poses[:, 1, 0] = [1.0, 0.2, 0.5]  # robot 1 at x = 1, 0.2, 0.5 from robot 0
    poses[:, 2, 0] = 3.0
    assert true_clearance(poses).tolist() == pytest.approx([1.0, 0.2, 0.5])
    sc = load_scenario("swap-8")
    sc = __import__("dataclasses").replace(sc, robots=sc.robots[:3])
    rec = SimpleNamespace(poses=poses, scenario=sc, diagnostics={"guarded": 4, "braked": 1})
    s = safety_section(rec)
    assert s["contacts"] == 1 and s["min_true_distance_m"] == pytest.approx(0.2)
    assert (s["filtered_steps"], s["braked_steps"], s["goals"]) == (4, 1, 3)
    assert s["goals_reached"] == 0 and s["max_goal_error_m"] > 1.0
