"""A stand-in for kobuki_ros: an rclpy node that drives a unicycle from geometry_msgs/Twist and
publishes nav_msgs/Odometry, for tests and for trying ``swarm-bridge ros2`` without a robot.

Like a base that keeps its last command, it executes the newest Twist until another arrives (no
timeout of its own: the bridge's watchdog must do the stopping). It subscribes
``commands/velocity`` and publishes ``odom`` at ``rate_hz`` (50 Hz, kobuki_ros's rate) in its
namespace; its odometry frame starts at ``odom_origin`` (x, y, theta), so the bridge's frame
change is exercised. ``commands()`` lists every Twist received as (monotonic s, v, omega);
``truth()`` is the unicycle's pose in the odometry frame; ``pause(s)`` stops publishing odometry
(the driver hangs) while the unicycle goes on.

Like kobuki_ros, it publishes diagnostic_msgs/DiagnosticArray on ``diagnostics_topic``
(``/diagnostics``) at ``diagnostics_hz`` (10 Hz, kobuki_ros's update timer), with the statuses
kobuki_ros's diagnostic_updater gives the safety sensors (``<node name>: Wall Sensor``,
``Cliff Sensor``, ``Wheel Drop``; hardware id ``Kobuki``; the same levels, messages, keys and
values) and its ``Watchdog`` and ``Battery``. ``set_safety(sensor, bits)`` sets a sensor's bit
mask as the base reports it (bumper and cliff 1 right, 2 centre, 4 left; wheel drop 1 right,
2 left); the next diagnostics carry it. Its node is named ``kobuki_ros_node``, as kobuki_ros's.
"""

from __future__ import annotations

import math
import threading
import time


class FakeBase:
    """The node in its own rclpy context, spun on its own thread; ``start()`` / ``stop()``."""

    def __init__(self, namespace: str = "", command_topic: str = "commands/velocity",
                 odom_topic: str = "odom", rate_hz: float = 50.0,
                 odom_origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 domain_id: int | None = None, node_name: str = "kobuki_ros_node",
                 diagnostics_topic: str = "/diagnostics", diagnostics_hz: float = 10.0) -> None:
        self.namespace = namespace.strip("/")
        self.command_topic, self.odom_topic = command_topic, odom_topic
        self.rate_hz = float(rate_hz)
        self.domain_id = domain_id
        self.node_name = node_name
        self._lock = threading.Lock()
        self._x, self._y, self._th = (float(v) for v in odom_origin)
        self._v = self._w = 0.0
        self._log: list[tuple[float, float, float]] = []
        self._pause_until = -math.inf
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.published = 0
        self.diagnostics_topic = diagnostics_topic
        self.diagnostics_hz = float(diagnostics_hz)
        self._safety = {"bumper": 0, "cliff": 0, "wheel_drop": 0}
        self.diagnostics_published = 0

    def __enter__(self) -> FakeBase:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def start(self) -> FakeBase:
        import rclpy
        import rclpy.context
        import rclpy.node
        from geometry_msgs.msg import Twist
        from nav_msgs.msg import Odometry
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions

        self._Odometry = Odometry
        ctx = rclpy.context.Context()
        rclpy.init(context=ctx, domain_id=self.domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self._ctx = ctx
        self._node = rclpy.node.Node(self.node_name, context=ctx,
                                     namespace=("/" + self.namespace) if self.namespace else None,
                                     start_parameter_services=False)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE)
        self._node.create_subscription(Twist, self.command_topic, self._on_twist, qos)
        self._pub = self._node.create_publisher(Odometry, self.odom_topic, qos)
        self._diag_pub = None
        if self.diagnostics_topic:
            from diagnostic_msgs.msg import DiagnosticArray

            self._DiagnosticArray = DiagnosticArray
            self._diag_pub = self._node.create_publisher(DiagnosticArray,
                                                         self.diagnostics_topic, 1)
        self._executor = SingleThreadedExecutor(context=ctx)
        self._executor.add_node(self._node)
        self._thread = threading.Thread(target=self._run, name="fake-base", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(3.0)
            self._thread = None
            try:
                self._executor.shutdown(timeout_sec=1.0)
                self._node.destroy_node()
                self._ctx.try_shutdown()
            except Exception:  # noqa: BLE001 - closing anyway
                pass

    # -- what the tests look at -----------------------------------------------------------------
    def commands(self, since: float = -math.inf) -> list[tuple[float, float, float]]:
        with self._lock:
            return [c for c in self._log if c[0] > since]

    def truth(self) -> tuple[float, float, float]:
        with self._lock:
            return self._x, self._y, self._th

    def pause(self, seconds: float) -> None:
        """Publish no odometry for ``seconds`` (the unicycle keeps executing)."""
        with self._lock:
            self._pause_until = time.monotonic() + float(seconds)

    def set_safety(self, sensor: str, bits: int) -> None:
        """The bit mask of ``sensor`` ("bumper", "cliff", "wheel_drop") as the base reports it."""
        if sensor not in self._safety:
            raise ValueError(f"unknown safety sensor {sensor!r}")
        with self._lock:
            self._safety[sensor] = int(bits)

    def diagnostics(self):
        """The DiagnosticArray kobuki_ros would publish now (its statuses for this state)."""
        from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

        with self._lock:
            bumper, cliff, wheel = (self._safety[k] for k in ("bumper", "cliff", "wheel_drop"))

        def status(task, level, message, values):
            st = DiagnosticStatus()
            st.level = bytes([level])
            st.name = f"{self.node_name}: {task}"
            st.message = message
            st.hardware_id = "Kobuki"
            st.values = [KeyValue(key=k, value=v) for k, v in values]
            return st

        def yes(bits, bit):
            return "YES" if bits & bit else "NO"

        ok, warn = DiagnosticStatus.OK[0], DiagnosticStatus.WARN[0]
        msg = self._DiagnosticArray()
        msg.header.stamp = self._node.get_clock().now().to_msg()
        msg.status = [
            status("Battery", ok, "Healthy", [("Voltage (V)", "16.2"), ("Percent", "92.5")]),
            status("Watchdog", ok, "Alive", []),
            status("Wall Sensor", warn if bumper else ok, "Wall Hit!" if bumper else "All right",
                   [("Left", yes(bumper, 4)), ("Center", yes(bumper, 2)),
                    ("Right", yes(bumper, 1))]),
            status("Cliff Sensor", warn if cliff else ok,
                   "Cliff Detected!" if cliff else "All right",
                   [(side, f"Reading: {2300 if cliff & bit else 40}  Cliff: {yes(cliff, bit)}")
                    for side, bit in (("Left", 4), ("Center", 2), ("Right", 1))]),
            status("Wheel Drop", warn if wheel else ok, "Wheel Drop!" if wheel else "All right",
                   [("Left", yes(wheel, 2)), ("Right", yes(wheel, 1))]),
            status("Motor State", ok, "Motors Enabled", [("State", "1")]),
        ]
        return msg

    def wait_command(self, pred, timeout_s: float, since: float = -math.inf):
        """The first received (t, v, omega) after ``since`` with ``pred(v, omega)``, or None."""
        end = time.monotonic() + timeout_s
        while True:
            for c in self.commands(since):
                if pred(c[1], c[2]):
                    return c
            if time.monotonic() > end:
                return None
            time.sleep(0.002)

    # -- node -----------------------------------------------------------------------------------
    def _on_twist(self, msg) -> None:
        t = time.monotonic()
        with self._lock:
            self._v, self._w = float(msg.linear.x), float(msg.angular.z)
            self._log.append((t, self._v, self._w))
            if len(self._log) > 200_000:
                del self._log[:100_000]

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        last = time.monotonic()
        next_t = last + period
        diag_period = 1.0 / self.diagnostics_hz if self.diagnostics_hz > 0 else math.inf
        next_diag = last
        while not self._stop.is_set():
            if self._diag_pub is not None and time.monotonic() >= next_diag:
                next_diag = max(next_diag + diag_period, time.monotonic())
                self._diag_pub.publish(self.diagnostics())
                self.diagnostics_published += 1
            try:
                left = min(next_t, next_diag) - time.monotonic()
                self._executor.spin_once(timeout_sec=max(0.0, min(period, left)))
            except Exception:  # noqa: BLE001 - shutdown race
                if self._stop.is_set():
                    break
                raise
            now = time.monotonic()
            if now < next_t:
                continue
            next_t += period
            if next_t < now:
                next_t = now + period
            with self._lock:
                dt, last = now - last, now
                v, w = self._v, self._w
                if abs(w) < 1e-9:
                    self._x += v * dt * math.cos(self._th)
                    self._y += v * dt * math.sin(self._th)
                else:
                    th1 = self._th + w * dt
                    self._x += v / w * (math.sin(th1) - math.sin(self._th))
                    self._y -= v / w * (math.cos(th1) - math.cos(self._th))
                    self._th = th1
                self._th = math.remainder(self._th, 2 * math.pi)
                x, y, th = self._x, self._y, self._th
                paused = now < self._pause_until
            if paused:
                continue
            msg = self._Odometry()
            msg.header.stamp = self._node.get_clock().now().to_msg()
            msg.header.frame_id = "odom"
            msg.child_frame_id = "base_footprint"
            msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
            msg.pose.pose.orientation.z = math.sin(th / 2)
            msg.pose.pose.orientation.w = math.cos(th / 2)
            msg.twist.twist.linear.x, msg.twist.twist.angular.z = v, w
            self._pub.publish(msg)
            self.published += 1
