"""Rehearsal of a deployment (``simworld fleet --drive kobuki``): the world's Kobukis on ptys, and
a short fleet of real agents and real bridges on them."""

import math
import os
import tty

import numpy as np
import pytest
from procs import gone, wait_for

from bridge.kobuki.commands import encode_base_control
from bridge.kobuki.feedback import decode_feedback
from bridge.kobuki.finder import PacketFinder
from bridge.kobuki.kinematics import speed_radius_to_velocity, velocity_to_speed_radius
from bridge.kobuki.odometry import DiffDriveOdometry
from simworld.fleet.launcher import Fleet, FleetError
from simworld.process.kobuki_ports import KobukiPorts
from simworld.world.kobuki import KobukiWorld
from swarm import keys, wire
from swarm.mission.scenario import load_scenario
from swarm.mission.sensing import sensing_preset
from swarm.transport import Bus, Inbox, ZenohSettings


def _world(n: int = 2) -> KobukiWorld:
    poses = [(0.5 + i, 0.5, 0.3 * i) for i in range(n)]
    return KobukiWorld(poses, [(1.0, 1.0)] * n, sensing_preset("kobuki"), l=0.1, seed=3,
                       ids=list(range(1, n + 1)), keep_feedback=True)


class _Host:
    """The bridge's end of one pty: raw mode, the bridge's packet finder and decoders."""

    def __init__(self, path) -> None:
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(self.fd)
        self.finder = PacketFinder()

    def feedback(self) -> list:
        out = []
        while True:
            try:
                data = os.read(self.fd, 4096)
            except BlockingIOError:
                return out
            out += [decode_feedback(p) for p in self.finder.feed(data)]

    def close(self) -> None:
        os.close(self.fd)


def test_the_ptys_carry_the_worlds_counters_and_its_commands(tmp_path):
    world = _world(2)
    ports = KobukiPorts(world, [1, 2], tmp_path).open()
    hosts = [_Host(ports.path(rid)) for rid in (1, 2)]
    try:
        dt = 1.0 / 60.0
        for _ in range(6):  # standing still: packets stream, nothing moves
            world.hold(dt)
            assert ports.exchange().tolist() == [[0.0, 0.0], [0.0, 0.0]]
        still = [h.feedback() for h in hosts]
        assert all(len(f) >= 4 for f in still)
        assert len({(f.basic.left_encoder, f.basic.right_encoder) for f in still[0]}) == 1
        # Robot 1 gets an arc, robot 2 a spin; the command in force is what the base executes.
        os.write(hosts[0].fd, encode_base_control(257, 400))
        os.write(hosts[1].fd, encode_base_control(115, 1))
        odo = [DiffDriveOdometry(heading="gyro") for _ in hosts]
        got = [[], []]
        start = world.odometry_poses()
        for k in range(90):  # 1.5 s
            cmds = ports.exchange()
            if k > 0:
                assert cmds[0] == pytest.approx(speed_radius_to_velocity(257, 400))
                assert cmds[1] == pytest.approx(speed_radius_to_velocity(115, 1))
            world.step(cmds, dt)
            for i, h in enumerate(hosts):
                got[i] += h.feedback()
        ports.exchange()  # the last step's packets
        for i, h in enumerate(hosts):
            got[i] += h.feedback()
            for fb in got[i]:
                odo[i].update(fb.basic, fb.inertial)
        end = world.odometry_poses()
        for i in range(2):
            assert len(got[i]) >= 70  # 50 Hz over 1.5 s
            # The bridge's odometry over the pty's packets moves exactly as the world's own
            # odometry over the same counters (same code, same samples, one fewer at the start).
            moved = math.hypot(*(end[i, :2] - start[i, :2]))
            mine = math.hypot(odo[i].x, odo[i].y)
            assert moved > 0.05 or abs(end[i, 2] - start[i, 2]) > 0.5
            assert mine == pytest.approx(moved, abs=0.02)
        assert world.executed[1, 0] == pytest.approx(0.0, abs=1e-6)  # a spin: no forward speed
        assert world.executed[1, 1] > 0.9
        s = ports.stats()
        assert s["1"]["base_controls"] == 1 and s["1"]["command_problems"] == 0
        assert s["2"]["packets_sent"] == len(still[1]) + len(got[1])
    finally:
        for h in hosts:
            h.close()
        ports.close()
    assert not any(ports.path(rid).exists() for rid in (1, 2))


def test_the_base_keeps_its_last_command_without_a_bridge(tmp_path):
    """No watchdog in the emulated base (the real one may not stop either): the bridge's."""
    world = _world(1)
    ports = KobukiPorts(world, [1], tmp_path).open()
    host = _Host(ports.path(1))
    try:
        os.write(host.fd, encode_base_control(200, 0))
        ports.exchange()
        for _ in range(120):  # 2 s with nobody writing
            world.step(ports.exchange(), 1.0 / 60.0)
        assert world.executed[0, 0] == pytest.approx(0.2, abs=1e-3)
    finally:
        host.close()
        ports.close()


def test_drive_kobuki_needs_a_kobuki_world(tmp_path):
    import dataclasses

    ideal = dataclasses.replace(load_scenario("turtlebot-2"), sensing=sensing_preset("ideal"))
    with pytest.raises(FleetError, match="sensing"):
        Fleet(ideal, "turtlebot-2", tmp_path, drive="kobuki")
    # the bundled turtlebot-2 measures with the kobuki preset: a rehearsal can drive it
    Fleet(load_scenario("turtlebot-2"), "turtlebot-2", tmp_path / "ok", drive="kobuki")
    with pytest.raises(ValueError, match="keep_feedback"):
        KobukiPorts(KobukiWorld([(0, 0, 0)], [(1, 1)], sensing_preset("kobuki"), l=0.1, seed=1),
                    [1], tmp_path)


def _three_robots(tmp_path):
    path = tmp_path / "rehearsal-3.toml"
    text = load_path_text("turtlebot-2").replace("duration_s = 60.0", "duration_s = 6.0")
    text = text.replace("[[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]]",
                        "[[0.0, 0.0], [3.0, 0.0], [3.0, 3.0], [0.0, 3.0]]")
    # Three corners of a 3 m square, far apart (no safety braking) and far from their
    # centroids: every robot drives most of the run.
    text = text.split("[[robots]]")[0] + "".join(
        f"[[robots]]\nid = {rid}\npose = [{x}, {y}, {th}]\ngain = [{g}, {g}]\nradius = 0.1\n"
        for rid, x, y, th, g in ((1, 0.3, 0.3, 0.0, 0.8), (2, 2.7, 0.3, 1.6, 1.0),
                                 (3, 1.5, 2.7, -1.6, 1.0)))
    path.write_text(text + '\n[sensing]\npreset = "kobuki"\n')
    return path


def load_path_text(name: str) -> str:
    from swarm.mission.scenario import resolve_scenario

    return resolve_scenario(name).read_text()


def test_a_rehearsal_fleet_drives_real_bridges_and_ends_every_process(tmp_path):
    path = _three_robots(tmp_path)
    sc = load_scenario(path)
    heard: dict[int, list[tuple[float, float]]] = {1: [], 2: [], 3: []}
    box: dict = {}

    def progress(t, total, view):  # the agents' commands, as their bridges receive them
        if "bus" not in box:
            box["bus"] = Bus.open(ZenohSettings(connect=(fleet.world_endpoint,)))
            box["cmds"] = Inbox()
            box["bus"].subscribe(keys.every(fleet.fleet, "cmd"), box["cmds"])
        for key, payload, _ in box["cmds"].take():
            rid = keys.parse(key)[1]
            msg = wire.decode(payload, "cmd", rid)
            heard[rid].append((msg.v, msg.omega))

    fleet = Fleet(sc, str(path), tmp_path / "out", mcap=False, figures=False, drive="kobuki", estimator="wls",
                  progress=progress)
    try:
        summary = fleet.run()
    finally:
        if "bus" in box:
            box["bus"].close()
    pids = {c.log_path.stem: c.popen.pid for c in fleet.children}
    assert sorted(pids) == ["agent-1", "agent-2", "agent-3", "bridge-1", "bridge-2",
                            "bridge-3", "world"]
    assert all(wait_for(lambda p=p: gone(p), 5) for p in pids.values()), "a process was left"
    f = summary["fleet"]
    assert f["crashes"] == 0, f["unexpected_exits"]
    assert all(e["code"] == 0 and not e["hung"] for e in f["exits"]), f["exits"]
    assert summary["complete"] and f["drive"] == "kobuki"
    assert summary["sim_time_s"] == pytest.approx(6.0, abs=0.2)
    assert summary["sensing"]["preset"] == "kobuki"
    world = f["world"]
    for rid in ("1", "2", "3"):
        port, bridge = world["kobuki_ports"][rid], f["bridges"][rid]
        assert port["command_problems"] == 0
        assert port["base_controls"] > 100  # the bridge resends after every packet
        assert port["packets_sent"] > 40 * 6  # 50 Hz from before scenario time 0
        assert bridge["core_packets"] > 0 and bridge["core_feedback_problems"] == 0
        assert bridge["core_fixes"] > 0 and bridge["core_rejected_fixes"] == 0
        assert bridge["core_commands"] > 0 and bridge["core_rejected_commands"] == 0
        assert bridge["rejected"] == 0
    # No agent rejected a peer: the bridges' radii are within the rehearsal's r_max.
    assert all(a.get("rejected", 0) == 0 for a in f["agents"].values()), f["agents"]
    assert summary["diagnostics"].get("rejected_by_recorder", 0) == 0
    # The robots moved as commanded. Every moving BaseControl the world executed is an agent's
    # command, through the bridge's (speed mm/s, radius mm) conversion ...
    ts = np.load(tmp_path / "out" / "timeseries.npz")
    dt = float(ts["dt"])
    gains = {1: 0.8, 2: 1.0, 3: 1.0}
    for k, rid in enumerate(ts["ids"].tolist()):
        sent = np.array(heard[rid])
        assert len(sent) > 20, rid
        executed = [c for c in ts["commands"][:, k] if abs(c[0]) + abs(c[1]) > 0]
        assert len(executed) > 10, rid
        # The base's int16 radius saturates at 32.767 m, as on a real Kobuki (kobuki_core's
        # conversion): a command with a small |w| executes as w = v / 32.767 m. So each sent
        # command is compared also as the base executes it.
        as_executed = np.array([speed_radius_to_velocity(*velocity_to_speed_radius(a, b))
                                for a, b in sent])
        for v, w in executed:
            near = [(d[:, 0] <= 0.002) & (d[:, 1] <= 0.01 + 0.01 * abs(w))
                    for d in (np.abs(sent - (v, w)), np.abs(as_executed - (v, w)))]
            assert (near[0] | near[1]).any(), (rid, v, w)
        # ... and each robot's true path is its gain times the path of those commands, less
        # what the motor lag and the acceleration limits (0.5 m/s^2) take off short moves.
        true_path = np.linalg.norm(np.diff(ts["poses"][:, k, :2], axis=0), axis=1).sum()
        commanded = np.abs(ts["commands"][:-1, k, 0]).sum() * dt
        assert commanded > 0.2, (rid, commanded)
        assert 0.6 * gains[rid] * commanded < true_path < 1.05 * gains[rid] * commanded, \
            (rid, true_path, commanded)
    # And the coverage did what it does: the cost fell and the robots reached their targets.
    # (Row 0 may hold the states the agents sent before scenario time 0, with no cell yet.)
    cost, err = ts["cost"], ts["position_error"]
    assert cost[-1] < 0.8 * cost[1:5].max()
    assert (err[-1] < 0.5 * err[1:5].max(axis=0)).all()


def test_the_command_line_refuses_a_rehearsal_on_ideal_bases(tmp_path, capsys):
    from simworld.cli import main

    assert main(["fleet", "turtlebot-2", "--drive", "kobuki", "--sensing", "ideal",
                 "--out", str(tmp_path)]) == 2
    assert "--sensing kobuki" in capsys.readouterr().err
    assert main(["serve", "turtlebot-2", "--fleet", "t", "--drive", "kobuki"]) == 2
    assert "--kobuki-dir" in capsys.readouterr().err
