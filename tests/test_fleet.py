"""Real processes on loopback: one agent process against a test drive, and a whole fleet with
process faults and an impaired network (simworld fleet)."""

import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest
from procs import gone as _gone
from procs import wait_for as _wait

from simworld.fleet.launcher import Fleet, warm_caches
from swarm import keys, wire
from swarm.mission.scenario import load_scenario, resolve_scenario
from swarm.transport import Bus, Inbox, Liveliness, ZenohSettings, endpoints, free_ports


def test_bad_agent_config_exits_2_with_the_key(tmp_path):
    cfg = tmp_path / "agent.toml"
    cfg.write_text('fleet = "t"\nrobot = 1\nscenario = "paper-15"\n[timeouts]\npose_s = -1\n')
    p = subprocess.run([sys.executable, "-m", "swarm.cli", "agent", "--config", str(cfg)],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert "timeouts.pose_s" in p.stderr


@pytest.fixture(scope="module")
def warm_kernels():
    """Compile (or load) the kernels once here, so that the processes started next load them
    from the on-disk cache instead of compiling on a cold machine within the test's wait."""
    warm_caches(load_scenario("turtlebot-2"), "hnn")


def test_agent_process_drives_and_stops_cleanly_on_sigterm(tmp_path, warm_kernels):
    agent_port, drive_port = free_ports(2)
    cfg = tmp_path / "agent.toml"
    start, phase, hz = time.time(), 0.3, load_scenario("turtlebot-2").control_hz
    cfg.write_text(f'fleet = "tp"\nrobot = 1\nscenario = "turtlebot-2"\n'
                   f'start_time = {start!r}\ntick_phase = {phase}\n'
                   f'[zenoh]\nlisten = ["tcp/127.0.0.1:{agent_port}"]\nlease_ms = 1000\n')
    drive = Bus.open(ZenohSettings(listen=tuple(endpoints([drive_port])),
                                   connect=tuple(endpoints([agent_port])), lease_ms=1000))
    proc = subprocess.Popen([sys.executable, "-m", "swarm.cli", "agent", "--config", str(cfg)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        cmds, states, live = Inbox(), Inbox(), Liveliness()
        drive.subscribe(keys.topic("tp", 1, "cmd"), cmds)
        drive.subscribe(keys.topic("tp", 1, "state"), states)
        drive.watch(keys.every_alive("tp", "agent"), live)
        token = keys.alive("tp", 1, "agent")
        assert _wait(lambda: live.is_alive(token), 120), "the agent never came up"
        pub = drive.publisher(keys.topic("tp", 1, "pose"))
        seen_cmd, seen_state = [], []
        seq = iter(range(10**6))
        for _ in range(40):  # 2 s of poses at 20 Hz
            pub.put(wire.encode(wire.Pose(wire.Header(1, 7, next(seq), time.time()),
                                          0.4, 0.5, 0.0, 0.0, 0.0, 0.1, 0.0)))
            seen_cmd += [wire.decode(p, "cmd", 1) for _, p, _ in cmds.take()]
            seen_state += [wire.decode(p, "state", 1) for _, p, _ in states.take()]
            time.sleep(0.05)
        moving = [c for c in seen_cmd if abs(c.v) + abs(c.omega) > 0]
        assert moving, "no nonzero command while poses arrived"
        assert seen_state and seen_state[-1].point == pytest.approx((0.5, 0.5))
        # Every step starts at (k + phase) / hz of the fleet's time axis; the stamp follows
        # within the step's own time (a few ms of the 50 ms period).
        late = [((c.header.t - start) * hz - phase) % 1.0 for c in moving]
        assert sorted(late)[len(late) // 2] < 0.1, late
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(20) == 0
        assert _wait(lambda: not live.is_alive(token), 5)
        last = [wire.decode(p, "cmd", 1) for _, p, _ in cmds.take()]
        assert last and (last[-1].v, last[-1].omega) == (0.0, 0.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        drive.close()
    assert _gone(proc.pid)


def _short_faults_scenario(tmp_path: Path) -> Path:
    data = tomllib.loads(resolve_scenario("faults-4").read_text())
    text = resolve_scenario("faults-4").read_text()
    text = text.replace("duration_s = 30.0", "duration_s = 14.0")
    body = text.split("[[faults]]")[0]
    body += """
[[faults]]
kind = "freeze"
at_s = 3.0
robot = 2
duration_s = 2.0

[[faults]]
kind = "restart"
at_s = 5.0
robot = 3
duration_s = 1.0

[[faults]]
kind = "kill"
at_s = 9.0
robot = 4
"""
    assert data["name"] == "faults-4"
    path = tmp_path / "faults-short.toml"
    path.write_text(body)
    return path


def test_fleet_survives_freeze_restart_and_kill(tmp_path):
    path = _short_faults_scenario(tmp_path)
    sc = load_scenario(path)
    runtimes = {}

    def progress(t, total, view):  # each child's Zenoh runtime, read once while it runs
        for c in fleet.children:
            if c.log_path.stem not in runtimes and c.popen.poll() is None:
                env = Path(f"/proc/{c.popen.pid}/environ").read_bytes().split(b"\0")
                runtimes[c.log_path.stem] = [e for e in env if e.startswith(b"ZENOH_RUNTIME=")]

    fleet = Fleet(sc, str(path), tmp_path / "out", lease_ms=1000, mcap=False,
                  progress=progress)
    summary = fleet.run()
    from simworld.fleet.launcher import CHILD_ZENOH_RUNTIME
    want = os.environ.get("ZENOH_RUNTIME", CHILD_ZENOH_RUNTIME)  # a caller's own one wins
    assert runtimes and all(v == [b"ZENOH_RUNTIME=" + want.encode()]
                            for v in runtimes.values()), runtimes
    pids = [c.popen.pid for c in fleet.children]
    assert len(pids) == 1 + 4 + 1  # world, four agents, robot 3 restarted once
    assert all(_gone(p) for p in pids), "a process was left behind"
    f = summary["fleet"]
    assert f["crashes"] == 0, f["unexpected_exits"]
    assert summary["sim_time_s"] == pytest.approx(14.0, abs=0.2)
    assert f["messages_dropped_by_impairment"] > 0  # 5% gossip loss
    # Nothing malformed was sent; the only rejections allowed are replays, which the emulated
    # jitter produces by reordering (an older state arriving after a newer one is dropped).
    reasons = {k for a in f["agents"].values() for k, v in a.items()
               if k.startswith("rej_") and v} | {k for k, v in f["world"]["rejected"].items() if v}
    assert reasons <= {"rej_replay", "replay"}, (reasons, f["agents"], f["world"]["rejected"])
    # Before scenario time 0 the world held the robots and published their poses, and the
    # agents told each other where they start (robot 3's second process began late).
    assert f["agents"]["1"]["before_start"] > 0 and f["agents"]["2"]["before_start"] > 0
    assert f["gossip_latency_ms"]["p50"] is not None
    assert f["gossip_latency_ms"]["p50"] >= 5.0  # the emulated 5-15 ms latency is applied
    out = {o["kind"]: o for o in f["fault_outcomes"]}
    # Freeze: the peers drop robot 2 after its 1 s lease, and take it back after SIGCONT.
    assert out["freeze"]["detect_s"] is not None and out["freeze"]["detect_s"] <= 2.0
    assert out["freeze"]["rejoin_s"] is not None and out["freeze"]["rejoin_s"] <= 2.0
    # Restart: a new epoch is accepted (sequence numbers start again) and robot 3 rejoins.
    # (rejoin_s includes the new process's start-up, a few seconds of imports and warm-up.)
    assert out["restart"]["rejoin_s"] is not None and out["restart"]["rejoin_s"] <= 8.0
    # Kill: liveliness goes at once, the survivors' cells cover the area.
    assert out["kill"]["detect_s"] is not None and out["kill"]["detect_s"] <= 1.5
    assert out["kill"]["absorbed_s"] is not None and out["kill"]["absorbed_s"] <= 2.0
    assert f["world"]["moved_after_watchdog"] == 0
    for name in ("summary.json", "timeseries.npz", "fig4_position_error.png", "logs/world.log"):
        assert (tmp_path / "out" / name).is_file()
