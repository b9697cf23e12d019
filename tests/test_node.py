"""AgentNode without a network: validation, neighbour table, liveliness, pose watchdog."""

import math
import time

import msgpack
import numpy as np
import pytest

from swarm import keys, wire
from swarm.agent import Agent
from swarm.mission.build import agent_params_of, workspace_of
from swarm.mission.scenario import load_scenario
from swarm.node import AgentNode

FLEET = "t"


def _node(robot, *, epoch=1, timeout=1.0, pose_timeout=0.5):
    sc = load_scenario("paper-15")
    # the paper's estimator, which moves on every paired sample (wls holds samples after a
    # change of the command for its drive's lag: not what the pairing tests below look at)
    agent = Agent(robot, agent_params_of(sc, "hnn"), workspace_of(sc))
    return AgentNode(FLEET, agent, neighbour_timeout_s=timeout, pose_timeout_s=pose_timeout,
                     epoch_ns=epoch, wall_clock=time.time, wall_of=lambda t: t)


def _pose(robot, x, y, th=0.0, seq=0, epoch=5):
    msg = wire.Pose(wire.Header(robot, epoch, seq, time.time()), x, y, th, 0.0, 0.0, 0.1, 0.0)
    return keys.topic(FLEET, robot, "pose"), wire.encode(msg)


def _published(res, topic):
    return [wire.decode(d) for k, d in res.publish if k.endswith("/" + topic)]


def test_two_nodes_exchange_state_and_see_each_other():
    a, b = _node(1, epoch=11), _node(2, epoch=22)
    ra = a.tick(0.0, poses=[(*_pose(1, 2.0, 2.0), 0.0)])
    rb = b.tick(0.0, poses=[(*_pose(2, 6.0, 6.0), 0.0)])
    assert ra.stepped and rb.stepped
    gossip_a = [(k, d, 0.05) for k, d in ra.publish if k.endswith("/state")]
    gossip_b = [(k, d, 0.05) for k, d in rb.publish if k.endswith("/state")]
    ra = a.tick(0.1, gossip=gossip_b, poses=[(*_pose(1, 2.0, 2.0, seq=1), 0.1)])
    rb = b.tick(0.1, gossip=gossip_a, poses=[(*_pose(2, 6.0, 6.0, seq=1), 0.1)])
    assert ra.neighbours == 1 and rb.neighbours == 1
    state = _published(ra, "state")[0]
    assert state.neighbours == (2,)
    # Robot 1's side of the bisector x + y = 8.1 of P1 = (2.1, 2) and P2 = (6.1, 6) has
    # 8.1^2 / 2 = 32.8 m^2; the uncertainty radii (0.1 m) carve the neutral band out of it.
    assert 30.0 < state.area < 32.8
    cmd = _published(ra, "cmd")[0]
    assert np.isfinite(cmd.v) and np.isfinite(cmd.omega)


def test_stale_and_departed_neighbours_leave_and_rejoin():
    a, b = _node(1), _node(2, epoch=22)
    rb = b.tick(0.0, poses=[(*_pose(2, 6.0, 6.0), 0.0)])
    g = [(k, d) for k, d in rb.publish if k.endswith("/state")][0]
    a.tick(0.0, gossip=[(*g, 0.0)], poses=[(*_pose(1, 2.0, 2.0), 0.0)])
    assert len(a.peers.fresh(0.5)) == 1
    assert a.peers.fresh(1.5) == []  # older than the 1 s timeout
    a.peer_gone(2, 0.2)  # its liveliness token went
    assert a.peers.fresh(0.3) == []
    rb = b.tick(0.6, poses=[(*_pose(2, 6.0, 6.0, seq=1), 0.6)])
    g = [(k, d) for k, d in rb.publish if k.endswith("/state")][0]
    a.ingest_gossip([(*g, 0.6)])  # came back: rejoins with its next state
    assert [n.id for n in a.peers.fresh(0.7)] == [2]


def test_no_pose_means_stop_and_no_state():
    a = _node(1, pose_timeout=0.5)
    res = a.tick(0.0)
    assert not res.stepped
    (cmd,) = _published(res, "cmd")
    assert (cmd.v, cmd.omega) == (0.0, 0.0)
    assert _published(res, "state") == []
    a.tick(0.0, poses=[(*_pose(1, 2.0, 2.0), 0.0)])
    res = a.tick(0.6)  # pose older than 0.5 s
    assert not res.stepped and a.stats.no_pose == 2


def test_malformed_and_hostile_input_is_counted_never_raised():
    a = _node(1)
    state_key = keys.topic(FLEET, 2, "state")
    good = wire.State(wire.Header(2, 9, 5, time.time()), (6.0, 6.0), 0.1, 0.0, -math.sqrt(2.0), (),
                      (6.0, 6.0), (1.0, 1.0), 1.0, 1.0, 0.0)
    bad_nan = wire.to_dict(good) | {"weight": float("nan")}
    items = [
        (state_key, b"\xff\xfe garbage", 0.0),
        (state_key, msgpack.packb(bad_nan), 0.0),
        (keys.topic(FLEET, 3, "state"), wire.encode(good), 0.0),  # id 2 on robot 3's key
        ("swarm/t/notanid/state", wire.encode(good), 0.0),
        (state_key, wire.encode(good), 0.0),
        (state_key, wire.encode(good), 0.0),  # replay
    ]
    res = a.tick(0.0, gossip=items, poses=[(*_pose(1, 2.0, 2.0), 0.0)])
    assert res.stepped
    c = a.rejections.counts
    assert c["msgpack"] == 1 and c["nonfinite"] == 1 and c["id_mismatch"] == 1
    assert c["bad_key"] == 1 and c["replay"] == 1
    assert [n.id for n in a.peers.fresh(0.0)] == [2]
    values = a.status_values()
    assert values["rejected"] == 5 and values["rej_replay"] == 1


def test_another_process_with_my_id_is_detected():
    a = _node(1, epoch=100)
    impostor = wire.State(wire.Header(1, 999, 0, time.time()), (6.0, 6.0), 0.1, 0.0, -math.sqrt(2.0), (),
                          (6.0, 6.0), (1.0, 1.0), 1.0, 1.0, 0.0)
    a.ingest_gossip([(keys.topic(FLEET, 1, "state"), wire.encode(impostor), 0.0)])
    assert a.stats.duplicate_id == 1
    assert a.peers.fresh(0.0) == []


def test_a_failing_step_stops_the_robot_and_is_counted(monkeypatch):
    a = _node(1)

    def broken(*args, **kwargs):
        raise RuntimeError("kernel failure")

    monkeypatch.setattr(a.agent, "step", broken)
    res = a.tick(0.0, poses=[(*_pose(1, 2.0, 2.0), 0.0)])
    assert not res.stepped and a.stats.step_errors == 1
    (cmd,) = _published(res, "cmd")
    assert (cmd.v, cmd.omega) == (0.0, 0.0)


@pytest.mark.parametrize("topic", ["cmd", "status"])
def test_outgoing_messages_decode_on_their_keys(topic):
    a = _node(4)
    res = a.tick(0.0, poses=[(*_pose(4, 2.0, 2.0), 0.0)])
    out = res.publish + [a.status_message()]
    for key, data in out:
        fleet, robot, name = keys.parse(key)
        assert (fleet, robot) == (FLEET, 4)
        assert wire.decode(data, name, robot).header.id == 4


def _pose_cmd(robot, x, y, seq, cmd_seq, v=0.1):
    msg = wire.Pose(wire.Header(robot, 5, seq, time.time()), x, y, 0.0, v, 0.0, 0.1, 0.0, cmd_seq)
    return keys.topic(FLEET, robot, "pose"), wire.encode(msg)


def test_estimator_takes_only_twists_of_the_last_command():
    a = _node(1)
    res = a.tick(0.0, poses=[(*_pose_cmd(1, 2.0, 2.0, 0, -1, v=0.0), 0.0)])
    (cmd,) = _published(res, "cmd")
    k0 = a.state.k_hat
    # The twist was executed under an older command: the estimator holds, the rest runs.
    res = a.tick(0.05, poses=[(*_pose_cmd(1, 2.0, 2.0, 1, cmd.header.seq - 1), 0.05)])
    assert res.stepped and a.state.k_hat == k0 and a.stats.unpaired == 1
    (cmd,) = _published(res, "cmd")
    # Held by the drive (-2): also not a sample of the command.
    a.tick(0.10, poses=[(*_pose_cmd(1, 2.0, 2.0, 2, -2), 0.10)])
    assert a.state.k_hat == k0 and a.stats.unpaired == 2
    (cmd,) = _published(a.tick(0.15, poses=[(*_pose_cmd(1, 2.0, 2.0, 3, -2), 0.15)]), "cmd")
    # Its own last command: the estimator moves.
    a.tick(0.20, poses=[(*_pose_cmd(1, 2.0, 2.0, 4, cmd.header.seq), 0.20)])
    assert a.state.k_hat != k0 and a.stats.unpaired == 3


def test_world_reports_the_command_its_twist_came_from():
    import time as _time

    from simworld.process.drive import WorldNode
    from swarm.mission.scenario import load_scenario as _load

    node = WorldNode(_load("turtlebot-2"), FLEET, 1 / 60, 1, _time.time)
    cmd = wire.Cmd(wire.Header(1, 9, 41, time.time()), 0.1, 0.0)
    node.tick(0.0, [(keys.topic(FLEET, 1, "cmd"), wire.encode(cmd), 0.0)])
    poses = {wire.decode(d).header.id: wire.decode(d) for _, d in node.pose_messages(
        node.measured())}
    assert poses[1].cmd_seq == 41 and poses[2].cmd_seq == -2  # robot 2 never had a command


def test_before_time_zero_the_robot_is_held_and_its_start_told():
    """Before a launcher's common start every agent publishes where it starts, so that the
    first step sees the whole fleet, as the lockstep world's step 0 does."""
    a, b = _node(1, epoch=11), _node(2, epoch=22)
    rb = b.tick(-0.4, poses=[(*_pose(2, 6.0, 6.0, th=np.pi / 2), -0.4)])
    assert not rb.stepped and b.stats.steps == 0 and b.stats.before_start == 1
    cmd, = _published(rb, "cmd")
    assert (cmd.v, cmd.omega) == (0.0, 0.0)
    told, = _published(rb, "state")
    l = b.agent.params.control.l
    assert told.point == pytest.approx((6.0, 6.0 + l))  # P, l ahead of the wheels' axis
    assert (told.weight, told.area) == (0.0, 0.0)
    assert told.delta == pytest.approx(b.agent.delta(b.state))
    assert b.state.time is None  # nothing was integrated
    gossip = [(k, d, -0.3) for k, d in rb.publish if k.endswith("/state")]
    ra = a.tick(0.0, gossip=gossip, poses=[(*_pose(1, 2.0, 2.0), -0.1)])
    assert ra.stepped and ra.neighbours == 1
    assert _published(ra, "state")[0].neighbours == (2,)


def test_the_agent_loop_survives_failing_puts_ticks_and_statuses(monkeypatch):
    """The status put used to be unguarded in swarm.runtime: one exception ended the loop."""
    from swarm.config import AgentConfig
    from swarm.runtime import AgentProcess

    proc = AgentProcess(AgentConfig(fleet=FLEET, robot=1, scenario="turtlebot-2"))
    assert proc.node.bounds.roster == frozenset({1, 2})
    assert proc.node.bounds.r_max == pytest.approx(max(r.radius for r in proc.scenario.robots))

    class FailingBus:
        def __init__(self):
            self.sent = []

        def put(self, key, data):
            if key.endswith("/status"):
                raise RuntimeError("session gone")
            self.sent.append(key)

    bus = FailingBus()
    proc.step_once(bus, 0.0, with_status=True)  # no pose yet: a stop command; the status fails
    assert proc.publish_errors == 1 and bus.sent == [keys.topic(FLEET, 1, "cmd")]

    def broken(*args, **kwargs):
        raise RuntimeError("bug")

    monkeypatch.setattr(proc.node, "tick", broken)
    monkeypatch.setattr(proc.node, "status_message", broken)
    proc.step_once(bus, 0.05, with_status=True)
    assert proc.loop_errors == 2 and bus.sent[-1] == keys.topic(FLEET, 1, "cmd")
    monkeypatch.undo()
    extra = proc._status_extra()
    assert extra["loop_errors"] == 2 and extra["publish_errors"] == 1


def test_a_hostile_state_that_used_to_end_the_loop_is_rejected_and_the_status_encodes():
    """Issue 18: a state with header t = -1.7e308 through the node, then the status encode."""
    a = _node(1)
    bad = wire.State(wire.Header(2, 9, 5, -1.7e308), (6.0, 6.0), 0.1, 0.0, -math.sqrt(2.0), (),
                     (6.0, 6.0), (1.0, 1.0), 1.0, 1.0, 0.0)
    res = a.tick(0.0, gossip=[(keys.topic(FLEET, 2, "state"), wire.encode(bad), 0.0)],
                 poses=[(*_pose(1, 2.0, 2.0), 0.0)])
    assert res.stepped and a.rejections.counts["time_skew"] == 1
    _, data = a.status_message()
    assert wire.decode(data, "status", 1).values["rej_time_skew"] == 1


def _skewed_state(robot, point, ahead_s, seq=0):
    """A plausible state of ``robot`` whose sender's clock runs ``ahead_s`` s ahead."""
    t = time.time() + ahead_s
    return keys.topic(FLEET, robot, "state"), wire.encode(wire.State(
        wire.Header(robot, int(t * 1e9), seq, t), point, 0.1, 0.0, -math.sqrt(2.0), (), point,
        (1.0, 1.0), 1.0, 1.0, 0.0))


@pytest.mark.parametrize("ahead_s", [400.0, 3600.0, -400.0])
def test_a_robot_rejected_for_its_clock_is_still_an_obstacle(ahead_s):
    """Issue 18: its state is rejected (counted under its clock reason) and is no generator of
    the cell, but the guard keeps clear of it until it falls silent."""
    alone, a = _node(1), _node(1)
    alone.tick(0.0, poses=[(*_pose(1, 2.0, 2.0), 0.0)])
    p = alone.last_result.point
    toward = (alone.last_result.target - p) / np.linalg.norm(alone.last_result.target - p)
    in_the_way = tuple(float(v) for v in p + 0.45 * toward)
    res = a.tick(0.0, gossip=[(*_skewed_state(2, in_the_way, ahead_s), 0.0)],
                 poses=[(*_pose(1, 2.0, 2.0), 0.0)])
    reason = "time_skew" if ahead_s < 0 else "epoch_future"
    assert res.stepped and a.rejections.counts[reason] == 1
    assert a.peers.ids() == [] and a.stats.off_clock_state == 1
    assert a.last_result.cell.area == pytest.approx(alone.last_result.cell.area, rel=1e-12)
    assert a.last_result.diagnostics["guarded"] and not alone.last_result.diagnostics["guarded"]
    assert np.hypot(*a.last_result.command.point_velocity) < \
        np.hypot(*alone.last_result.command.point_velocity)
    # Silent for longer than the neighbour timeout (1 s): no longer an obstacle.
    a.tick(1.5, poses=[(*_pose(1, 2.0, 2.0, seq=1), 1.5)])
    assert not a.last_result.diagnostics["guarded"]
    assert a.status_values()["off_clock_state"] == 1


def test_an_off_clock_state_outside_the_bounds_is_no_obstacle():
    a = _node(1)
    a.tick(0.0, gossip=[(*_skewed_state(2, (50.0, 2.0), 400.0), 0.0)],
           poses=[(*_pose(1, 2.0, 2.0), 0.0)])
    assert a.stats.off_clock_state == 0 and a.obstacle_claims == {}


def _state_of(robot, epoch, seq, point, weight=0.0):
    return keys.topic(FLEET, robot, "state"), wire.encode(wire.State(
        wire.Header(robot, epoch, seq, time.time()), point, 0.1, weight,
        weight - math.sqrt(2.0), (), point, (1.0, 1.0), 1.0, 1.0, 0.0))


def test_a_second_epoch_for_a_live_id_is_never_believed_but_kept_clear_of():
    """Issue 18: an impostor of robot 2 (a fresh epoch, newer than the genuine one) while robot
    2 is live: its states are rejected (``epoch_conflict``), robot 2's own stay in use, and the
    impostor's point is an obstacle (two robots configured with one id are both real)."""
    a = _node(1)
    genuine, impostor = (5.0, 5.0), (2.6, 2.0)
    a.tick(0.0, gossip=[(*_state_of(2, 100, 0, genuine), 0.0)],
           poses=[(*_pose(1, 2.0, 2.0), 0.0)])
    for k in range(1, 6):
        t = 0.05 * k
        a.tick(t, gossip=[(*_state_of(2, 999, k, impostor, weight=3.0), t - 0.01),
                          (*_state_of(2, 100, k, genuine), t)],
               poses=[(*_pose(1, 2.0, 2.0, seq=k), t)])
    assert a.rejections.counts["epoch_conflict"] == 5
    assert "replay" not in a.rejections.counts  # the genuine states were all accepted
    [nb] = a.peers.fresh(0.25)
    assert nb.position == genuine and nb.weight == 0.0
    [obstacle] = a.obstacles(0.25, a.peers.fresh(0.25))
    assert obstacle.position == impostor and math.isnan(obstacle.weight)
    # Robot 2 restarts: its old token goes, and the new epoch is believed at once.
    a.peer_gone(2, 0.3)
    a.ingest_gossip([(*_state_of(2, 200, 0, (6.0, 6.0)), 0.31)])
    assert [n.position for n in a.peers.fresh(0.32)] == [(6.0, 6.0)]
    assert a.obstacles(0.32, a.peers.fresh(0.32)) == []  # the claims are older than the token
