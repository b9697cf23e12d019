"""End to end: the real serial backend (pyserial) against the emulator over a real pty.

Every fault case checks that the base receives a stop within 100 ms of the moment the fault
should fire (command deadline, liveliness loss, sensor event, stall detection), and that driving
resumes after it clears; device loss checks the reconnect and that the first command after it is
a stop. Packet faults must not stop the robot nor spoil the odometry.
"""

import math
import os
import signal
import subprocess
import sys
import time

import pytest
from loopback_agent import LoopbackAgent as Agent

from bridge.config import BridgeConfig
from bridge.kobuki.backend import KobukiBackend
from bridge.kobuki.emulator import KobukiEmulator
from bridge.kobuki.faults import parse_faults
from bridge.link import LoopbackLink

LIMIT = 0.1  # s: robot stopped at most this long after the fault fires


@pytest.fixture
def rig(request):
    faults = parse_faults(getattr(request, "param", ""))
    emu = KobukiEmulator(faults=faults).start()
    link = LoopbackLink()
    backend = KobukiBackend(link, BridgeConfig(device=emu.path, reconnect_interval_s=0.05))
    backend.start()
    agent = Agent(link)
    yield emu, link, backend, agent
    agent.close()
    backend.stop()
    emu.stop()


def wait_driving(emu, since=-1e300, timeout=2.0):
    c = emu.wait_command(lambda c: c.id == 1 and c.fields["speed_mm_s"] != 0, timeout, since)
    assert c is not None, "the robot never drove"
    return c.t


def no_drive_between(emu, t0, t1):
    return all(s == 0 for t, s, _ in emu.base_controls(t0) if t <= t1)


def test_drives_resends_at_50_hz_and_odometry_matches_truth(rig):
    emu, link, backend, agent = rig
    t0 = wait_driving(emu)
    time.sleep(1.0)
    sends = [t for t, s, _ in emu.base_controls(t0) if s != 0]
    assert len(sends) >= 55                      # ~50 Hz re-sends plus the agent's 20 Hz
    pose = link.latest_pose()
    x, y, th = emu.truth()
    assert pose is not None and math.hypot(pose.x - x, pose.y - y) < 0.01
    assert pose.v == pytest.approx(0.2, abs=0.02) and pose.radius > 0.05
    assert backend.core.stats.feedback_problems == 0
    kinds = {k for _, k, _ in link.events}
    assert {"device_connected", "firmware", "device_info", "resume"} <= kinds
    assert any(c.id == 9 for c in emu.commands) and any(c.id == 14 for c in emu.commands)


def test_watchdog_stops_after_the_command_timeout(rig):
    emu, link, backend, agent = rig
    wait_driving(emu)
    agent.on.clear()
    time.sleep(0.06)
    deadline = link.latest_command().received + 0.5
    t_stop = emu.wait_stop(1.5, since=deadline - 0.45)
    assert t_stop is not None
    assert deadline - 0.005 <= t_stop <= deadline + LIMIT, t_stop - deadline
    agent.on.set()
    wait_driving(emu, since=t_stop)


def test_liveliness_loss_stops(rig):
    emu, link, backend, agent = rig
    wait_driving(emu)
    t_fault = time.monotonic()
    link.set_alive(False)
    t_stop = emu.wait_stop(1.0, since=t_fault)
    assert t_stop is not None and t_stop - t_fault <= LIMIT
    time.sleep(0.2)
    assert no_drive_between(emu, t_stop, time.monotonic())
    link.set_alive(True)
    wait_driving(emu, since=t_stop)


@pytest.mark.parametrize("fault", ["bumper", "cliff", "wheel_drop"])
def test_safety_sensors_stop_and_are_reported(rig, fault):
    emu, link, backend, agent = rig
    wait_driving(emu)
    t_fault = time.monotonic()
    emu.inject(fault, dur=0.3)
    t_stop = emu.wait_stop(1.0, since=t_fault)
    assert t_stop is not None and t_stop - t_fault <= LIMIT
    ev = link.wait_event(fault, 1.0, after=t_fault)
    assert ev is not None and ev[2].startswith("active")
    released = link.wait_event(fault, 1.0, after=ev[0])
    assert released is not None and released[2] == "released"
    assert no_drive_between(emu, t_stop, released[0])
    wait_driving(emu, since=released[0])


def test_stall_stops_within_limit_of_its_detection(rig):
    emu, link, backend, agent = rig
    wait_driving(emu)
    t_fault = time.monotonic()
    emu.inject("stall", dur=0.4)
    ev = link.wait_event("stall", 1.0, after=t_fault)
    assert ev is not None and ev[0] - t_fault <= 0.1 + 0.03
    t_stop = emu.wait_stop(1.0, since=t_fault)
    assert t_stop is not None and t_stop - ev[0] <= LIMIT
    alive = link.wait_event("device_alive", 1.0, after=ev[0])
    assert alive is not None
    assert no_drive_between(emu, t_stop, alive[0])
    wait_driving(emu, since=alive[0])
    assert backend.core.stats.missed_packets >= 15


def test_device_loss_is_reported_and_reconnected_with_a_stop_first(rig):
    emu, link, backend, agent = rig
    wait_driving(emu)
    before = link.latest_pose()
    t_fault = time.monotonic()
    emu.inject("loss", dur=0.5)
    ev = link.wait_event("serial_error", 1.0, after=t_fault)
    assert ev is not None and ev[0] - t_fault <= LIMIT
    up = link.wait_event("device_connected", 2.0, after=ev[0])
    assert up is not None
    first = emu.wait_command(lambda c: c.id == 1, 1.0, since=up[0] - 0.01)
    assert first is not None and first.fields["speed_mm_s"] == 0
    wait_driving(emu, since=first.t)
    time.sleep(0.2)
    after = link.latest_pose()
    assert after.stamp > up[0] and math.hypot(after.x - before.x, after.y - before.y) < 0.5
    assert backend.driver.stats.opens == 2


@pytest.mark.parametrize("rig", ["bad_checksum:every=0.1,truncate:every=0.13,aa55:every=0.07,"
                                 "unknown_id:every=0.05,garbage:every=0.11"], indirect=True)
def test_packet_faults_never_stop_the_robot_nor_spoil_odometry(rig):
    emu, link, backend, agent = rig
    t0 = wait_driving(emu)
    time.sleep(1.5)
    x, y, _ = emu.truth()
    pose = link.latest_pose()
    assert math.hypot(pose.x - x, pose.y - y) < 0.01
    st = backend.driver.finder.stats
    assert st.bad_checksum > 5 and backend.core.stats.unknown_ids > 10
    assert all(k != "stop" for t, k, _ in link.events if t > t0 + 0.05)
    assert backend.core.stats.packets > 50


@pytest.mark.parametrize("rig", ["wrap"], indirect=True)
def test_wraparound_counters_end_to_end(rig):
    emu, link, backend, agent = rig
    agent.v, agent.omega = 0.5, 1.0
    wait_driving(emu)
    time.sleep(1.2)
    link.set_alive(False)
    assert emu.wait_stop(1.0, since=time.monotonic()) is not None
    time.sleep(0.1)
    x, y, th = emu.truth()
    pose = link.latest_pose()
    assert math.hypot(pose.x - x, pose.y - y) < 0.002
    assert abs(math.remainder(pose.theta - th, 2 * math.pi)) < 0.002
    assert emu.model.timestamp_ms() < 5000 and emu.model.angle_cdeg() < 0


def test_sigterm_stops_the_robot_and_exits():
    with KobukiEmulator() as emu:
        script = (
            "import sys, threading\n"
            "from bridge.config import BridgeConfig\n"
            "from bridge.kobuki.backend import run_backend\n"
            "from bridge.link import LoopbackLink\n"
            "link = LoopbackLink()\n"
            "def agent():\n"
            "    import time\n"
            "    while True:\n"
            "        link.send_command(0.2, 0.0); time.sleep(0.05)\n"
            "threading.Thread(target=agent, daemon=True).start()\n"
            "sys.exit(run_backend(link, BridgeConfig(device=sys.argv[1])))\n")
        proc = subprocess.Popen([sys.executable, "-c", script, emu.path],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:
            wait_driving(emu, timeout=10.0)
            t_sig = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(5.0) == 0
            t_stop = emu.wait_stop(1.0, since=t_sig)
            assert t_stop is not None and t_stop - t_sig <= LIMIT
            assert emu.base_controls(t_sig)[-1][1] == 0
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()


def test_emulator_command_prints_its_device_and_kobuki_command_needs_a_fleet(tmp_path):
    dev = tmp_path / "kobuki"
    out = subprocess.run([sys.executable, "-c", "from bridge.cli import main; raise SystemExit("
                          f"main(['kobuki-emulator', '--link', {str(dev)!r}, '--duration', '0.3',"
                          " '--faults', 'wrap,bumper:at=0.1']))"],
                         capture_output=True, text=True, timeout=20)
    assert out.returncode == 0, out.stderr
    assert f"device {dev} -> /dev/pts/" in out.stdout and not os.path.exists(dev)
    out = subprocess.run([sys.executable, "-c", "from bridge.cli import main; raise SystemExit("
                          "main(['kobuki', '--robot', '2', '--device', '/nonexistent']))"],
                         capture_output=True, text=True, timeout=20)
    assert out.returncode == 2 and "fleet: missing" in out.stderr
