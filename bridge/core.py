"""Backend-independent drive core: the safety watchdog, command shaping, pose and radius.

Pure logic: no threads, no I/O, every method takes ``now`` (monotonic s). A backend feeds it the
agent's state (``set_agent``), the base's feedback (``on_feedback``) and device events
(``on_device``), and asks ``wire_command(now)`` what to send.

Watchdog contract: the wire command is a stop (0, 0, bypassing the acceleration limiter) while any
stop reason holds:

- ``awaiting_command``: no command yet; ``command_timeout``: the newest command is older than
  ``command_timeout_s`` (default 0.5 s); ``agent_lost``: the agent's liveliness is gone;
- ``bumper`` / ``cliff`` / ``wheel_drop``: the sensor is active; ``bad_command``: the newest
  command was rejected (not finite);
- ``device``: the base is not connected, not yet streaming, or stalled (no byte for 0.1 s);
- ``firmware``: incompatible firmware major version; ``shutdown``: exit or SIGTERM;
- ``awaiting_fresh_command``: one of agent_lost, bumper, cliff, wheel_drop, device cleared, and
  no command has been received since it cleared (a bad command is cleared by a good one).

Pose contract: the pose is of the robot base in the bridge frame, which is the odometry frame
starting at ``initial_pose`` and re-anchored by each position fix; the radius is
``min(r_max, max(r0, r_fix) + drift_per_m * distance since the fix)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from .kobuki.feedback import (BUMPER_CENTRE, BUMPER_LEFT, BUMPER_RIGHT, CLIFF_CENTRE, CLIFF_LEFT,
                              CLIFF_RIGHT, WHEEL_DROP_LEFT, WHEEL_DROP_RIGHT, Feedback)
from .kobuki.kinematics import velocity_to_speed_radius
from .kobuki.limiter import AccelerationLimiter, LimiterConfig
from .kobuki.odometry import DiffDriveOdometry, wrap_angle
from .link import AgentCommand, Pose, PositionFix

EVENT_KINDS = ("stop", "resume", "bumper", "cliff", "wheel_drop", "device_connected",
               "device_alive", "device_lost", "serial_error", "stall", "rejected_command",
               "position_fix", "rejected_fix", "firmware", "device_info", "packet_error")


@dataclass
class CoreConfig:
    """Drive core settings (SI units: m, s, rad)."""

    command_timeout_s: float = 0.5
    max_v: float = 0.7
    max_omega: float = math.pi
    accel_limit: bool = False
    limiter: LimiterConfig = field(default_factory=LimiterConfig)
    r0: float = 0.05
    drift_per_m: float = 0.02
    r_max: float = math.inf
    initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    heading: str = "gyro"
    stop_on_bumper: bool = True
    stop_on_cliff: bool = True
    stop_on_wheel_drop: bool = True
    firmware_major: int | None = 1

    def validate(self) -> None:
        """Raise ValueError on a setting that cannot work."""
        if not self.command_timeout_s > 0:
            raise ValueError("command_timeout_s must be > 0")
        if not (self.max_v > 0 and self.max_omega > 0):
            raise ValueError("max_v and max_omega must be > 0")
        if self.r0 < 0 or self.drift_per_m < 0 or not self.r_max >= self.r0:
            raise ValueError("need r0 >= 0, drift_per_m >= 0 and r_max >= r0")
        if self.heading not in ("gyro", "encoders"):
            raise ValueError("heading must be 'gyro' or 'encoders'")
        if len(self.initial_pose) != 3 or not all(math.isfinite(v) for v in self.initial_pose):
            raise ValueError("initial_pose must be three finite numbers (x m, y m, theta rad)")


@dataclass
class CoreStats:
    """Counters of a DriveCore."""

    packets: int = 0
    feedback_problems: int = 0
    unknown_ids: int = 0
    missed_packets: int = 0
    implausible_samples: int = 0
    commands: int = 0
    rejected_commands: int = 0
    clamped_commands: int = 0
    fixes: int = 0
    rejected_fixes: int = 0
    stops: int = 0


_BITS = {
    "bumper": ((BUMPER_RIGHT, "right"), (BUMPER_CENTRE, "centre"), (BUMPER_LEFT, "left")),
    "cliff": ((CLIFF_RIGHT, "right"), (CLIFF_CENTRE, "centre"), (CLIFF_LEFT, "left")),
    "wheel_drop": ((WHEEL_DROP_RIGHT, "right"), (WHEEL_DROP_LEFT, "left")),
}


def _describe(kind: str, bits: int) -> str:
    names = [name for bit, name in _BITS[kind] if bits & bit]
    return ("active: " + " ".join(names)) if names else "released"


class ExternalOdometry:
    """The bridge frame over a base's own odometry frame (the ROS 2 backend's ``odom`` topic).

    The bridge pose is ``anchor (+) inverse(baseline) (+) odom``: the first sample after
    ``reinit`` (a (re)connect) becomes the baseline, so the pose starts at the anchor
    (``initial_pose``, then each fix) and never jumps when the base restarts its odometry.
    ``distance`` sums the travelled path. A sample that moves more than ``max_jump_m`` from
    the previous one is ignored; ``max_bad`` of them in a row re-baseline.
    """

    def __init__(self, max_jump_m: float = 0.5, max_bad: int = 3) -> None:
        self.max_jump_m = float(max_jump_m)
        self.max_bad = int(max_bad)
        self.x = self.y = self.theta = 0.0
        self.v = self.omega = 0.0
        self.distance = 0.0
        self._anchor = (0.0, 0.0, 0.0)
        self._base: tuple[float, float, float] | None = None
        self._last: tuple[float, float, float] | None = None
        self._bad = 0

    def reinit(self) -> None:
        """Forget the odometry frame: the next sample becomes the baseline (pose kept)."""
        self._anchor = (self.x, self.y, self.theta)
        self._base = self._last = None
        self._bad = 0
        self.v = self.omega = 0.0

    def set_pose(self, x: float, y: float, theta: float) -> None:
        """Put the robot at (x, y, theta) in the bridge frame now (start pose, a fix)."""
        self.x, self.y, self.theta = float(x), float(y), wrap_angle(float(theta))
        self._anchor = (self.x, self.y, self.theta)
        self._base = self._last

    def update(self, x: float, y: float, theta: float, v: float, omega: float) -> bool:
        """Take one odometry sample (odom frame m, rad; twist m/s, rad/s); False if ignored."""
        vals = (x, y, theta, v, omega)
        if not all(isinstance(a, (int, float)) and math.isfinite(a) for a in vals):
            return False
        x, y, theta = float(x), float(y), float(theta)
        if self._last is not None:
            step = math.hypot(x - self._last[0], y - self._last[1])
            if step > self.max_jump_m:
                self._bad += 1
                if self._bad < self.max_bad:
                    return False
                self.reinit()  # the base restarted its odometry: re-baseline
            else:
                self.distance += step
        self._bad = 0
        if self._base is None:
            self._base = (x, y, theta)
        bx, by, bth = self._base
        dx, dy = x - bx, y - by
        c, s = math.cos(-bth), math.sin(-bth)
        rx, ry, rth = c * dx - s * dy, s * dx + c * dy, theta - bth  # odom relative to baseline
        ax, ay, ath = self._anchor
        c, s = math.cos(ath), math.sin(ath)
        self.x, self.y = ax + c * rx - s * ry, ay + s * rx + c * ry
        self.theta = wrap_angle(ath + rth)
        self.v, self.omega = float(v), float(omega)
        self._last = (x, y, theta)
        return True


class DriveCore:
    """Watchdog, command shaping and odometry of one robot (see the module docstring)."""

    def __init__(self, config: CoreConfig | None = None, odometry=None) -> None:
        self.config = config or CoreConfig()
        self.config.validate()
        self.stats = CoreStats()
        # DiffDriveOdometry (Kobuki encoders and gyro) or ExternalOdometry (a ROS 2 odom topic)
        self.odometry = odometry or DiffDriveOdometry(heading=self.config.heading)
        self.odometry.set_pose(*self.config.initial_pose)
        self.limiter = AccelerationLimiter(self.config.limiter)
        self._events: list[tuple[str, str]] = []
        self._cmd: AgentCommand | None = None
        self._cmd_stamp: float | None = None
        self._alive = True
        self._bad_command = False
        self._safety = {"bumper": 0, "cliff": 0, "wheel_drop": 0}
        self._connected = False
        self._streaming = False
        self._stalled = False
        self._firmware_ok = True
        self._shutdown = False
        self._fresh_after = -math.inf
        self._held: set[str] = set()
        self._reasons: tuple[str, ...] | None = None
        self._r_anchor = self.config.r0
        self._dist_anchor = 0.0
        self._info_sent = False
        self.last_pose: Pose | None = None

    # -- agent side ---------------------------------------------------------------------------
    def set_agent(self, cmd: AgentCommand | None, alive: bool, now: float) -> bool:
        """Take the agent's newest command and liveliness; True when a send is due now."""
        self._alive = bool(alive)
        new = cmd is not None and cmd.received != self._cmd_stamp
        if new:
            self._cmd_stamp = cmd.received
            v, w = cmd.v, cmd.omega
            if not (isinstance(v, (int, float)) and isinstance(w, (int, float))
                    and math.isfinite(v) and math.isfinite(w) and math.isfinite(cmd.received)):
                self.stats.rejected_commands += 1
                self._bad_command = True
                self._event("rejected_command", f"not a finite twist: v={v!r} omega={w!r}")
            else:
                c = self.config
                vc = min(c.max_v, max(-c.max_v, float(v)))
                wc = min(c.max_omega, max(-c.max_omega, float(w)))
                if (vc, wc) != (v, w):
                    self.stats.clamped_commands += 1
                self._bad_command = False
                self.stats.commands += 1
                self._cmd = AgentCommand(vc, wc, float(cmd.received))
        changed = self._update_reasons(now)
        return new or changed

    def command_deadline(self) -> float:
        """Monotonic time (s) at which the newest command goes stale (inf before any)."""
        if self._cmd is None:
            return math.inf
        return self._cmd.received + self.config.command_timeout_s

    def apply_fix(self, fix: PositionFix, now: float) -> bool:
        """Re-anchor the pose on an external fix (m, rad or NaN, m); False if it was rejected."""
        try:
            x, y, th, r = (float(v) for v in fix)
        except (TypeError, ValueError):
            x = y = th = r = math.nan
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(r) and r >= 0
                and not math.isinf(th)):
            self.stats.rejected_fixes += 1
            self._event("rejected_fix", f"not a usable fix: {fix!r}")
            return False
        odo = self.odometry
        odo.set_pose(x, y, odo.theta if math.isnan(th) else th)
        self._r_anchor = max(self.config.r0, r)
        self._dist_anchor = odo.distance
        self.stats.fixes += 1
        self._event("position_fix", f"x={x:.3f} y={y:.3f} theta={odo.theta:.4f} r={r:.3f}")
        return True

    def shutdown(self) -> None:
        """Stop for good (exit, SIGTERM)."""
        self._shutdown = True

    # -- base side ----------------------------------------------------------------------------
    def on_feedback(self, fb: Feedback, now: float) -> Pose | None:
        """Take one decoded feedback packet; returns the pose to publish (None without odometry)."""
        st = self.stats
        st.packets += 1
        if fb.problems:
            st.feedback_problems += len(fb.problems)
            self._event("packet_error", "; ".join(fb.problems))
        st.unknown_ids += len(fb.unknown_ids)
        if not self._streaming:
            self._streaming = True
        if fb.firmware is not None:
            major = self.config.firmware_major
            ok = major is None or fb.firmware.major == major
            if ok != self._firmware_ok or not self._info_sent:
                self._event("firmware", f"firmware {fb.firmware}" + ("" if ok else
                            f": incompatible, major version {major} required"))
            self._firmware_ok = ok
        if fb.udid is not None and not self._info_sent:
            self._info_sent = True
            hw = fb.hardware or "?"
            self._event("device_info", f"hardware {hw} firmware {fb.firmware or '?'} "
                        f"udid {fb.udid.udid0:08x}-{fb.udid.udid1:08x}-{fb.udid.udid2:08x}")
        pose = None
        b = fb.basic
        if b is not None:
            self._safety_bits("bumper", b.bumper, self.config.stop_on_bumper)
            self._safety_bits("cliff", b.cliff, self.config.stop_on_cliff)
            self._safety_bits("wheel_drop", b.wheel_drop, self.config.stop_on_wheel_drop)
            step = self.odometry.update(b, fb.inertial)
            st.missed_packets += step.missed_packets
            if step.rejected:
                st.implausible_samples += 1
                self._event("packet_error", "implausible encoder or timestamp jump ignored")
            pose = self.pose(now)
            self.last_pose = pose
        self._update_reasons(now)
        return pose

    def on_odometry(self, x: float, y: float, theta: float, v: float, omega: float,
                    now: float) -> Pose | None:
        """Take one odometry sample of a base that integrates its own (the ROS 2 backend):
        pose in the base's odometry frame (m, rad) and its twist (m/s, rad/s). The core's
        odometry must be an ``ExternalOdometry``. Returns the pose to publish, or None when the
        sample was ignored (not finite, or an implausible jump)."""
        self.stats.packets += 1
        if not self._streaming:
            self._streaming = True
        if not self.odometry.update(x, y, theta, v, omega):
            self.stats.implausible_samples += 1
            self._event("packet_error", "odometry sample not finite or an implausible jump")
            self._update_reasons(now)
            return None
        pose = self.pose(now)
        self.last_pose = pose
        self._update_reasons(now)
        return pose

    def pose(self, stamp: float) -> Pose:
        """Current pose, twist and radius, stamped ``stamp`` (s)."""
        o = self.odometry
        c = self.config
        r = min(c.r_max, self._r_anchor + c.drift_per_m * (o.distance - self._dist_anchor))
        return Pose(o.x, o.y, o.theta, o.v, o.omega, r, stamp)

    def on_device(self, state: str, detail: str, now: float) -> None:
        """Device events: 'connected', 'alive' (bytes again after a stall), 'stall', 'lost', 'error'."""
        if state == "connected":
            self._connected, self._streaming, self._stalled = True, False, False
            self.odometry.reinit()
            self._event("device_connected", detail)
        elif state == "alive":
            self._stalled = False
            self._event("device_alive", detail)
        elif state == "stall":
            self._stalled = True
            self._event("stall", detail)
        elif state in ("lost", "error"):
            self._connected = self._streaming = False
            self._event("serial_error" if state == "error" else "device_lost", detail)
        else:
            raise ValueError(f"unknown device state {state!r}")
        self._update_reasons(now)

    # -- output -------------------------------------------------------------------------------
    def stop_reasons(self, now: float) -> tuple[str, ...]:
        """Why the robot is held stopped at ``now`` (empty when it may drive)."""
        self._update_reasons(now)
        return self._reasons or ()

    def twist_command(self, now: float) -> tuple[float, float]:
        """The twist (v m/s, omega rad/s) to send at ``now``: (0, 0) while a stop reason holds,
        else the newest command, clamped and (optionally) acceleration-limited."""
        self._update_reasons(now)
        if self._reasons:
            self.limiter.reset(0.0, 0.0, now)
            return 0.0, 0.0
        v, w = self._cmd.v, self._cmd.omega
        if self.config.accel_limit:
            v, w = self.limiter.limit(v, w, now)
        return v, w

    def wire_command(self, now: float) -> tuple[int, int]:
        """BaseControl (speed mm/s, radius mm) to send at ``now``."""
        return velocity_to_speed_radius(*self.twist_command(now))

    def drain_events(self) -> list[tuple[str, str]]:
        """Events since the last call, oldest first: (kind, detail)."""
        ev, self._events = self._events, []
        return ev

    # -- internals ----------------------------------------------------------------------------
    def _event(self, kind: str, detail: str) -> None:
        self._events.append((kind, detail))

    def _safety_bits(self, kind: str, bits: int, enabled: bool) -> None:
        if bits != self._safety[kind]:
            self._event(kind, _describe(kind, bits))
        self._safety[kind] = bits if enabled else 0

    def _update_reasons(self, now: float) -> bool:
        """Recompute the stop reasons; emit stop/resume on change; True if they changed."""
        held: set[str] = set()
        if not self._alive:
            held.add("agent_lost")
        for kind, bits in self._safety.items():
            if bits:
                held.add(kind)
        if self._bad_command:
            held.add("bad_command")
        if not (self._connected and self._streaming) or self._stalled:
            held.add("device")
        if self._held - held - {"bad_command"}:  # cleared: wait for a command received after now
            self._fresh_after = now
        self._held = held
        reasons = sorted(held)
        if self._shutdown:
            reasons.insert(0, "shutdown")
        if not self._firmware_ok:
            reasons.append("firmware")
        if self._cmd is None:
            reasons.append("awaiting_command")
        else:
            if now > self._cmd.received + self.config.command_timeout_s:
                reasons.append("command_timeout")
            if self._cmd.received <= self._fresh_after and not held:
                reasons.append("awaiting_fresh_command")
        out = tuple(reasons)
        if out == self._reasons:
            return False
        before = self._reasons
        self._reasons = out
        if out and not before:
            self.stats.stops += 1
            self._event("stop", ",".join(out))
        elif out:
            self._event("stop", ",".join(out))
        elif before:
            self._event("resume", "")
        return True
