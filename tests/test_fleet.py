"""Real processes on loopback: one agent process against a test drive, and a whole fleet with
process faults and an impaired network (simworld fleet)."""

import os
import re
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
from swarm.config import DEFAULT_ESTIMATOR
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
    warm_caches(load_scenario("turtlebot-2"), DEFAULT_ESTIMATOR)  # what the agents run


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
                proc = Path(f"/proc/{c.popen.pid}")
                try:
                    if b"swarm.lifeline" not in (proc / "cmdline").read_bytes():
                        continue  # forked, not yet exec'ed: /proc shows the launcher's environ
                    env = (proc / "environ").read_bytes().split(b"\0")
                except OSError:
                    continue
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
    # The launcher added its part: the run is complete, every output whole.
    from simworld.outputs.report.files import PARTIAL_MARK, read_summary

    assert summary["complete"] is True and summary["missing"] == [] and not summary["cut_short"]
    assert read_summary(tmp_path / "out", require_complete=True)["fleet"]["processes"] == 6
    assert not list((tmp_path / "out").glob(f".*{PARTIAL_MARK}*"))


# -- killed runs (issue 18): children die with their launcher, outputs say what is missing ------

def _state(pid: int) -> str | None:
    """The process state letter of ``pid`` (R, S, T, Z...), None when it is gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return None


def _alive(pid: int) -> bool:
    return _state(pid) not in (None, "Z", "X")


def _children_of(pid: int) -> dict[int, list[str]]:
    """The live children of ``pid``: PID -> command line."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmd = (d / "cmdline").read_bytes().decode(errors="replace").split("\0")
        except (OSError, IndexError, ValueError):
            continue
        if ppid == pid and _alive(int(d.name)):
            out[int(d.name)] = cmd
    return out


def _deaths_after_kill(parent: subprocess.Popen, pids, limit_s: float) -> dict[int, float]:
    """SIGKILL ``parent``, then poll ``pids`` for ``limit_s``: PID -> seconds until it was gone
    (absent: still alive at the limit; the caller kills it)."""
    os.kill(parent.pid, signal.SIGKILL)
    t_kill = time.monotonic()
    parent.wait()
    died: dict[int, float] = {}
    while time.monotonic() - t_kill < limit_s and len(died) < len(pids):
        for p in pids:
            if p not in died and not _alive(p):
                died[p] = time.monotonic() - t_kill
        time.sleep(0.005)
    return died


def _end(parent: subprocess.Popen, kids) -> None:
    """SIGKILL whatever of ``kids`` (PIDs) and ``parent`` is still alive (a test's cleanup)."""
    for p in kids:
        if _alive(p):
            os.kill(p, signal.SIGKILL)
    if parent.poll() is None:
        parent.kill()
        parent.wait()


_SLEEPER = """
import signal, sys, time
from pathlib import Path
from swarm import lifeline
mark = Path(sys.argv[1])
if sys.argv[2:] == ["no-pdeathsig"]:  # as where prctl is missing: only the watchdog acts
    import ctypes
    ctypes.CDLL(None).prctl(1, 0, 0, 0, 0)
def on_term(signum, frame):
    mark.write_text(f"term orphan={lifeline.parent_gone()}")
    sys.exit(0)
signal.signal(signal.SIGTERM, on_term)
mark.write_text("ready")
time.sleep(60)
"""

_PARENT = """
import os, subprocess, sys, threading, time
from swarm import lifeline
role, mark, extra = sys.argv[1], sys.argv[2], sys.argv[3:]
env = dict(os.environ, **lifeline.parent_env())
for _ in range(4):  # a multi-threaded parent, like the launcher (its threads die one by one)
    threading.Thread(target=time.sleep, args=(60,), daemon=True).start()
p = subprocess.Popen(lifeline.child_argv(role, "sleeper", [mark, *extra]), env=env)
print(p.pid, flush=True)
time.sleep(60)
"""


@pytest.mark.parametrize("role, frozen, kernel", [
    ("world", False, True), ("agent", False, True), ("agent", True, True),
    ("world", False, False), ("agent", False, False)])
def test_a_lifeline_child_dies_with_its_sigkilled_parent(tmp_path, role, frozen, kernel):
    """The world's way (SIGHUP, noted, turned into SIGTERM: its handler runs and knows it is an
    orphan) and the others' (SIGKILL, which also ends a SIGSTOPped agent); with the kernel's
    parent-death signal, and without it (the watchdog's signal to the main thread alone)."""
    (tmp_path / "sleeper.py").write_text(_SLEEPER)
    mark = tmp_path / "mark"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path), os.environ.get(
        "PYTHONPATH", str(Path(__file__).resolve().parents[1]))]))
    extra = [] if kernel else ["no-pdeathsig"]
    parent = subprocess.Popen([sys.executable, "-c", _PARENT, role, str(mark), *extra], env=env,
                              stdout=subprocess.PIPE, text=True)
    child = int(parent.stdout.readline())
    try:
        assert _wait(lambda: mark.exists() and mark.read_text() == "ready", 30)
        if frozen:
            os.kill(child, signal.SIGSTOP)
            assert _wait(lambda: _state(child) == "T", 5)
        died = _deaths_after_kill(parent, [child], 3.0)
        assert child in died, f"the {role} child outlived its parent by 3 s"
        assert died[child] < 1.0
        if role == "world":
            assert mark.read_text() == "term orphan=True"
    finally:
        if _alive(child):
            os.kill(child, signal.SIGKILL)
        if parent.poll() is None:
            parent.kill()


def test_a_lifeline_child_whose_launcher_is_already_gone_ends_at_once(tmp_path):
    (tmp_path / "sleeper.py").write_text(_SLEEPER)
    from swarm import lifeline

    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path), os.environ.get(
        "PYTHONPATH", str(Path(__file__).resolve().parents[1]))]))
    env[lifeline.PARENT_ENV] = "1" if os.getpid() != 1 else "2"  # not our parent: gone
    p = subprocess.run(lifeline.child_argv("agent", "sleeper", [str(tmp_path / "mark")]),
                       env=env, timeout=30)
    assert p.returncode == -signal.SIGKILL


def test_every_child_of_a_fleet_comes_from_one_thread(tmp_path):
    """The parent-death signal follows the forking thread: a second thread may not spawn."""
    import threading

    from simworld.fleet.launcher import FleetError

    fleet = Fleet(load_scenario("turtlebot-2"), "turtlebot-2", tmp_path)
    first = fleet._spawn("injector", None, ["timeit", "-n", "1", "pass"])
    errors = []

    def other():
        try:
            fleet._spawn("injector", None, ["timeit", "-n", "1", "pass"])
        except FleetError as exc:
            errors.append(str(exc))

    t = threading.Thread(target=other)
    t.start()
    t.join()
    assert first.popen.wait(60) == 0
    assert len(errors) == 1 and "thread" in errors[0]
    assert len(fleet.children) == 1


def _hostile_faults_scenario(tmp_path: Path) -> Path:
    """faults-4 for 60 s, with from 1 s on: robot 2 frozen, an impostor of robot 3 and a NaN
    injector, so that every role is running when the launcher is killed."""
    text = resolve_scenario("faults-4").read_text().replace("duration_s = 30.0",
                                                           "duration_s = 60.0")
    body = text.split("[[faults]]")[0] + """
[[faults]]
kind = "freeze"
at_s = 1.0
robot = 2
duration_s = 50.0

[[faults]]
kind = "duplicate_id"
at_s = 1.0
robot = 3
duration_s = 50.0

[[faults]]
kind = "nan_state"
at_s = 1.0
robot = 1
duration_s = 50.0
rate = 20.0
"""
    path = tmp_path / "faults-killed.toml"
    path.write_text(body)
    return path


def test_a_sigkilled_launcher_leaves_no_process_alive_after_3_s(tmp_path):
    """``simworld fleet`` with a world, four agents (one frozen), an impostor, an injector and
    the live viewer; SIGKILL the launcher while it runs. Within 3 s every child must be gone,
    and the world must have left a summary that says the run was cut short, with loadable
    data and no partial file."""
    import numpy as np

    from simworld.outputs.report.files import PARTIAL_MARK, IncompleteRunError, read_summary

    path = _hostile_faults_scenario(tmp_path)
    out = tmp_path / "out"
    view_port = free_ports(1)[0]
    launcher = subprocess.Popen(
        [sys.executable, "-m", "simworld.cli", "fleet", str(path), "--out", str(out),
         "--quiet", "--no-mcap", "--view", str(view_port)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    kids: dict[int, list[str]] = {}
    try:
        start = out / "start_time"
        assert _wait(lambda: start.exists() and start.read_text().strip(), 400), \
            launcher.poll() is not None and launcher.stderr.read()
        t0 = float(start.read_text())
        # Scenario time 3 s: the faults of 1 s are on (the frozen agent is stopped).
        time.sleep(max(0.0, t0 + 3.0 - time.time()))
        assert _wait(lambda: len(_children_of(launcher.pid)) == 8, 30), _children_of(launcher.pid)
        kids = _children_of(launcher.pid)
        roles = sorted(cmd[3] for cmd in kids.values())  # python -m swarm.lifeline ROLE
        assert roles == ["agent"] * 4 + ["impostor", "injector", "viewer", "world"], roles
        assert sum(_state(p) == "T" for p in kids) == 1  # robot 2's agent, frozen
        died = _deaths_after_kill(launcher, list(kids), 3.0)
        left = {p: kids[p] for p in kids if p not in died}
        print("seconds until each child was gone:",
              {kids[p][3] + ("" if kids[p][3] != "agent" else f"-{kids[p][kids[p].index('--id') + 1]}"):
               round(s, 3) for p, s in died.items()})
        assert not left, f"still alive 3 s after the launcher's SIGKILL: {left}"
    finally:
        _end(launcher, kids)
    assert not list(out.glob(f".*{PARTIAL_MARK}*"))
    summary = read_summary(out)
    assert summary["complete"] is False and "launcher died" in summary["cut_short"]
    assert "figures" in summary["missing"]
    with pytest.raises(IncompleteRunError, match="cut short: the launcher died"):
        read_summary(out, require_complete=True)
    with np.load(out / "timeseries.npz") as z:
        assert z["t"][-1] == pytest.approx(summary["sim_time_s"])
    assert np.load(out / "state_age.npy").shape == (summary["n_steps"] + 1, 4)
    p = subprocess.run([sys.executable, "-m", "simworld.cli", "summary", str(out)],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 1 and "the run was cut short: the launcher died" in p.stderr, p.stderr


@pytest.mark.parametrize("case", ["complete", "stopped_early", "launcher_died"])
def test_the_world_says_in_its_summary_whether_the_run_is_complete(tmp_path, monkeypatch, case):
    """In process: the world's recorder with 2 s of rows, written as at its stop. A stop before
    ``duration_s`` is cut short; after the launcher's death only the data is written."""
    import threading

    import numpy as np

    from simworld.outputs.report.files import FIGURES, IncompleteRunError, read_summary
    from simworld.process.server import ServeOptions, WorldServer
    from swarm import lifeline
    from swarm.lifeline import LAUNCHER_SECTION
    from swarm.runtime import ScenarioClock

    sc = load_scenario("turtlebot-2")
    duration = 2.0 if case == "complete" else 5.0
    world = WorldServer(sc, ServeOptions(fleet="w", zenoh=ZenohSettings(), duration_s=duration,
                                         mcap=False))
    n = len(sc.ids())
    for k in range(int(round(2.0 / sc.dt)) + 1):
        world.recorder.sample(k * sc.dt, sc.poses(), np.zeros((n, 2)))
    world.clock = ScenarioClock.started(time.time() - 2.0, 1.0)  # stopped at 2 s
    if case == "launcher_died":
        monkeypatch.setenv(lifeline.PARENT_ENV, str(os.getppid()))
        orphaned = threading.Event()
        orphaned.set()
        monkeypatch.setattr(lifeline, "_orphaned", orphaned)
    summary = world.write_outputs(tmp_path)
    on_disk = read_summary(tmp_path)
    assert on_disk["complete"] is summary["complete"] is (case == "complete")
    with np.load(tmp_path / "timeseries.npz") as z:
        assert len(z["t"]) == len(np.load(tmp_path / "state_age.npy")) == round(2.0 / sc.dt) + 1
    drawn = all((tmp_path / name).is_file() for name in FIGURES)
    if case == "complete":
        assert drawn and on_disk["cut_short"] is None and on_disk["missing"] == []
        return
    with pytest.raises(IncompleteRunError) as err:
        read_summary(tmp_path, require_complete=True)
    if case == "stopped_early":
        assert drawn and re.fullmatch(r"stopped at scenario time 2\.\d\d s of 5 s",
                                      on_disk["cut_short"]), on_disk["cut_short"]
        assert on_disk["cut_short"] in str(err.value)
    else:
        assert not any((tmp_path / name).exists() for name in FIGURES)
        assert re.fullmatch(r"the launcher died; the world stopped at scenario time 2\.\d\d s "
                            r"of 5 s", on_disk["cut_short"]), on_disk["cut_short"]
        assert on_disk["missing"] == ["figures", LAUNCHER_SECTION]
        assert "not written: figures, the launcher's statistics" in str(err.value)


def test_a_sigkilled_bridge_fleet_leaves_no_process_alive_after_3_s(tmp_path):
    """``swarm-bridge fleet turtlebot-2`` (two bridges on emulated Kobukis, two agents) starts its
    children through the lifeline: SIGKILL it, and within 3 s they are gone."""
    parent = subprocess.Popen([sys.executable, "-m", "bridge.cli", "fleet", "turtlebot-2",
                               "--out", str(tmp_path / "fleet"), "--fleet", f"k{os.getpid()}"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    kids: dict[int, list[str]] = {}
    try:
        assert _wait(lambda: len(_children_of(parent.pid)) == 4, 60), _children_of(parent.pid)
        kids = _children_of(parent.pid)
        assert sorted(cmd[3] for cmd in kids.values()) == ["agent", "agent", "bridge", "bridge"]
        died = _deaths_after_kill(parent, list(kids), 3.0)
        assert not [p for p in kids if p not in died], kids
    finally:
        _end(parent, kids)


# -- rooms (issue 16, item 6): obstacles in a fleet run --------------------------------------

def _door_4(tmp_path: Path) -> Path:
    """door-4: two 3 m x 3 m rooms joined by a 1 m door (a wall at x = 3 m, 10 cm thick, the
    door at y in [1, 2]); four robots start in the left room. two-room-10's parameters, 6 s."""
    import tomli_w

    data = tomllib.loads(resolve_scenario("two-room-10").read_text())
    data.update(name="door-4", description="two 3 m rooms, a 1 m door", duration_s=6.0, seed=4)
    data["robots"] = [{"id": i + 1, "pose": [x, y, th], "gain": [1.0, 1.0], "radius": 0.1}
                      for i, (x, y, th) in enumerate([(0.6, 0.6, 0.0), (1.4, 0.6, 1.0),
                                                      (0.6, 1.4, 2.0), (1.4, 1.4, -1.0)])]
    data["workspace"] = {
        "polygon": [[0.0, 0.0], [6.0, 0.0], [6.0, 3.0], [0.0, 3.0]],
        "obstacles": [{"polygon": [[2.95, 0.0], [3.05, 0.0], [3.05, 1.0], [2.95, 1.0]]},
                      {"polygon": [[2.95, 2.0], [3.05, 2.0], [3.05, 3.0], [2.95, 3.0]]}]}
    path = tmp_path / "door-4.toml"
    path.write_text(tomli_w.dumps(data))
    return path


@pytest.mark.slow  # 45-61 s; tests/test_rooms.py checks the same rules in lockstep
def test_a_fleet_in_a_room_keeps_every_body_out_of_the_obstacles(tmp_path, warm_kernels):
    """Four agent processes and the world in two rooms joined by a door, 6 s: the agents read
    the obstacles from the scenario, compute geodesic cells (one reaches the right room: at
    3.42 m by 5 s on an idle machine, 2.65-2.83 m at load 15-30, hence 6 s), no
    robot centre enters the obstacles grown by the body radius, no honest state is rejected
    (a geodesic target may lie outside S), and the outputs draw the obstacles."""
    import numpy as np
    from mcap.reader import make_reader

    from swarm.mission.build import workspace_of

    path = _door_4(tmp_path)
    sc = load_scenario(path)
    fleet = Fleet(sc, str(path), tmp_path / "out", lease_ms=1000, mcap=True)
    t0 = time.monotonic()
    summary = fleet.run()
    wall = time.monotonic() - t0
    pids = [c.popen.pid for c in fleet.children]
    assert all(_gone(p) for p in pids), "a process was left behind"
    f = summary["fleet"]
    assert f["crashes"] == 0, f["unexpected_exits"]
    reasons = {k for a in f["agents"].values() for k, v in a.items()
               if k.startswith("rej_") and v} | {k for k, v in f["world"]["rejected"].items() if v}
    assert reasons <= {"rej_replay", "replay"}, (reasons, f["agents"], f["world"]["rejected"])
    safety = summary["safety"]
    assert safety["cells"] == "geodesic" and safety["contacts"] == 0
    assert safety["min_obstacle_clearance_m"] > 0.0
    ws = workspace_of(sc)
    z = np.load(tmp_path / "out" / "timeseries.npz")
    centres = z["poses"][..., :2].reshape(-1, 2)
    assert len(centres) >= 5 * 20 * 4
    # the exact clearance (not the mitred free space): no centre within r_robot of an obstacle
    assert float(np.min(ws.clearance(centres))) >= sc.params.r_robot
    assert z["poses"][-1, :, 0].max() > 3.05  # a robot went through the door (after 3 s)
    with open(tmp_path / "out" / "run.mcap", "rb") as fh:
        scene = [m.data for _, _, m in make_reader(fh).iter_messages(topics=["/workspace"])]
    assert len(scene) == 1 and b"obstacles" in scene[0]
    assert (tmp_path / "out" / "fig16_final_cells.png").is_file()
    print(f"door-4 fleet: {wall:.1f} s wall, min clearance {safety['min_obstacle_clearance_m']:.3f} m")
