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
    sc = load_scenario("turtlebot-2")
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
