"""The safety filter under delays (issue 15): the own pose and command delays, the latency seen
in a neighbour's stamp, and silent peers kept as obstacles (swarm.safety, swarm.node)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from swarm import keys, wire
from swarm.agent import Agent, Neighbour
from swarm.mission.build import agent_params_of, workspace_of
from swarm.mission.scenario import load_scenario
from swarm.node import SILENT_MOTION_S, AgentNode
from swarm.safety import OwnDelay, SafetyParams, filter_problem, top_speed, with_delays

FLEET = "t"


def test_own_delay_is_the_command_delay_seen_and_the_motion_it_allows():
    d = OwnDelay(0.05, 1.0)
    assert d.delays(1.0, 1.0) == (0.0, 0.0)  # nothing sent, nothing seen
    d.sent(7, 0.0, 0.5)
    d.sent(8, 0.05, 0.2)
    d.applied(-1, 0.2)  # the drive does not say: no delay seen
    d.applied(99, 0.2)  # not one of ours
    spread, delay = d.delays(0.05, 0.05)
    assert delay == 0.0 and spread == 0.0  # no delay seen yet, the pose is of now
    d.applied(7, 0.25)  # measured at 0.25 under command 7, sent at 0: it took up to 0.25 s
    spread, delay = d.delays(0.3, 0.25)
    assert delay == pytest.approx(0.25)
    # commands since 0.25 - 0.25 - 0.1: both; the fastest 0.5 m/s over age 0.05 + delay 0.25
    assert spread == pytest.approx(0.5 * (0.05 + 0.25))
    d.applied(8, 0.30)
    assert d.delays(0.3, 0.3)[1] == pytest.approx(0.25)  # the largest in the window
    # a pose older than the cap counts as the cap, a command delay too
    far = OwnDelay(0.05, 0.5)
    far.sent(1, 0.0, 1.0)
    far.applied(1, 3.0)
    assert far.delays(10.0, 0.0) == (pytest.approx(1.0 * (0.5 + 0.5)), 0.5)
    with pytest.raises(ValueError):
        OwnDelay(0.0, 1.0)


def _problem(safety: SafetyParams, spread: float, delay: float):
    ws = workspace_of(load_scenario("swap-8"))
    pr = filter_problem((3.0, 3.0), 0.0, (0.3, 0.1), [[4.0, 3.2], [2.2, 2.5]], [0.05, 0.1],
                        rho=0.21, l=0.1, dt=0.05, v_max=0.65, omega_max=3.0, v_escape=0.1,
                        params=safety, edges=ws.edge_rows, vertices=ws.vertices)
    if spread or delay:
        from dataclasses import replace

        pr = replace(pr, safety=with_delays(pr.safety, spread, delay))
    return pr


def test_zero_delays_change_no_row_and_delays_widen_every_pair_and_move_every_wall():
    on = SafetyParams()
    a0, b0 = _problem(on, 0.0, 0.0).rows()
    pr = _problem(on, 0.0, 0.0)
    a1, b1 = pr.__class__(**{**pr.__dict__, "safety": with_delays(pr.safety, 0.0, 0.0)}).rows()
    assert np.array_equal(a0, a1) and np.array_equal(b0, b1)  # bit for bit
    spread, delay = 0.04, 0.2
    v_top = top_speed(0.65, 3.0, 0.1)
    a2, b2 = _problem(on, spread, delay).rows()
    # the same rows as a problem whose neighbours' sigma is 2 spread + v_top delay larger
    ws = workspace_of(load_scenario("swap-8"))
    edges = ws.edge_rows.copy()
    edges[:, 2] -= spread
    ref = filter_problem((3.0, 3.0), 0.0, (0.3, 0.1), [[4.0, 3.2], [2.2, 2.5]],
                         np.array([0.05, 0.1]) + 2 * spread + v_top * delay, rho=0.21, l=0.1,
                         dt=0.05, v_max=0.65, omega_max=3.0, v_escape=0.1, params=on,
                         edges=edges, vertices=ws.vertices)
    a3, b3 = ref.rows()
    assert np.array_equal(a2, a3) and b2 == pytest.approx(b3, abs=1e-12)
    assert np.all(b2 <= b0 + 1e-12) and np.any(b2 < b0 - 1e-6)
    with pytest.raises(ValueError):
        with_delays(pr.safety, -0.1, 0.0)
    with pytest.raises(ValueError):
        with_delays(pr.safety, 0.0, math.nan)


def _head_on(with_delays_: bool, lat: float, dur: float = 8.0) -> float:
    """Two robots of swap-8 drive at each other's start through the filter, every link
    delayed by ``lat`` (s): the pose reaches the agent, the command the drive, the state the
    neighbour ``lat`` late; the drive holds the newest command that arrived. The smallest true
    axle distance (m). ``with_delays_``: what the node gives the agent (stamps at sending, the
    own delays); else the stamps at arrival and no own delay (before issue 15's fix)."""
    sc = load_scenario("swap-8")
    params, ws = agent_params_of(sc), workspace_of(sc)
    starts = [(1.5, 3.5, 0.0), (5.5, 3.5, math.pi)]
    goals = [(5.4, 3.5), (1.6, 3.5)]
    agents = [Agent(i + 1, params, ws, goal=goals[i]) for i in range(2)]
    states = [a.initial_state(0.0) for a in agents]
    own = [OwnDelay(0.05, 1.0) for _ in agents]
    true = np.array(starts, dtype=float)
    hist: list[list[tuple[float, tuple, int]]] = [[(0.0, tuple(true[i]), -1)] for i in range(2)]
    pending: list[list[tuple[float, float, float, int]]] = [[], []]
    cmd = [(0.0, 0.0, -1), (0.0, 0.0, -1)]
    published: list[list[tuple[float, tuple[float, float]]]] = [[], []]
    dt_phys, every = 0.005, 10  # 200 Hz physics, 20 Hz control
    dmin = math.inf
    for k in range(int(round(dur / dt_phys)) + 1):
        t = k * dt_phys
        if k % every == 0:
            for i, a in enumerate(agents):
                tm, pose, applied = [h for h in hist[i] if h[0] <= t - lat + 1e-9][-1] \
                    if t >= lat else hist[i][0]
                pub = [p for p in published[1 - i] if p[0] <= t - lat + 1e-9]
                nbs = [Neighbour(2 - i, pub[-1][1], 0.02, 0.0, 0.0,
                                 pub[-1][0] if with_delays_ else t, ())] if pub else []
                delays = (0.0, 0.0)
                if with_delays_:
                    own[i].applied(applied, tm)
                    delays = own[i].delays(t, tm)
                res = a.step(states[i], pose, (0.0, 0.0), 0.02, nbs, t, delays=delays)
                states[i] = res.state
                seq = k // every
                own[i].sent(seq, t, math.hypot(*res.command.point_velocity))
                pending[i].append((t + lat, res.v, res.omega, seq))
                published[i].append((t, (float(res.point[0]), float(res.point[1]))))
        for i in range(2):
            while pending[i] and pending[i][0][0] <= t + 1e-9:
                cmd[i] = pending[i].pop(0)[1:]
            v, w, s = cmd[i]
            x, y, th = true[i]
            true[i] = (x + v * math.cos(th) * dt_phys, y + v * math.sin(th) * dt_phys,
                       th + w * dt_phys)
            hist[i].append((t + dt_phys, tuple(true[i]), s))
        dmin = min(dmin, float(np.hypot(*(true[0, :2] - true[1, :2]))))
    return dmin


@pytest.mark.parametrize("lat", [0.05, 0.2])
def test_a_head_on_pair_with_every_link_delayed_never_touches(lat):
    """200 ms on every link (the fault suite's latency case): with the delays in D_ij the pair
    keeps 2 r_robot apart; without them (the stamps at arrival, no own delay) it touches."""
    r_robot = 0.11
    assert _head_on(True, lat) >= 2 * r_robot
    if lat >= 0.2:
        assert _head_on(False, lat) < 2 * r_robot


def _node(robot, wall0, timeout=1.0):
    sc = load_scenario("paper-15")
    agent = Agent(robot, agent_params_of(sc), workspace_of(sc))
    return AgentNode(FLEET, agent, neighbour_timeout_s=timeout, pose_timeout_s=0.5,
                     epoch_ns=1, wall_clock=time.time, wall_of=lambda t: wall0 + t)


def _pose(robot, x, y, seq, sent_wall, cmd_seq=-1):
    msg = wire.Pose(wire.Header(robot, 5, seq, sent_wall), x, y, 0.0, 0.0, 0.0, 0.02, 0.0,
                    cmd_seq)
    return keys.topic(FLEET, robot, "pose"), wire.encode(msg)


def _state(robot, seq, point, sent_wall):
    return keys.topic(FLEET, robot, "state"), wire.encode(wire.State(
        wire.Header(robot, 77, seq, sent_wall), point, 0.02, 0.0, -math.sqrt(2.0), (), point,
        (1.0, 1.0), 1.0, 1.0, 0.0))


def test_the_latency_seen_ages_a_neighbour_and_a_silent_peer_stays_an_obstacle():
    """A state that took 0.2 s is stamped when it was sent; a peer silent past the timeout
    (frozen) stays in the filter as an obstacle, no generator of the cell, its age stopping at
    the timeout; when it speaks again it is a neighbour again."""
    wall0 = time.time()
    a = _node(1, wall0)
    a.tick(0.0, gossip=[(*_state(2, 0, (3.0, 2.0), wall0 - 0.2), 0.0)],
           poses=[(*_pose(1, 2.0, 2.0, 0, wall0), 0.0)])
    nb = a._aged(a.peers.fresh(0.0)[0], 0.0)
    assert nb.stamp == pytest.approx(-0.2, abs=1e-6)
    assert a.last_result.diagnostics["neighbours_used"] == 1
    area_with = a.last_result.cell.area
    # Silent for 3 s (the neighbour timeout is 1 s): an obstacle, no generator.
    a.tick(3.0, poses=[(*_pose(1, 2.0, 2.0, 1, wall0 + 3.0), 3.0)])
    [ob] = a.obstacles(3.0, [])
    assert ob.id == 2 and math.isnan(ob.weight) and ob.stamp == pytest.approx(3.0 - SILENT_MOTION_S)
    assert a.last_result.diagnostics["neighbours_used"] == 0
    assert a.last_result.cell.area > area_with
    assert a.last_result.diagnostics["guarded"]  # robot 1 heads for its centroid, past robot 2
    # Its token went too (killed): still there as a body.
    a.peer_gone(2, 3.1)
    assert [o.id for o in a.obstacles(3.2, [])] == [2]
    # It speaks again: a neighbour, no longer an obstacle.
    a.ingest_gossip([(*_state(2, 0, (3.0, 2.0), wall0 + 3.3), 3.3)])
    fresh = a.peers.fresh(3.3)
    assert [n.id for n in fresh] == [2] and a.obstacles(3.3, fresh) == []


def test_the_node_gives_the_agent_its_own_pose_and_command_delays():
    wall0 = time.time()
    a = _node(1, wall0)
    a.tick(0.0, poses=[(*_pose(1, 2.0, 2.0, 0, wall0), 0.0)])
    sent = a._last_cmd_seq
    assert a.own_delay.delays(0.0, 0.0) == (0.0, 0.0)
    # The pose of 0.25 (measured 0.1 s before it arrived) was executed under that command.
    a.tick(0.25, poses=[(*_pose(1, 2.0, 2.0, 1, wall0 + 0.15, cmd_seq=sent), 0.25)])
    assert a._pose_measured == pytest.approx(0.15, abs=1e-6)
    spread, delay = a.own_delay.delays(0.25, a._pose_measured)
    assert delay == pytest.approx(0.15, abs=1e-6) and spread >= 0.0
