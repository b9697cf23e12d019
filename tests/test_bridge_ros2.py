"""The ROS 2 backend against a real rclpy node standing in for kobuki_ros (``FakeBase``: Twist
on ``commands/velocity`` in, Odometry on ``odom`` out), in process and as a ``swarm-bridge ros2``
process over Zenoh.

DDS discovery is kept on this machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST: Fast DDS then
sends to 127.0.0.1 only), in a domain of its own, and every test uses its own namespace.
"""

import math
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from loopback_agent import LoopbackAgent

from bridge.ros2 import rclpy_available

OK, WHY = rclpy_available()
pytestmark = pytest.mark.skipif(not OK, reason=WHY)

LIMIT = 0.1
DOMAIN = 1 + os.getpid() % 100
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(DOMAIN))


from procs import twist_moving as _moving  # noqa: E402
from procs import twist_stopped as _stopped  # noqa: E402
from procs import wait_for as _wait  # noqa: E402


def Agent(link, v=0.2, omega=0.4, period=0.05):
    """The stand-in agent of these tests (tests/loopback_agent.py)."""
    return LoopbackAgent(link, v, omega, period)


@pytest.fixture
def rig(request):
    from bridge.config import Ros2Config
    from bridge.link import LoopbackLink
    from bridge.ros2.backend import Ros2Backend
    from bridge.ros2.fake_base import FakeBase

    ns = f"r{os.getpid()}_{request.node.name[-12:].strip('_[]')}".replace("-", "_")
    base = FakeBase(ns, odom_origin=(5.0, -3.0, 1.0), domain_id=DOMAIN).start()
    link = LoopbackLink()
    cfg = Ros2Config(namespace=ns, odom_timeout_s=0.2)
    cfg.core.initial_pose = (0.4, 0.5, 0.0)
    backend = Ros2Backend(link, cfg, domain_id=DOMAIN)
    backend.start()
    agent = Agent(link)
    yield base, link, backend, agent
    agent.close()
    backend.stop()
    base.stop()


def _frame(base_truth, origin=(5.0, -3.0, 1.0), start=(0.4, 0.5, 0.0)):
    """The fake base's odometry pose in the bridge frame (start pose = the first sample; the
    base starts at its origin, so a sample taken right after is at the origin)."""
    x, y, th = base_truth
    ox, oy, oth = origin
    dx, dy = x - ox, y - oy
    c, s = math.cos(-oth), math.sin(-oth)
    rx, ry = c * dx - s * dy, s * dx + c * dy
    return start[0] + rx, start[1] + ry, math.remainder(start[2] + th - oth, 2 * math.pi)


def test_drives_publishes_the_pose_in_the_bridge_frame_and_resends(rig):
    base, link, backend, agent = rig
    c = base.wait_command(_moving, 10.0)
    assert c is not None, "the fake base never got a moving twist"
    assert c[1:] == (0.2, 0.4)
    time.sleep(1.0)
    sends = base.commands(c[0])
    assert len(sends) >= 15  # every agent command, and the current twist at least at 20 Hz
    gaps = [b[0] - a[0] for a, b in zip(sends, sends[1:])]
    assert max(gaps) < 0.1
    pose = link.latest_pose()
    x, y, th = _frame(base.truth())
    assert math.hypot(pose.x - x, pose.y - y) < 0.01  # one 20 ms odometry period at 0.2 m/s
    assert abs(math.remainder(pose.theta - th, 2 * math.pi)) < 0.02
    assert pose.v == 0.2 and pose.omega == 0.4
    assert pose.radius > 0.05 and pose.radius == pytest.approx(
        0.05 + 0.02 * backend.core.odometry.distance)
    # a fix re-anchors the pose and resets the radius
    link.give_fix(1.0, 1.0, 0.0, 0.01)
    assert _wait(lambda: link.latest_pose().radius < 0.052 and abs(link.latest_pose().x - 1.0)
                 < 0.02, 1.0)


def test_command_timeout_stops_within_limit(rig):
    base, link, backend, agent = rig
    assert base.wait_command(_moving, 10.0)
    agent.on.clear()
    time.sleep(0.06)
    deadline = link.latest_command().received + backend.config.core.command_timeout_s
    c = base.wait_command(_stopped, 2.0, since=deadline - 0.2)
    assert c is not None and 0 <= c[0] - deadline <= LIMIT, c and c[0] - deadline
    agent.on.set()
    assert base.wait_command(_moving, 2.0, since=c[0])


def test_liveliness_loss_and_odometry_stall_stop_within_limit(rig):
    base, link, backend, agent = rig
    assert base.wait_command(_moving, 10.0)
    t0 = time.monotonic()
    link.set_alive(False)
    c = base.wait_command(_stopped, 1.0, since=t0)
    assert c is not None and c[0] - t0 <= LIMIT
    link.set_alive(True)
    t1 = time.monotonic()
    assert base.wait_command(_moving, 2.0, since=t1)
    assert all(_stopped(v, w) for t, v, w in base.commands(c[0]) if t < t1)
    # the driver hangs: no odometry for odom_timeout_s (0.2 s) is a stall
    t2 = time.monotonic()
    base.pause(0.6)
    assert link.wait_event("stall", 2.0, after=t2) is not None
    fired = link.wait_event("stall", 0.0, after=t2)[0]
    c = base.wait_command(_stopped, 1.0, since=t2)
    assert c is not None and c[0] - fired <= LIMIT
    assert base.wait_command(_moving, 3.0, since=c[0]), "no drive after the odometry came back"


def test_a_failing_control_loop_stops_the_robot_and_restarts(rig):
    """The control thread is the only sender of the twist: when its loop raises, a zero Twist
    goes out at once, the failure is counted and published, and the loop runs again (driving
    again on a fresh command)."""
    from bridge.backend import CONTROL_RESTART_S

    base, link, backend, agent = rig
    assert base.wait_command(_moving, 10.0)
    real, armed = backend._poll_link, threading.Event()

    def poll():
        if armed.is_set():
            armed.clear()
            raise RuntimeError("injected control failure")
        return real()

    backend._poll_link = poll
    t0 = time.monotonic()
    armed.set()
    c = base.wait_command(_stopped, 1.0, since=t0)
    assert c is not None and c[0] - t0 <= LIMIT, c and c[0] - t0
    assert backend.stats.control_failures == 1
    ev = link.wait_event("control_failure", 1.0, after=t0)
    assert ev is not None and "injected control failure" in ev[2]
    m = base.wait_command(_moving, 2.0, since=c[0])
    assert m is not None, "no drive after the control loop was restarted"
    assert m[0] - c[0] >= CONTROL_RESTART_S - 0.01
    assert all(_stopped(v, w) for t, v, w in base.commands(c[0]) if t < m[0])
    assert backend._control_thread.is_alive() and backend.failure is None
    assert backend.status_values()["backend_control_failures"] == 1


@pytest.mark.parametrize("how", ["keeps_raising", "thread_dies"])
def test_a_control_loop_that_cannot_run_ends_the_bridge_with_exit_code_3(request, how):
    """Repeated failures (CONTROL_MAX_FAILURES in the window) or a control thread that is gone
    end ``run`` with CONTROL_FAILED_EXIT, and the robot is never driven."""
    from bridge.backend import CONTROL_FAILED_EXIT, CONTROL_MAX_FAILURES
    from bridge.config import Ros2Config
    from bridge.link import LoopbackLink
    from bridge.ros2.backend import Ros2Backend
    from bridge.ros2.fake_base import FakeBase

    ns = f"r{os.getpid()}_{how}"
    with FakeBase(ns, domain_id=DOMAIN) as base:
        link = LoopbackLink()
        backend = Ros2Backend(link, Ros2Config(namespace=ns), domain_id=DOMAIN)
        if how == "keeps_raising":
            def poll():
                raise RuntimeError("injected control failure")
            backend._poll_link = poll
        else:
            backend._control_loop = lambda: None  # the loop ends at once: a dead thread
        agent = Agent(link)
        result = {}
        t = threading.Thread(target=lambda: result.update(code=backend.run(threading.Event())))
        t.start()
        t.join(20.0)
        agent.close()
        assert not t.is_alive(), "run() did not end"
        assert result["code"] == CONTROL_FAILED_EXIT
        assert backend.failure is not None
        if how == "keeps_raising":
            assert backend.stats.control_failures == CONTROL_MAX_FAILURES
        else:
            assert "died" in backend.failure and backend.stats.control_failures == 1
        assert backend.last_sent == (0.0, 0.0)
        time.sleep(0.2)  # whatever reached the base (discovery may not have finished) is a stop
        assert all(_stopped(v, w) for _, v, w in base.commands())


def test_bridge_ros2_process_over_zenoh(tmp_path):
    """``swarm-bridge ros2`` as a process: a Zenoh peer plays the agent, the FakeBase the robot."""
    from bridge.ros2.fake_base import FakeBase
    from swarm import keys, wire
    from swarm.transport import Bus, Inbox, Liveliness, ZenohSettings, endpoints, free_ports

    fleet, ns = "r2", f"p{os.getpid()}"
    bport, aport = free_ports(2)
    cfg = tmp_path / "bridge.toml"
    cfg.write_text(f'fleet = "{fleet}"\nrobot = 2\n[zenoh]\nlisten = ["tcp/127.0.0.1:{bport}"]\n'
                   f'lease_ms = 1000\n[ros2]\nnamespace = "{ns}"\ncommand_timeout_s = 0.3\n'
                   'initial_pose = [1.0, 1.0, 0.0]\n')
    agent = Bus.open(ZenohSettings(listen=tuple(endpoints([aport])),
                                   connect=tuple(endpoints([bport])), lease_ms=1000))
    poses, live = Inbox(), Liveliness()
    agent.subscribe(keys.topic(fleet, 2, "pose"), poses)
    agent.watch(keys.alive(fleet, 2, "drive"), live)
    proc = None
    with FakeBase(ns, domain_id=DOMAIN) as base:
        try:
            env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN))
            proc = subprocess.Popen([sys.executable, "-m", "bridge.cli", "ros2", "--robot", "2",
                                     "--config", str(cfg)], env=env, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.PIPE, text=True)
            assert _wait(lambda: live.is_alive(keys.alive(fleet, 2, "drive")), 30), \
                proc.poll() is not None and proc.stderr.read()
            agent.token(keys.alive(fleet, 2, "agent"))
            pub = agent.publisher(keys.topic(fleet, 2, "cmd"))
            got = []
            for seq in range(200):
                pub.put(wire.encode(wire.Cmd(wire.Header(2, 1, seq, time.time()), 0.3, 0.0)))
                got += [wire.decode(p, "pose", 2) for _, p, _ in poses.take()]
                if base.wait_command(_moving, 0.05) and len(got) > 10:
                    break
            assert base.wait_command(_moving, 0.0), "no twist reached the fake base"
            time.sleep(0.3)
            got += [wire.decode(p, "pose", 2) for _, p, _ in poses.take()]
            assert got[-1].x > 1.0 and got[-1].y == pytest.approx(1.0, abs=1e-6)
            assert got[-1].v == pytest.approx(0.3)
            t_sig = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(10) == 0, proc.stderr.read()
            c = base.wait_command(_stopped, 1.0, since=t_sig)
            assert c is not None and c[0] - t_sig <= LIMIT
            assert base.commands(t_sig)[-1][1:] == (0.0, 0.0)
        finally:
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait(10)
            agent.close()
    assert proc.returncode == 0
