"""End to end with real processes on loopback: ``swarm-bridge kobuki-emulator`` on a pty,
``swarm-bridge kobuki --device <pty>`` and a real ``swarm agent`` (scenario turtlebot-2, robot 1),
plus a monitor session in the test.

The robot drives in the emulator (the agent's commands reach the serial port, poses flow back);
SIGKILL of the agent stops the robot within 100 ms of the bridge's watchdog firing (liveliness
loss, or the command timeout); a new agent drives it again; SIGTERM of the bridge writes a stop
and exits 0. Every process is ended by its PID, and the test fails if one is left.
"""

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from procs import gone as _gone
from procs import wait_for as _wait

from swarm import keys, wire
from swarm.transport import Bus, Inbox, Liveliness, ZenohSettings, endpoints, free_ports

FLEET = "e2e"
LIMIT = 0.1            # s: stopped at most this long after the watchdog fires
COMMAND_TIMEOUT = 0.5  # s: the bridge's default
#: An agent on a cold numba cache compiles its kernels first (about a minute).
AGENT_UP_S = 180


class Record:
    """What the emulator process wrote with --record: BaseControls and true poses."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def _lines(self):
        try:
            text = self.path.read_text()
        except FileNotFoundError:
            return []
        return [ln.split() for ln in text.splitlines() if ln.count(" ") >= 3]

    def commands(self, since=-1e300):
        return [(float(p[1]), int(p[2]), int(p[3])) for p in self._lines()
                if p[0] == "cmd" and float(p[1]) > since]

    def truth(self):
        rows = [tuple(map(float, p[1:5])) for p in self._lines() if p[0] == "truth"]
        return rows[-1] if rows else None

    def first_stop(self, since):
        return next((t for t, s, _ in self.commands(since) if s == 0), None)


def _agent_config(path: Path, listen: int, connect: int) -> Path:
    path.write_text(f'fleet = "{FLEET}"\nrobot = 1\nscenario = "turtlebot-2"\n'
                    f'[zenoh]\nlisten = ["tcp/127.0.0.1:{listen}"]\n'
                    f'connect = ["tcp/127.0.0.1:{connect}"]\nmulticast = false\nlease_ms = 1000\n')
    return path


def test_agent_bridge_and_emulator_processes(tmp_path):
    agent_port, bridge_port, agent2_port, mon_port = free_ports(4)
    dev = tmp_path / "kobuki0"
    rec = Record(tmp_path / "emulator.rec")
    procs: dict[str, subprocess.Popen] = {}
    logs = {}

    def start(name, argv):
        logs[name] = open(tmp_path / f"{name}.log", "w")
        procs[name] = subprocess.Popen(argv, stdout=logs[name], stderr=subprocess.STDOUT)
        return procs[name]

    def log_of(name):
        logs[name].flush()
        return (tmp_path / f"{name}.log").read_text()[-3000:]

    bridge_cfg = tmp_path / "bridge.toml"
    bridge_cfg.write_text(
        f'fleet = "{FLEET}"\nrobot = 1\nstatus_hz = 5.0\n'
        f'[zenoh]\nlisten = ["tcp/127.0.0.1:{bridge_port}"]\n'
        f'connect = ["tcp/127.0.0.1:{agent_port}", "tcp/127.0.0.1:{agent2_port}"]\n'
        'multicast = false\nlease_ms = 1000\n'
        f'[kobuki]\ndevice = "{dev}"\ninitial_pose = [0.4, 0.5, 0.0]\n'
        f'command_timeout_s = {COMMAND_TIMEOUT}\nreconnect_interval_s = 0.1\n')
    mon = Bus.open(ZenohSettings(listen=tuple(endpoints([mon_port])), lease_ms=1000,
                                 connect=tuple(endpoints([agent_port, bridge_port, agent2_port]))))
    poses, events, statuses = Inbox(), Inbox(), Inbox()
    live = Liveliness()
    mon.subscribe(keys.topic(FLEET, 1, "pose"), poses)
    mon.subscribe(keys.topic(FLEET, 1, "event"), events)
    mon.subscribe(keys.topic(FLEET, 1, "drive_status"), statuses)
    mon.watch(f"swarm/{FLEET}/1/alive/*", live)
    agent_key, drive_key = keys.alive(FLEET, 1, "agent"), keys.alive(FLEET, 1, "drive")
    seen_events: list[wire.Event] = []

    def drain_events():
        seen_events.extend(wire.decode(p, "event", 1) for _, p, _ in events.take())
        return seen_events

    t_start = time.monotonic()
    try:
        start("emulator", [sys.executable, "-m", "bridge.cli", "kobuki-emulator", "--link",
                           str(dev), "--record", str(rec.path)])
        assert _wait(dev.exists, 10), log_of("emulator")
        start("bridge", [sys.executable, "-m", "bridge.cli", "kobuki", "--robot", "1",
                         "--config", str(bridge_cfg)])
        start("agent", [sys.executable, "-m", "swarm.cli", "agent", "--config",
                        str(_agent_config(tmp_path / "agent.toml", agent_port, bridge_port))])
        assert _wait(lambda: live.is_alive(drive_key), 20), log_of("bridge")
        status = {}

        def status_has(pred):
            for _, p, _ in statuses.take():
                status.update(wire.decode(p, "status", 1).values)
            return pred(status)

        # before the agent is up the bridge holds the base and says why
        assert _wait(lambda: status_has(lambda s: s.get("core_packets", 0) > 10), 10)
        held = []  # poses while the base is held: the initial pose (the agent may be up already)
        if not live.is_alive(agent_key):
            assert status["stopped"] == 1 and status["connected"] == 1
            assert all(s == 0 for _, s, _ in rec.commands())
            held = [wire.decode(p, "pose", 1) for _, p, _ in poses.take()]
        assert _wait(lambda: live.is_alive(agent_key), AGENT_UP_S), log_of("agent")

        # 1. it drives: nonzero BaseControls on the serial port, poses flow and move
        t_up = time.monotonic()
        assert _wait(lambda: any(s != 0 for _, s, _ in rec.commands()), 15), log_of("bridge")
        print(f"agent up {t_up - t_start:.1f} s after the start; driving "
              f"{time.monotonic() - t_up:.2f} s later")
        first = []  # the next pose (the inbox may have been drained a moment ago)
        assert _wait(lambda: bool(first.extend(wire.decode(p, "pose", 1)
                                               for _, p, _ in poses.take()) or first), 5)
        time.sleep(1.5)
        later = [wire.decode(p, "pose", 1) for _, p, _ in poses.take()]
        assert first and later, "no poses from the bridge"
        moved = abs(later[-1].x - first[0].x) + abs(later[-1].y - first[0].y)
        assert moved > 0.01, f"the robot did not move: {first[0]} -> {later[-1]}"
        assert later[-1].radius >= 0.05
        x, y = rec.truth()[1:3]  # the emulator's frame starts at 0; the bridge's at (0.4, 0.5, 0)
        assert abs(later[-1].x - 0.4 - x) < 0.03 and abs(later[-1].y - 0.5 - y) < 0.03
        if held:  # the bridge's frame starts at the configured initial pose
            assert abs(held[-1].x - 0.4) < 0.05 and abs(held[-1].y - 0.5) < 0.05

        # 2. SIGKILL the agent: stopped within LIMIT of the watchdog firing
        t_kill = time.monotonic()
        procs["agent"].send_signal(signal.SIGKILL)
        procs["agent"].wait(5)
        assert _wait(lambda: rec.first_stop(t_kill) is not None, 2 * COMMAND_TIMEOUT + 1)
        t_stop = rec.first_stop(t_kill)
        gone = live.gone_since(agent_key)
        fire = min(t_kill + COMMAND_TIMEOUT, gone if gone is not None else 1e300)
        assert t_stop - fire <= LIMIT, (t_stop - t_kill, gone and gone - t_kill)
        print(f"SIGKILL -> token gone {gone - t_kill if gone else None} s, "
              f"stop written {t_stop - t_kill:.4f} s")
        time.sleep(0.3)
        assert all(s == 0 for _, s, _ in rec.commands(t_stop)), "drove after the stop"
        stops = [e for e in drain_events() if e.event == "stop" and "agent_lost" in e.detail]
        assert stops, [(e.event, e.detail) for e in seen_events]

        # 3. a new agent process (another epoch) drives the robot again
        start("agent2", [sys.executable, "-m", "swarm.cli", "agent", "--config",
                         str(_agent_config(tmp_path / "agent2.toml", agent2_port, bridge_port))])
        t_restart = time.monotonic()
        assert _wait(lambda: any(s != 0 for _, s, _ in rec.commands(t_restart)), AGENT_UP_S), \
            log_of("agent2") + log_of("bridge")

        # 4. SIGTERM the bridge while driving: a stop is written and it exits 0
        assert _wait(lambda: status_has(lambda s: s.get("link_commands", 0) > 10
                                        and s["agent_alive"] == 1 and s["stopped"] == 0), 2)
        assert status["rejected"] == 0 and status["link_agent_lost"] == 1
        t_sig = time.monotonic()
        procs["bridge"].send_signal(signal.SIGTERM)
        assert procs["bridge"].wait(10) == 0, log_of("bridge")
        assert _wait(lambda: rec.first_stop(t_sig) is not None, 1)
        t_stop = rec.first_stop(t_sig)
        assert t_stop - t_sig <= LIMIT
        print(f"SIGTERM -> stop written {t_stop - t_sig:.4f} s")
        assert _wait(lambda: (rec.commands(t_sig) or [(0, 1, 0)])[-1][1] == 0, 1)
        assert _wait(lambda: not live.is_alive(drive_key), 5)

        procs["agent2"].send_signal(signal.SIGTERM)
        assert procs["agent2"].wait(20) == 0
        procs["emulator"].send_signal(signal.SIGTERM)
        assert procs["emulator"].wait(10) == 0
    finally:
        left = []
        for name, p in procs.items():
            if p.poll() is None:
                left.append(name)
                p.kill()          # by its PID
                p.wait(10)
        mon.close()
        for f in logs.values():
            f.close()
    assert not left, f"processes left running: {left}"
    assert all(_gone(p.pid) for p in procs.values())


@pytest.mark.slow
def test_bridge_fleet_command_drives_every_robot_and_stops_cleanly(tmp_path):
    """``swarm-bridge fleet turtlebot-2``: two emulated Kobukis, two bridges, two agents (slow: the
    four processes start in parallel; run with -m slow)."""
    from bridge.fleet import run_fleet

    lines = []
    code = run_fleet("turtlebot-2", tmp_path / "fleet", duration_s=2.0, status_s=0.5,
                     fleet="fl", printer=lines.append)
    text = "\n".join(lines)
    assert code == 0, text
    assert "every robot drives" in text and "all exited 0" in text
    finals = [ln for ln in lines if ln.startswith("robot ")]
    assert len(finals) == 2 and all("last BaseControl speed 0 mm/s" in ln for ln in finals)
    assert "x=0.400 y=0.500" not in finals[0], "robot 1 never moved"
