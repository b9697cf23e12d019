"""The ROS 2 backend's safety sensors (kobuki_ros's diagnostics) and position fixes (AMCL's
PoseWithCovarianceStamped, a motion-capture PoseStamped, a plain Zenoh publisher).

The readers (``bridge.ros2.safety``, ``bridge.ros2.fixes``) are checked on plain objects with
kobuki_ros's fields, so these parts run without rclpy; the end-to-end parts run real rclpy nodes
(``FakeBase`` publishes the diagnostics kobuki_ros publishes) and skip where rclpy is absent.
DDS stays on this machine, in a domain of its own, each test in its own namespace.
"""

import math
import os
import time
from types import SimpleNamespace as NS

import pytest

from bridge.core import SensorSides
from bridge.ros2 import rclpy_available
from bridge.ros2.fixes import FixReader, heading_of, xy_sigma_max
from bridge.ros2.safety import KobukiSafety, sides_of_status

OK, WHY = rclpy_available()
needs_ros = pytest.mark.skipif(not OK, reason=WHY)
DOMAIN = 1 + (os.getpid() + 37) % 100
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"


# -- the readers, on plain objects ---------------------------------------------------------------
def _status(task, level, values, node="kobuki_ros_node"):
    return NS(name=f"{node}: {task}", level=bytes([level]), message="", hardware_id="Kobuki",
              values=[NS(key=k, value=v) for k, v in values])


def test_kobuki_diagnostic_statuses_become_sides():
    assert sides_of_status("bumper", _status("Wall Sensor", 1, [
        ("Left", "NO"), ("Center", "YES"), ("Right", "NO")])) == SensorSides(centre=True)
    assert sides_of_status("cliff", _status("Cliff Sensor", 1, [
        ("Left", "Reading: 2300  Cliff: YES"), ("Center", "Reading: 40  Cliff: NO"),
        ("Right", "Reading: 41  Cliff: NO")])) == SensorSides(left=True)
    assert sides_of_status("wheel_drop", _status("Wheel Drop", 1, [
        ("Left", "NO"), ("Right", "YES")])) == SensorSides(right=True)
    # WARN with no side named (a bit kobuki_ros does not name): held as "other"
    held = sides_of_status("bumper", _status("Wall Sensor", 1, []))
    assert held.active and held.other
    assert not sides_of_status("bumper", _status("Wall Sensor", 0, [("Left", "NO")])).active


def test_kobuki_safety_filters_by_node_and_merges_events():
    s = KobukiSafety()
    arr = NS(status=[_status("Battery", 0, [("Percent", "90")]),
                     _status("Wall Sensor", 1, [("Left", "YES"), ("Center", "NO"),
                                                ("Right", "NO")], node="other_node")])
    assert not s.on_diagnostics(arr) and not s.sensors().bumper.active
    arr.status.append(_status("Wall Sensor", 1, [("Left", "YES")]))
    assert s.on_diagnostics(arr) and s.sensors().bumper == SensorSides(left=True)
    assert s.on_event("bumper", 2, 1) and s.sensors().bumper == SensorSides(left=True, right=True)
    assert s.on_event("bumper", 0, 0) and s.sensors().bumper == SensorSides(right=True)
    assert s.on_event("wheel_drop", 1, 1) and s.sensors().wheel_drop == SensorSides(right=True)
    assert not s.on_event("wheel_drop", 2, 1) and not s.on_event("cliff", 0, 7)
    assert s.bad_events == 2 and s.events == 3
    anyone = KobukiSafety("")
    assert anyone.on_diagnostics(NS(status=[_status("Wheel Drop", 1, [("Left", "YES")],
                                                    node="my_base")]))


def _pose_msg(x=1.0, y=2.0, yaw=0.5, var=(0.0004, 0.0, 0.0, 0.0009), frame="map", stamp=100.0,
              covariance=True):
    q = NS(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
    pose = NS(position=NS(x=x, y=y, z=0.0), orientation=q)
    cov = [0.0] * 36
    cov[0], cov[1], cov[6], cov[7] = var
    header = NS(frame_id=frame, stamp=NS(sec=int(stamp), nanosec=int(round((stamp % 1) * 1e9))))
    if covariance:
        return NS(header=header, pose=NS(pose=pose, covariance=cov))
    return NS(header=header, pose=pose)


def test_fix_radius_is_the_k_sigma_bound_of_the_covariance():
    r = FixReader(k_sigma=3.0, max_age_s=0.5)
    fix, why = r.read(_pose_msg(), now=100.1)
    assert why == "" and fix.x == 1.0 and fix.y == 2.0 and fix.theta == pytest.approx(0.5)
    assert fix.radius == pytest.approx(3 * 0.03)  # sigma_max = sqrt(0.0009)
    # a correlated block: the largest eigenvalue of [[a, b], [b, d]]
    assert xy_sigma_max([4.0, 1.0] + [0.0] * 4 + [1.0, 4.0] + [0.0] * 28) == pytest.approx(
        math.sqrt(5.0))
    # the robot moved during the fix's age: speed * age is added
    fix, _ = r.read(_pose_msg(), now=100.4, speed=0.5)
    assert fix.radius == pytest.approx(0.09 + 0.5 * 0.4)
    # a floor, the fix frame placed in the workspace
    r2 = FixReader(k_sigma=1.0, radius_floor=0.05, origin=(10.0, 0.0, math.pi / 2))
    fix, _ = r2.read(_pose_msg(), now=100.0)
    assert fix.radius == 0.05 and (fix.x, fix.y) == pytest.approx((8.0, 1.0))
    assert fix.theta == pytest.approx(0.5 + math.pi / 2)
    # PoseStamped (motion capture): the floor is the radius
    fix, _ = FixReader(with_covariance=False, radius_floor=0.01).read(
        _pose_msg(covariance=False), now=100.0)
    assert fix.radius == 0.01 and fix.x == 1.0


@pytest.mark.parametrize("msg, now, reason", [
    (_pose_msg(frame="odom"), 100.0, "frame"),
    (_pose_msg(), 101.0, "stale"),
    (_pose_msg(), 99.0, "future"),
    (_pose_msg(stamp=0.0), 100.0, "unstamped"),
    (_pose_msg(x=math.nan), 100.0, "malformed"),
    (_pose_msg(var=(-0.01, 0.0, 0.0, 0.01)), 100.0, "malformed"),
    (_pose_msg(var=(0.01, 0.5, 0.5, 0.01)), 100.0, "malformed"),   # not positive semi-definite
    (_pose_msg(var=(math.inf, 0.0, 0.0, 0.01)), 100.0, "malformed"),
])
def test_bad_fixes_are_rejected_with_their_reason(msg, now, reason):
    assert FixReader(max_age_s=0.5).read(msg, now) == (None, reason)


def test_zero_quaternion_is_malformed_and_any_length_gives_the_heading():
    assert math.isnan(heading_of(NS(x=0.0, y=0.0, z=0.0, w=0.0)))
    assert heading_of(NS(x=0.0, y=0.0, z=2 * math.sin(0.3), w=2 * math.cos(0.3))) == \
        pytest.approx(0.6)
    msg = _pose_msg()
    msg.pose.pose.orientation = NS(x=0.0, y=0.0, z=0.0, w=0.0)
    assert FixReader().read(msg, 100.0) == (None, "malformed")


# -- end to end, real rclpy nodes ----------------------------------------------------------------
from procs import twist_moving as _moving  # noqa: E402
from procs import twist_stopped as _stopped  # noqa: E402
from procs import wait_for as _wait  # noqa: E402


@pytest.fixture
def rig(request):
    """FakeBase (kobuki_ros's diagnostics on the namespace's own ``diagnostics`` topic), the
    backend reading them, a stand-in agent; fixes from ``amcl_pose`` in frame ``map``."""
    from loopback_agent import LoopbackAgent

    from bridge.config import Ros2Config
    from bridge.link import LoopbackLink
    from bridge.ros2.backend import Ros2Backend
    from bridge.ros2.fake_base import FakeBase

    params = getattr(request, "param", {})
    import re

    ns = f"s{os.getpid()}_" + re.sub(r"\W", "_", request.node.name[-20:])
    base = FakeBase(ns, domain_id=DOMAIN, diagnostics_topic="diagnostics").start()
    link = LoopbackLink()
    cfg = Ros2Config(namespace=ns, diagnostics_topic="diagnostics", fix_topic="amcl_pose",
                     fix_type=params.get("fix_type", "pose_with_covariance"),
                     fix_radius=params.get("fix_radius", 0.0))
    cfg.core.r0, cfg.core.drift_per_m = 0.01, 0.5
    for key, value in params.get("core", {}).items():
        setattr(cfg.core, key, value)
    backend = Ros2Backend(link, cfg, domain_id=DOMAIN)
    backend.start()
    agent = LoopbackAgent(link, 0.2, 0.0, 0.05)
    yield base, link, backend, agent, ns
    agent.close()
    backend.stop()
    base.stop()


SENSORS = [("bumper", 2, "active: centre"), ("cliff", 4, "active: left"),
           ("wheel_drop", 1, "active: right")]


@needs_ros
@pytest.mark.parametrize("sensor, bits, detail", SENSORS)
def test_a_safety_sensor_in_kobuki_diagnostics_stops_like_the_serial_backend(rig, sensor, bits,
                                                                             detail):
    """The bit in kobuki_ros's diagnostics: a stop within one diagnostics period (100 ms) and
    its delivery, the event with the side, a hold while it is active, then a fresh command."""
    base, link, backend, agent, _ = rig
    assert base.wait_command(_moving, 10.0), "the fake base never got a moving twist"
    assert _wait(lambda: backend.stats.diagnostics > 0, 5.0)
    t0 = time.monotonic()
    base.set_safety(sensor, bits)
    c = base.wait_command(_stopped, 1.0, since=t0)
    assert c is not None and c[0] - t0 <= 0.1 + 0.1, c and c[0] - t0  # period + delivery
    ev = link.wait_event(sensor, 1.0, after=t0)
    assert ev is not None and ev[2] == detail
    stop = link.wait_event("stop", 1.0, after=t0)
    assert stop is not None and sensor in stop[2]
    time.sleep(0.3)  # held: only stops while active, whatever the agent sends
    assert all(_stopped(v, w) for _, v, w in base.commands(c[0]))
    t1 = time.monotonic()
    base.set_safety(sensor, 0)
    assert link.wait_event(sensor, 1.0, after=t1)[2] == "released"
    m = base.wait_command(_moving, 2.0, since=t1)
    assert m is not None, "no drive after the release and a fresh command"
    assert backend.status_values()["backend_diagnostics"] > 0


@needs_ros
@pytest.mark.parametrize("rig", [{"core": {"stop_on_bumper": False}}], indirect=True)
def test_stop_on_bumper_false_reports_but_does_not_stop(rig):
    base, link, backend, agent, _ = rig
    assert base.wait_command(_moving, 10.0)
    t0 = time.monotonic()
    base.set_safety("bumper", 1)
    assert link.wait_event("bumper", 1.0, after=t0)[2] == "active: right"
    time.sleep(0.3)
    assert all(_moving(v, w) for _, v, w in base.commands(t0))


class _FixSource:
    """An rclpy node publishing localisation on ``<ns>/amcl_pose``, as AMCL or a motion-capture
    node would (PoseWithCovarianceStamped or PoseStamped, frame ``map``)."""

    def __init__(self, ns: str, covariance: bool) -> None:
        import rclpy
        import rclpy.context
        import rclpy.node
        from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
        from rclpy.signals import SignalHandlerOptions

        self.covariance = covariance
        self.Msg = PoseWithCovarianceStamped if covariance else PoseStamped
        self.ctx = rclpy.context.Context()
        rclpy.init(context=self.ctx, domain_id=DOMAIN,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.node.Node("amcl", context=self.ctx, namespace="/" + ns,
                                    start_parameter_services=False)
        self.pub = self.node.create_publisher(self.Msg, "amcl_pose", 10)

    def wait_matched(self, timeout=10.0):
        return _wait(lambda: self.pub.get_subscription_count() > 0, timeout)

    def send(self, x, y, yaw, sigma=0.01, age_s=0.0, frame="map", cov=None):
        msg = self.Msg()
        now = self.node.get_clock().now().nanoseconds * 1e-9 - age_s
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(now), int((now % 1) * 1e9)
        msg.header.frame_id = frame
        pose = msg.pose.pose if self.covariance else msg.pose
        pose.position.x, pose.position.y = x, y
        pose.orientation.z, pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
        if self.covariance:
            c = [0.0] * 36
            c[0] = c[7] = sigma * sigma
            c[35] = 0.01
            if cov is not None:
                c[:len(cov)] = cov
            msg.pose.covariance = c
        self.pub.publish(msg)

    def close(self):
        self.node.destroy_node()
        self.ctx.try_shutdown()


@needs_ros
def test_an_amcl_fix_shrinks_the_radius_and_bad_ones_are_rejected_and_counted(rig):
    base, link, backend, agent, ns = rig
    src = _FixSource(ns, covariance=True)
    try:
        assert base.wait_command(_moving, 10.0) and src.wait_matched()
        assert _wait(lambda: link.latest_pose() is not None
                     and link.latest_pose().radius > 0.06, 5.0), "the radius did not grow"
        grown = link.latest_pose().radius
        # rejected: stale, wrong frame, malformed covariance; the radius keeps growing
        src.send(3.0, 3.0, 0.0, age_s=2.0)
        src.send(3.0, 3.0, 0.0, frame="odom")
        src.send(3.0, 3.0, 0.0, cov=[0.01, 0.5, 0, 0, 0, 0, 0.5, 0.01])
        assert _wait(lambda: backend.stats.fix_rej_stale == 1 and backend.stats.fix_rej_frame == 1
                     and backend.stats.fix_rej_malformed == 1, 3.0), vars(backend.stats)
        assert backend.stats.ros_fixes == 0 and link.latest_pose().radius >= grown
        assert link.wait_event("rejected_fix", 0.5) is not None
        # a good fix (sigma 1 cm, k = 3): the pose moves there, the radius is about 3 cm
        t0 = time.monotonic()
        src.send(3.0, 3.0, 0.25, sigma=0.01)
        assert _wait(lambda: backend.stats.ros_fixes == 1, 3.0)
        assert _wait(lambda: link.latest_pose().stamp > t0 + 0.01, 2.0)
        p = link.latest_pose()
        assert p.radius < 0.05 < grown and p.radius >= 0.03
        assert math.hypot(p.x - 3.0, p.y - 3.0) < 0.05 and abs(p.theta - 0.25) < 0.05
        st = backend.status_values()
        assert st["backend_fix_rej_stale"] == 1 and st["core_fixes"] == 1
    finally:
        src.close()


@needs_ros
@pytest.mark.parametrize("rig", [{"fix_type": "pose", "fix_radius": 0.02}], indirect=True)
def test_a_motion_capture_pose_fix_takes_the_configured_radius(rig):
    base, link, backend, agent, ns = rig
    src = _FixSource(ns, covariance=False)
    try:
        assert base.wait_command(_moving, 10.0) and src.wait_matched()
        assert _wait(lambda: link.latest_pose().radius > 0.06, 5.0)
        src.send(-1.0, 2.0, 1.0)
        assert _wait(lambda: backend.stats.ros_fixes == 1, 3.0)
        time.sleep(0.1)
        p = link.latest_pose()
        assert 0.02 <= p.radius < 0.06 and math.hypot(p.x + 1.0, p.y - 2.0) < 0.05
    finally:
        src.close()


def test_a_plain_zenoh_fix_shrinks_the_radius_and_a_stale_one_is_counted():
    """A lab without ROS: a Zenoh peer publishes wire.Fix on swarm/F/N/fix; the bridge's link
    (here with the Kobuki backend's core over the emulated base) takes a fresh one, rejects one
    sent long ago (``stale_fix``) and counts it in drive_status."""
    from bridge.config import BridgeConfig
    from bridge.kobuki.backend import KobukiBackend
    from bridge.kobuki.emulator import KobukiEmulator
    from bridge.zenoh_link import ZenohLink
    from swarm import keys, wire
    from swarm.transport import Bus, Inbox, ZenohSettings, endpoints, free_ports

    fleet = "fx"
    bport, aport = free_ports(2)
    link = ZenohLink(fleet, 4, ZenohSettings(listen=tuple(endpoints([bport])), lease_ms=1000),
                     fix_max_age_s=0.5).open()
    peer = Bus.open(ZenohSettings(listen=tuple(endpoints([aport])),
                                  connect=tuple(endpoints([bport])), lease_ms=1000))
    emu = KobukiEmulator().start()
    cfg = BridgeConfig(device=emu.path)
    cfg.core.r0, cfg.core.drift_per_m = 0.01, 0.5
    backend = KobukiBackend(link, cfg)
    poses = Inbox()
    peer.subscribe(keys.topic(fleet, 4, "pose"), poses)
    try:
        backend.start()
        peer.token(keys.alive(fleet, 4, "agent"))
        cmd = peer.publisher(keys.topic(fleet, 4, "cmd"))
        fixes = peer.publisher(keys.topic(fleet, 4, "fix"))
        got = []
        end = time.monotonic() + 20.0
        seq = 0
        while time.monotonic() < end:  # drive until the radius has grown
            seq += 1
            cmd.put(wire.encode(wire.Cmd(wire.Header(4, 1, seq, time.time()), 0.3, 0.0)))
            got += [wire.decode(p, "pose", 4) for _, p, _ in poses.take()]
            if got and got[-1].radius > 0.08:
                break
            time.sleep(0.05)
        assert got and got[-1].radius > 0.08, "the radius did not grow"
        fixes.put(wire.encode(wire.Fix(wire.Header(4, 7, 1, time.time() - 5.0),
                                       2.0, 2.0, 0.0, 0.01)))
        assert _wait(lambda: link.rejections.counts.get("stale_fix") == 1, 3.0)
        fixes.put(wire.encode(wire.Fix(wire.Header(4, 7, 2, time.time()), 2.0, 2.0, 0.0, 0.01)))
        assert _wait(lambda: backend.core.stats.fixes == 1, 3.0)
        time.sleep(0.1)
        got = [wire.decode(p, "pose", 4) for _, p, _ in poses.take()]
        assert got and got[-1].radius < 0.05 and abs(got[-1].x - 2.0) < 0.1
        st = link.status_values()
        assert st["rej_stale_fix"] == 1 and st["link_fixes"] == 1
    finally:
        backend.stop()
        emu.stop()
        link.close()
        peer.close()


def test_the_ros2_table_reads_the_safety_and_fix_keys(tmp_path):
    from bridge.config import load_identity, load_ros2_config
    from swarm.validation import BridgeConfigError

    p = tmp_path / "bridge.toml"
    p.write_text('fleet = "lab"\nrobot = 2\nfix_max_age_s = 0.3\n[ros2]\n'
                 'diagnostics_topic = "diagnostics"\ndiagnostics_node = "base"\n'
                 'safety_events = false\nstop_on_cliff = false\nfix_topic = "mocap/pose"\n'
                 'fix_type = "pose"\nfix_frame = ""\nfix_k_sigma = 2.0\nfix_radius = 0.01\n'
                 'fix_max_age_s = 0.2\nfix_origin = [1.0, 2.0, 0.5]\n')
    c = load_ros2_config(p)
    assert (c.diagnostics_topic, c.diagnostics_node, c.safety_events) == ("diagnostics", "base",
                                                                          False)
    assert not c.core.stop_on_cliff and c.core.stop_on_bumper
    assert (c.fix_topic, c.fix_type, c.fix_frame, c.fix_k_sigma, c.fix_radius, c.fix_max_age_s,
            c.fix_origin) == ("mocap/pose", "pose", "", 2.0, 0.01, 0.2, (1.0, 2.0, 0.5))
    assert load_identity(p).fix_max_age_s == 0.3
    for bad, key in (('fix_type = "odom"', "fix_type"), ("fix_k_sigma = 0", "fix_k_sigma"),
                     ("fix_origin = [1.0]", "fix_origin"), ("fix_radius = -1.0", "fix_radius")):
        p.write_text(f"fleet = \"lab\"\n[ros2]\n{bad}\n")
        with pytest.raises(BridgeConfigError, match=key):
            load_ros2_config(p)


def test_the_jazzy_extra_mirrors_the_kilted_one():
    """Every ROS package of the ``ros2`` extra (Kilted) has its ``ros-jazzy-*`` counterpart in
    ``ros2-jazzy``, so the backend and the view import on either distribution."""
    import re
    import tomllib
    from pathlib import Path

    extras = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())[
        "project"]["optional-dependencies"]

    def names(reqs):
        return {re.match(r"[A-Za-z0-9_.-]+", r).group(0) for r in reqs}

    kilted, jazzy = names(extras["ros2"]), names(extras["ros2-jazzy"])
    assert all(n.startswith("ros-") and not n.startswith("ros-jazzy-") for n in kilted)
    assert {n.replace("ros-", "ros-jazzy-", 1) for n in kilted} == jazzy
    assert names(extras["test"]) >= kilted
