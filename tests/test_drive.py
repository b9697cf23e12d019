"""The simulated drive layer: commands move robots, the watchdog stops them, bad input counts."""

import time

import numpy as np

from simworld.process.drive import WorldNode
from swarm import keys, wire
from swarm.mission.scenario import load_scenario

FLEET = "t"


def _cmd(robot, v, omega, seq, epoch=1):
    return (keys.topic(FLEET, robot, "cmd"),
            wire.encode(wire.Cmd(wire.Header(robot, epoch, seq, time.time()), v, omega)))


def test_commands_move_and_the_watchdog_stops_within_its_timeout():
    import dataclasses

    from swarm.mission.sensing import sensing_preset

    # the ideal drive: a stopped robot stands at once (a Kobuki's decelerates over its lag)
    sc = dataclasses.replace(load_scenario("turtlebot-2"), sensing=sensing_preset("ideal"))
    dt = 1 / 60
    node = WorldNode(sc, FLEET, dt, 1, time.time)
    timeout = sc.drive.command_timeout_s
    start = node.world.poses.copy()
    t = 0.0
    node.tick(t, [(*_cmd(1, 0.2, 0.0, 0), t)])
    for k in range(1, 20):
        node.tick(k * dt)
    moved = np.hypot(*(node.world.poses[0, :2] - start[0, :2]))
    assert moved > 0.02  # 20 ticks at 0.2 m/s times the robot's gain
    # No command since t = 0: from t > timeout on, the robot does not move.
    k = 20
    while k * dt <= timeout + 1e-9:
        node.tick(k * dt)
        k += 1
    held = node.world.poses.copy()
    for j in range(k, k + 30):
        node.tick(j * dt)
    assert np.array_equal(node.world.poses, held)
    assert node.stats.watchdog_events[0] == 1
    assert node.stats.moved_after_watchdog.sum() == 0
    assert np.array_equal(node.world.poses[1], start[1])  # robot 2 never had a command


def _ideal():
    import dataclasses

    from swarm.mission.sensing import sensing_preset

    return dataclasses.replace(load_scenario("turtlebot-2"), sensing=sensing_preset("ideal"))


def _kobuki_watchdog_run(node, dt):
    """Robot 1 at 0.2 m/s for 1 s, then no command for 2 s; the tick times of the held ticks."""
    t = 0.0
    for seq in range(20):
        node.tick(t, [(*_cmd(1, 0.2, 0.0, seq), t)])
        for _ in range(2):
            t += dt
            node.tick(t)
        t += dt
    for _ in range(int(2.0 / dt)):
        node.tick(t)
        t += dt


def test_a_kobuki_base_held_by_the_watchdog_decelerates_within_its_stopping_time():
    """turtlebot-2's Kobuki drive: once the watchdog holds, the base slows through its
    deceleration limit and its lag (so it moves on for a few ticks, which is no fault), and
    is still after ``stop_time``; measured from a stopping time of 0 (an instant stop, the
    ideal drive's) the same run counts the decelerating ticks as moves."""
    sc = load_scenario("turtlebot-2")
    assert not sc.sensing.is_ideal
    dt = 1 / 60
    node = WorldNode(sc, FLEET, dt, 1, time.time)
    _kobuki_watchdog_run(node, dt)
    assert node.stats.watchdog_events[0] == 1
    assert node.stats.moved_after_watchdog.sum() == 0
    assert np.abs(node.world.executed[0]).max() <= 1e-3
    strict = WorldNode(sc, FLEET, dt, 1, time.time)
    strict.world.stop_time = lambda vw: np.zeros(len(vw))  # as if the base stopped at once
    _kobuki_watchdog_run(strict, dt)
    assert strict.stats.moved_after_watchdog[0] > 3


def test_a_world_behind_the_wall_clock_still_stops_a_robot_that_lost_its_commands():
    """A world 45 s behind the clock takes a command delivered at clock time 60 s while its
    own time is 15 s, and no command comes after it: the robot stops ``command_timeout_s`` of
    world time after it, not once the world has caught up 45 s."""
    sc = _ideal()  # a stopped robot stands at once
    dt = 1 / 60
    node = WorldNode(sc, FLEET, dt, 1, time.time)
    timeout = sc.drive.command_timeout_s
    t0, lag = 15.0, 45.0
    node.tick(t0, [(*_cmd(1, 0.2, 0.0, 0), t0 + lag)], now=t0 + lag)
    k = 1
    while k * dt <= timeout + 1e-9:
        node.tick(t0 + k * dt, now=t0 + lag + k * dt)
        k += 1
    held = node.world.poses.copy()
    for j in range(k, k + 60):
        node.tick(t0 + j * dt, now=t0 + lag + j * dt)
    assert np.array_equal(node.world.poses, held)
    assert node.stats.watchdog_events[0] == 1 and node.stats.moved_after_watchdog.sum() == 0


def test_a_world_catching_up_does_not_stop_robots_whose_commands_keep_coming():
    """After a stall the world ticks ten times faster than the clock: 1 s of world time
    passes between two commands of a live agent (20 Hz on the clock). No watchdog stop."""
    sc = _ideal()  # a stopped robot stands at once
    dt = 1 / 60
    node = WorldNode(sc, FLEET, dt, 1, time.time)
    t, now = 0.0, 30.0
    for seq in range(40):
        node.tick(t, [(*_cmd(1, 0.2, 0.0, seq), now)], now=now)
        for _ in range(59):  # 1 s of world time within the clock's 0.05 s
            t += dt
            node.tick(t, now=now)
        t += dt
        now += 0.05
    assert node.stats.watchdog_events[0] == 0 and node.stats.watchdog_stops[0] == 0


def test_bad_commands_are_rejected_and_counted():
    sc = load_scenario("turtlebot-2")
    node = WorldNode(sc, FLEET, 1 / 60, 1, time.time)
    items = [
        (keys.topic(FLEET, 1, "cmd"), b"junk", 0.0),
        (keys.topic(FLEET, 9, "cmd"), _cmd(9, 0.1, 0.0, 0)[1], 0.0),  # unknown robot
        (keys.topic(FLEET, 2, "cmd"), _cmd(1, 0.1, 0.0, 0)[1], 0.0),  # id on the wrong key
        (*_cmd(1, 0.1, 0.0, 5), 0.0),
        (*_cmd(1, 0.3, 0.0, 4), 0.0),  # older sequence number: replay
    ]
    node.tick(0.0, items)
    c = node.rejections.counts
    assert (c["msgpack"], c["unknown_id"], c["id_mismatch"], c["replay"]) == (1, 1, 1, 1)
    assert tuple(node.commands[0]) == (0.1, 0.0)


def test_pose_messages_carry_the_contract():
    sc = load_scenario("turtlebot-2")
    node = WorldNode(sc, FLEET, 1 / 60, 1, time.time)
    msgs = node.pose_messages(node.measured())
    assert len(msgs) == sc.n_robots
    for (key, data), r in zip(msgs, sc.robots):
        p = wire.decode(data, "pose", r.id)
        assert key == keys.topic(FLEET, r.id, "pose")
        assert p.radius == r.radius
        assert np.hypot(p.x - r.pose[0], p.y - r.pose[1]) <= r.radius + 1e-12


def test_hostile_commands_are_counted_and_never_raise():
    sc = load_scenario("turtlebot-2")
    node = WorldNode(sc, FLEET, 1 / 60, 1, time.time)
    skewed = wire.encode(wire.Cmd(wire.Header(1, 1, 0, -1.7e308), 0.1, 0.0))
    items = [("swarm/t/³/cmd", _cmd(1, 0.1, 0.0, 0)[1], 0.0),
             ("swarm/t/٣/cmd", _cmd(1, 0.1, 0.0, 0)[1], 0.0),
             (keys.topic(FLEET, 1, "cmd"), skewed, 0.0),
             (*_cmd(1, 1e300, -1e300, 1), 0.0)]  # finite: the drive saturates it
    for key, payload, _at in items:  # as the inbox's screen does, on zenoh's thread
        node.screen(key, payload)
    node.tick(0.0, items)
    c = node.rejections.counts
    assert c["bad_key"] == 4 and c["time_skew"] == 2
    node.tick(1 / 60)
    assert np.all(np.isfinite(node.world.poses))
    assert node.stats.max_speed[0] <= sc.params.v_max + 1e-12


def _gossip(robot, seq, **changes):
    from math import hypot

    fields = dict(point=(1.0, 1.0), radius=0.05, weight=0.0, k_hat=(1.0, 1.0), neighbours=(),
                  target=(1.0, 1.0), area=1.0, mass=1.0, cost=0.0)
    fields.update(changes)
    fields["delta"] = fields["weight"] - hypot(*fields["k_hat"])
    msg = wire.State(wire.Header(robot, 3, seq, time.time()), fields["point"], fields["radius"],
                     fields["weight"], fields["delta"], tuple(fields["neighbours"]),
                     fields["target"], fields["k_hat"], fields["area"], fields["mass"],
                     fields["cost"])
    return keys.topic(FLEET, robot, "state"), wire.encode(msg)


def test_the_recorder_keeps_only_plausible_states_and_counts_the_rest():
    from simworld.process.recorder import FleetRecorder

    sc = load_scenario("turtlebot-2")
    rec = FleetRecorder(sc, FLEET)
    r = float(max(sc.radii()))
    items = [(*_gossip(1, 0), 0.0),
             (*_gossip(2, 0, radius=1e4), 0.0),
             (*_gossip(2, 1, weight=1e6), 0.0),
             (*_gossip(2, 2, point=(-50.0, 1.0)), 0.0),
             (*_gossip(2, 3, neighbours=(1, 7)), 0.0),
             (*_gossip(2, 4, radius=r), 0.0)]
    rec.ingest(items)
    assert set(rec.latest) == {1, 2} and rec.latest[2][0].header.seq == 4
    assert rec.rejected == 4 and dict(rec.rejections) == {
        "radius": 1, "weight_bound": 1, "outside_workspace": 1, "neighbour_list": 1}
    rec.sample(0.0, sc.poses(), np.zeros((2, 2)))
    assert rec.frame_errors == 0 and rec.rows[0]["weights"].tolist() == [0.0, 0.0]


def test_the_live_view_drops_implausible_states_and_survives_bad_frames(monkeypatch):
    from simworld.outputs import live as live_mod

    sc = load_scenario("turtlebot-2")
    view = live_mod.LiveState(sc, FLEET)
    for key, payload in (_gossip(1, 0), _gossip(2, 0, weight=1e6), _gossip(2, 1, radius=50.0),
                         ("swarm/t/٣/state", _gossip(2, 2)[1])):
        view.states.put(key, payload)
        view.ingest()  # one at a time: the inbox keeps only the newest sample of a key
    assert set(view.latest) == {1, 2}  # no bound on the radius in the view (it grows on robots)
    assert view.rejections == {"weight_bound": 1, "bad_key": 1}

    def broken(*args, **kwargs):
        raise ValueError("degenerate")

    monkeypatch.setattr("swarm.geometry.gpvd_cells", broken)
    f = view.frame(time.time())
    assert view.frame_errors == 1 and all(c is None for c in f.cells)
