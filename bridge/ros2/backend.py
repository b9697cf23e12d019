"""The ROS 2 backend: joins a DriveLink, the DriveCore and an rclpy node.

The node (``swarm_bridge`` in the configured namespace) publishes geometry_msgs/Twist on the
command topic (default ``commands/velocity``, kobuki_ros's name; reliable, keep last 1) and
subscribes nav_msgs/Odometry on the odometry topic (default ``odom``; best effort, so it matches
a reliable or a best-effort publisher). It runs in its own rclpy context, without rclpy's signal
handlers (the bridge installs its own), spun by one executor thread.

Same contract as the serial backend (``bridge/core.py``):

- watchdog: the twist is (0, 0) while any stop reason holds (no command yet, command timeout,
  agent lost, bad command, device trouble, shutdown). "Device" here means the base's odometry:
  none yet, or none for ``odom_timeout_s`` (event ``stall``). A new command or a change of the
  stop reasons publishes at once from the control thread, which wakes on every command, on a
  liveliness change, at the command deadline and at least every ``tick_s``; the current twist
  is also re-published at ``resend_hz``, so a driver with its own command timeout keeps moving
  and a lost stop is repeated.
- pose: the odometry pose re-expressed in the bridge frame (``initial_pose``, re-anchored by
  each fix; ``bridge.external_odometry.ExternalOdometry``), the odometry's twist, and the radius
  ``min(r_max, max(r0, r_fix) + drift_per_m * distance)``, published after every odometry
  message, stamped with its receive time on ``time.monotonic()``.
- safety: kobuki_ros's bumper, cliff and wheel-drop state, from its ``/diagnostics`` (about
  10 Hz) and, when kobuki_ros_interfaces imports, its ``events/*`` topics
  (``bridge.ros2.safety``), goes into the core as the serial backend's bit masks do (stop
  reasons ``bumper``, ``cliff``, ``wheel_drop``; ``stop_on_*``); a change of the stop reasons
  publishes the twist at once from the executor thread.
- fixes: ``fix_topic`` (PoseWithCovarianceStamped such as ``amcl_pose``, or PoseStamped) is
  screened by ``bridge.ros2.fixes.FixReader`` (frame, age, k-sigma radius) and re-anchors the
  pose like a fix from the link; rejections are counted by reason and published.
- exit: the final stop is published twice and waited for (acknowledged by reliable
  subscribers, up to 0.5 s) before the node goes.
- supervision: the control thread is the only one that publishes the twist, so it runs under
  ``BackendBase._supervise``: if its loop raises, a zero Twist is published at once, the
  failure is logged, counted (``control_failures``) and published, and the loop restarts;
  repeated failures (or a dead thread) end ``swarm-bridge ros2`` with exit code 3
  (``bridge.backend``).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ..backend import BackendBase, run_until_signal
from ..config import Ros2Config
from ..core import BaseReport, DriveCore
from ..external_odometry import ExternalOdometry
from ..link import DriveLink
from .fixes import FixReader
from .safety import EVENT_TOPICS, KobukiSafety

log = logging.getLogger(__name__)


_IMPLAUSIBLE_ODOMETRY = "odometry sample not finite or an implausible jump"


def yaw_of(q) -> float:
    """Heading (rad) of a geometry_msgs/Quaternion."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


@dataclass
class Ros2Stats:
    """Counters of a Ros2Backend."""

    twists: int = 0
    odometry: int = 0
    link_errors: int = 0
    publish_errors: int = 0
    control_failures: int = 0  # the control loop raised (stopped, restarted; bridge.backend)
    diagnostics: int = 0       # DiagnosticArrays holding kobuki_ros's safety statuses
    safety_events: int = 0     # kobuki_ros bumper / cliff / wheel-drop event messages
    bad_safety_events: int = 0  # event messages with an unknown side or state
    ros_fixes: int = 0         # fixes taken from the fix topic
    fix_rej_frame: int = 0     # fixes rejected, by reason (bridge.ros2.fixes)
    fix_rej_stale: int = 0
    fix_rej_future: int = 0
    fix_rej_unstamped: int = 0
    fix_rej_malformed: int = 0


class Ros2Backend(BackendBase):
    """One robot's ROS 2 bridge: ``start()``, then ``stop()`` (publishes the final stop)."""

    core: DriveCore[ExternalOdometry]
    stats: Ros2Stats

    def __init__(self, link: DriveLink, config: Ros2Config | None = None,
                 clock: Callable[[], float] = time.monotonic, node_name: str = "swarm_bridge",
                 domain_id: int | None = None) -> None:
        self.config = config or Ros2Config()
        self.link = link
        self.clock = clock
        self.core = DriveCore(self.config.core, odometry=ExternalOdometry())
        self.stats = Ros2Stats()
        self.last_sent: tuple[float, float] | None = None
        self.node_name = node_name
        self.domain_id = domain_id
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._last_odom = -math.inf
        self._connected = False
        self._stalled = False
        self._last_send = -math.inf
        self._ctx: Any = None  # rclpy's Context, Node, Publisher and Executor once started
        self._node: Any = None
        self._pub: Any = None
        self._executor: Any = None
        self.safety = KobukiSafety(self.config.diagnostics_node)
        c = self.config
        self.fix_reader = FixReader(with_covariance=c.fix_type == "pose_with_covariance",
                                    frame=c.fix_frame, k_sigma=c.fix_k_sigma,
                                    radius_floor=c.fix_radius, max_age_s=c.fix_max_age_s,
                                    origin=c.fix_origin)
        self.safety_topics: list[str] = []  # the topics the safety state is read from

    # -- lifecycle ----------------------------------------------------------------------------
    def start(self) -> None:
        """Create the rclpy node and start the executor and control threads."""
        import rclpy
        import rclpy.context
        import rclpy.node
        from geometry_msgs.msg import Twist
        from nav_msgs.msg import Odometry
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions

        self._Twist = Twist
        ctx = rclpy.context.Context()
        rclpy.init(context=ctx, domain_id=self.domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self._ctx = ctx
        ns = self.config.namespace.strip("/")
        self._node = rclpy.node.Node(self.node_name, context=ctx,
                                     namespace=("/" + ns) if ns else None,
                                     start_parameter_services=False)
        cmd_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                             reliability=ReliabilityPolicy.RELIABLE)
        odom_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                              reliability=ReliabilityPolicy.BEST_EFFORT)
        self._pub = self._node.create_publisher(Twist, self.config.command_topic, cmd_qos)
        self._node.create_subscription(Odometry, self.config.odom_topic, self._on_odom, odom_qos)
        self._subscribe_safety(odom_qos)
        self._subscribe_fixes(odom_qos)
        self._executor = SingleThreadedExecutor(context=ctx)
        self._executor.add_node(self._node)
        log.info("ROS 2 node %s: commands on %s, odometry from %s, safety from %s",
                 self._node.get_fully_qualified_name(), self._pub.topic_name,
                 self._node.resolve_topic_name(self.config.odom_topic),
                 ", ".join(self.safety_topics) or "nothing")
        with self._lock:
            self._send_locked(self.clock())  # a stop first
        t = threading.Thread(target=self._spin, name="ros2-executor", daemon=True)
        t.start()
        self._threads.append(t)
        self._threads.append(self._start_control(self._control_loop, "ros2-control"))

    def stop(self) -> None:
        """Stop the robot (the shutdown stop, twice, waited for), then end the node."""
        if self._pub is None:
            return
        self._send_shutdown_stop()
        try:
            from rclpy.duration import Duration

            self._pub.wait_for_all_acked(Duration(seconds=0.5))
        except Exception:  # noqa: BLE001 - best effort: the stop was published
            log.exception("waiting for the stop to be acknowledged failed")
        self._stop.set()
        for t in self._threads:
            if t.name == "ros2-control":
                t.join(2.0)
        try:
            self._executor.shutdown(timeout_sec=1.0)
        except Exception:  # noqa: BLE001
            log.exception("executor shutdown failed")
        for t in self._threads:
            t.join(2.0)
        try:
            self._node.destroy_node()
            self._ctx.try_shutdown()
        except Exception:  # noqa: BLE001
            log.exception("closing the ROS 2 node failed")
        self._pub = None

    def status_values(self) -> dict[str, float | int]:
        """Counters of the backend and its core (for drive_status)."""
        vals = self.core_status()
        vals["connected"] = int(self._connected and not self._stalled)
        return vals

    # -- output -------------------------------------------------------------------------------
    def _send_locked(self, now: float) -> bool:
        v, w = self.core.twist_command(now)
        msg = self._Twist()
        msg.linear.x, msg.angular.z = float(v), float(w)
        try:
            self._pub.publish(msg)
        except Exception:  # noqa: BLE001 - a closing context
            self.stats.publish_errors += 1
            log.exception("publishing the twist failed")
            return False
        self.stats.twists += 1
        self.last_sent = (v, w)
        self._last_send = now
        return True

    def _send_stop_direct(self) -> bool:
        msg = self._Twist()  # zeros
        try:
            self._pub.publish(msg)
        except Exception:  # noqa: BLE001 - a closing context
            self.stats.publish_errors += 1
            log.exception("publishing the stop failed")
            return False
        self.stats.twists += 1
        self.last_sent = (0.0, 0.0)
        return True

    # -- executor thread ------------------------------------------------------------------------
    def _spin(self) -> None:
        try:
            while not self._stop.is_set() and self._ctx.ok():
                self._executor.spin_once(timeout_sec=0.05)
        except Exception:  # noqa: BLE001 - shutdown races end the spin
            if not self._stop.is_set():
                log.exception("the ROS 2 executor failed")

    def _on_odom(self, msg) -> None:
        t = self.clock()
        p, tw = msg.pose.pose, msg.twist.twist
        with self._lock:
            self.stats.odometry += 1
            self._last_odom = t
            if not self._connected:
                self._connected = True
                self.core.on_device("connected", f"odometry on {self.config.odom_topic} "
                                    f"(frame {msg.header.frame_id or '?'})", t)
            elif self._stalled:
                self._stalled = False
                self.core.on_device("alive", "odometry again", t)
            ok = self.core.odometry.update(p.position.x, p.position.y, yaw_of(p.orientation),
                                           tw.linear.x, tw.angular.z)
            pose = self.core.on_report(BaseReport(new_pose=ok, implausible="" if ok else
                                                  _IMPLAUSIBLE_ODOMETRY), t)
            events = self.core.drain_events()
        self._publish_feedback(pose, events)

    def _subscribe_safety(self, qos) -> None:
        """kobuki_ros's diagnostics (best effort: matches its reliable publisher) and, when
        kobuki_ros_interfaces imports, its event topics (reliable, as it publishes them)."""
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

        c = self.config
        if c.diagnostics_topic.strip("/"):
            from diagnostic_msgs.msg import DiagnosticArray

            sub = self._node.create_subscription(DiagnosticArray, c.diagnostics_topic,
                                                 self._on_diagnostics, qos)
            self.safety_topics.append(sub.topic_name)
        if not c.safety_events:
            return
        try:
            from kobuki_ros_interfaces.msg import BumperEvent, CliffEvent, WheelDropEvent
        except ImportError:
            log.info("kobuki_ros_interfaces does not import here: safety from %s only",
                     c.diagnostics_topic or "nothing")
            return
        ev_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                            reliability=ReliabilityPolicy.RELIABLE)
        for sensor, mtype, field in (("bumper", BumperEvent, "bumper"),
                                     ("cliff", CliffEvent, "sensor"),
                                     ("wheel_drop", WheelDropEvent, "wheel")):
            def on_event(msg, sensor=sensor, field=field):
                self._on_safety_event(sensor, getattr(msg, field), msg.state)
            sub = self._node.create_subscription(mtype, EVENT_TOPICS[sensor], on_event, ev_qos)
            self.safety_topics.append(sub.topic_name)

    def _subscribe_fixes(self, qos) -> None:
        c = self.config
        if not c.fix_topic.strip("/"):
            return
        if c.fix_type == "pose_with_covariance":
            from geometry_msgs.msg import PoseWithCovarianceStamped as FixMsg
        else:
            from geometry_msgs.msg import PoseStamped as FixMsg
        sub = self._node.create_subscription(FixMsg, c.fix_topic, self._on_fix, qos)
        log.info("position fixes from %s (%s, frame %r)", sub.topic_name, c.fix_type,
                 c.fix_frame or "any")

    def _take_safety(self, now: float) -> list[tuple[str, str]]:
        """The safety state into the core (lock held); the twist at once when the stop reasons
        changed, as the serial backend does on the feedback packet that carries the bit."""
        before = self.core.stop_reasons(now)
        self.core.on_report(BaseReport(safety=self.safety.sensors()), now)
        if self.core.stop_reasons(now) != before and self._pub is not None:
            self._send_locked(now)
        return self.core.drain_events()

    def _on_diagnostics(self, msg) -> None:
        t = self.clock()
        with self._lock:
            if not self.safety.on_diagnostics(msg):
                return
            self.stats.diagnostics += 1
            events = self._take_safety(t)
        self._publish_events(events)

    def _on_safety_event(self, sensor: str, index: int, state: int) -> None:
        t = self.clock()
        with self._lock:
            if not self.safety.on_event(sensor, index, state):
                self.stats.bad_safety_events += 1
                return
            self.stats.safety_events += 1
            events = self._take_safety(t)
        self._publish_events(events)

    def _on_fix(self, msg) -> None:
        t = self.clock()
        ros_now = self._node.get_clock().now().nanoseconds * 1e-9
        with self._lock:
            fix, why = self.fix_reader.read(msg, ros_now, self.core.odometry.v)
            if fix is None:
                name = f"fix_rej_{why}"
                setattr(self.stats, name, getattr(self.stats, name) + 1)
                events = [("rejected_fix", f"{why}: from {self.config.fix_topic} frame "
                                           f"{msg.header.frame_id!r}"[:200])]
            else:
                self.stats.ros_fixes += 1
                self.core.apply_fix(fix, t)
                events = self.core.drain_events()
        self._publish_events(events)

    # -- control thread -------------------------------------------------------------------------
    def _control_loop(self) -> None:
        tick = self.config.tick_s
        resend = 1.0 / self.config.resend_hz
        while not self._stop.is_set():
            if not self._await_link(tick):
                break
            cmd, alive, fix = self._poll_link()
            now = self.clock()
            with self._lock:
                before = self.core.stop_reasons(now)
                if self._connected and not self._stalled \
                        and now - self._last_odom > self.config.odom_timeout_s:
                    self._stalled = True
                    self.core.on_device("stall", f"no odometry for "
                                        f"{self.config.odom_timeout_s:.3g} s", now)
                if fix is not None:
                    self.core.apply_fix(fix, now)
                due = self.core.set_agent(cmd, alive, now)
                due = due or self.core.stop_reasons(now) != before
                if due or now - self._last_send >= resend:
                    self._send_locked(now)
                events = self.core.drain_events()
            self._publish_events(events)


def run_ros2_backend(link: DriveLink, config: Ros2Config, domain_id: int | None = None) -> int:
    """Run until SIGTERM/SIGINT; always publishes the final stop and closes the link."""
    return run_until_signal(Ros2Backend(link, config, domain_id=domain_id), link)
