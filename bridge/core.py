"""Backend-independent drive core: the safety watchdog, command shaping, pose and radius.

Pure logic: no threads, no I/O, every method takes ``now`` (monotonic s). A backend feeds it the
agent's state (``set_agent``), what the base reported, in neutral terms (``on_report`` with a
``BaseReport``: safety sensors as active sides, whether the odometry took a sample, problems,
the backend's verdict on the firmware), and device events (``on_device``), and asks
``twist_command(now)`` what to send: (v m/s, omega rad/s). The base's own terms stay in its
backend: ``bridge.kobuki.drive_core`` turns Kobuki feedback into reports and the twist into
BaseControl; the ROS 2 backend feeds an ``ExternalOdometry`` and publishes the twist.

Watchdog contract: the twist command is a stop (0, 0, bypassing the acceleration limiter) while
any stop reason holds:

- ``awaiting_command``: no command yet; ``command_timeout``: the newest command is older than
  ``command_timeout_s`` (default 0.5 s); ``agent_lost``: the agent's liveliness is gone;
- ``bumper`` / ``cliff`` / ``wheel_drop``: the sensor is active; ``bad_command``: the newest
  command was rejected (not finite);
- ``device``: the base is not connected, not yet streaming, or stalled (the backend's stall:
  no byte for 0.1 s from a Kobuki, no odometry for ``odom_timeout_s`` over ROS 2);
- ``firmware``: incompatible firmware (the Kobuki's major version); ``shutdown``: exit or SIGTERM;
- ``control``: the backend's control loop failed and is being restarted (``set_control``);
- ``awaiting_fresh_command``: one of agent_lost, bumper, cliff, wheel_drop, device, control
  cleared, and no command has been received since it cleared (a bad command is cleared by a
  good one).

Command age is measured on the core's own clock, the ``now`` its callers give it: a command
counts from ``min(now, received)``, where ``now`` is the call of ``set_agent`` that first saw it
and ``received`` is the link's stamp. The stamp can only make a command older (queueing in the
link counts against the watchdog), never newer: a command stamped in the future, or on another
clock such as the wall clock, still goes stale ``command_timeout_s`` after the core took it,
and one stamped more than ``command_timeout_s`` in the past is stale at once.

Pose contract: the pose is of the robot base in the bridge frame, which is the odometry frame
starting at ``initial_pose`` and re-anchored by each position fix; the radius is
``min(r_max, max(r0, r_fix) + drift_per_m * distance since the fix)``. Each pose names the
agent's command the base was driving under (``cmd_seq``, the sequence number of the newest
command ``twist_command`` sent, or ``HELD_SEQ`` while the robot is held), so that the agent pairs
a twist only with the command it answers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Generic, Protocol, TypeVar

from .acceleration_limiter import AccelerationLimiter, LimiterConfig
from .link import AgentCommand, BasePose, PositionFix

HELD_SEQ = -2
"""``BasePose.cmd_seq`` while the bridge holds the robot stopped (a stop reason, or no command
yet): the twist then answers no command of the agent's, which must not pair it (eq. 24)."""

EVENT_KINDS = ("stop", "resume", "bumper", "cliff", "wheel_drop", "device_connected",
               "device_alive", "device_lost", "serial_error", "stall", "rejected_command",
               "position_fix", "rejected_fix", "firmware", "device_info", "packet_error",
               "control_failure")


@dataclass
class CoreConfig:
    """Drive core settings (SI units: m, s, rad), the same for every backend; a base's own
    settings stay with its backend (``bridge.kobuki.settings.KobukiSettings``)."""

    command_timeout_s: float = 0.5
    max_v: float = 0.7
    max_omega: float = math.pi
    accel_limit: bool = False
    limiter: LimiterConfig = field(default_factory=LimiterConfig)
    r0: float = 0.05
    drift_per_m: float = 0.02
    r_max: float = math.inf
    initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    stop_on_bumper: bool = True
    stop_on_cliff: bool = True
    stop_on_wheel_drop: bool = True

    def validate(self) -> None:
        """Raise ValueError on a setting that cannot work."""
        if not self.command_timeout_s > 0:
            raise ValueError("command_timeout_s must be > 0")
        if not (self.max_v > 0 and self.max_omega > 0):
            raise ValueError("max_v and max_omega must be > 0")
        if self.r0 < 0 or self.drift_per_m < 0 or not self.r_max >= self.r0:
            raise ValueError("need r0 >= 0, drift_per_m >= 0 and r_max >= r0")
        if len(self.initial_pose) != 3 or not all(math.isfinite(v) for v in self.initial_pose):
            raise ValueError("initial_pose must be three finite numbers (x m, y m, theta rad)")


@dataclass
class CoreStats:
    """Counters of a DriveCore (the drive_status counters ``core_*``)."""

    packets: int = 0              # reports (feedback packets, odometry messages)
    feedback_problems: int = 0    # problems reported with them
    unknown_ids: int = 0          # parts of them the backend did not know (Kobuki sub-payloads)
    missed_packets: int = 0       # reports the base skipped (firmware periods)
    implausible_samples: int = 0  # samples the odometry ignored
    commands: int = 0
    rejected_commands: int = 0
    clamped_commands: int = 0
    fixes: int = 0
    rejected_fixes: int = 0
    stops: int = 0


@dataclass(frozen=True)
class SensorSides:
    """Which sides of one safety sensor (bumper, cliff or wheel drop) are active.

    ``other``: an active signal the backend cannot place on a side; it holds the robot like the
    others but is not named in the event detail.
    """

    right: bool = False
    centre: bool = False
    left: bool = False
    other: bool = False

    @property
    def active(self) -> bool:
        """True when any side (or ``other``) is active."""
        return self.right or self.centre or self.left or self.other

    def describe(self) -> str:
        """Event detail: ``active: `` and the active sides (right, centre, left), or ``released``."""
        names = [name for name, on in (("right", self.right), ("centre", self.centre),
                                       ("left", self.left)) if on]
        return ("active: " + " ".join(names)) if names else "released"


@dataclass(frozen=True)
class SafetySensors:
    """The base's safety sensors in one report."""

    bumper: SensorSides = SensorSides()
    cliff: SensorSides = SensorSides()
    wheel_drop: SensorSides = SensorSides()


@dataclass(frozen=True)
class BaseReport:
    """One report of the base (a feedback packet, an odometry message), in neutral terms.

    - ``problems``: what was wrong with it (event ``packet_error``, counted);
      ``unknown_ids``: how many of its parts the backend skipped as unknown;
    - ``device_events``: (kind, detail) events the backend raised on it (``firmware``,
      ``device_info``), published before the safety events;
    - ``firmware_ok``: the backend's verdict on the base's firmware (None: no news);
    - ``safety``: the safety sensors, None when the report has none;
    - ``new_pose``: the odometry took the report's sample, so the core returns the pose to
      publish; ``missed_packets``: reports the base skipped before this one;
      ``implausible``: why the odometry ignored the sample ("" when it did not).
    """

    problems: tuple[str, ...] = ()
    unknown_ids: int = 0
    device_events: tuple[tuple[str, str], ...] = ()
    firmware_ok: bool | None = None
    safety: SafetySensors | None = None
    new_pose: bool = False
    missed_packets: int = 0
    implausible: str = ""


class BaseOdometry(Protocol):
    """What the core reads and moves of a base's odometry: the pose x, y (m), theta (rad) in the
    bridge frame, the measured twist v (m/s), omega (rad/s) and the distance travelled (m).
    The backend updates it from the base's samples (``bridge.kobuki.odometry.DiffDriveOdometry``,
    ``bridge.external_odometry.ExternalOdometry``)."""

    x: float
    y: float
    theta: float
    v: float
    omega: float
    distance: float

    def set_pose(self, x: float, y: float, theta: float) -> None:
        """Put the robot at (x, y m, theta rad) now; motion continues from there."""

    def reinit(self) -> None:
        """Forget the base's baselines after a (re)connect; the pose is kept."""


OdometryT = TypeVar("OdometryT", bound=BaseOdometry)


class DriveCore(Generic[OdometryT]):
    """Watchdog, command shaping, pose and radius of one robot (see the module docstring), over
    the base's ``odometry``, which its backend updates."""

    def __init__(self, config: CoreConfig | None, odometry: OdometryT) -> None:
        self.config = config or CoreConfig()
        self.config.validate()
        self.stats = CoreStats()
        self.odometry = odometry
        self.odometry.set_pose(*self.config.initial_pose)
        self.limiter = AccelerationLimiter(self.config.limiter)
        self._events: list[tuple[str, str]] = []
        self._cmd: AgentCommand | None = None
        self._cmd_stamp: float | None = None
        self._driving_seq = HELD_SEQ  # what the base drives under (twist_command)
        self._alive = True
        self._bad_command = False
        self._safety = {"bumper": SensorSides(), "cliff": SensorSides(),
                        "wheel_drop": SensorSides()}
        self._connected = False
        self._streaming = False
        self._stalled = False
        self._firmware_ok = True
        self._control_ok = True
        self._shutdown = False
        self._fresh_after = -math.inf
        self._held: set[str] = set()
        self._reasons: tuple[str, ...] | None = None
        self._r_anchor = self.config.r0
        self._dist_anchor = 0.0
        self.last_pose: BasePose | None = None

    # -- agent side ---------------------------------------------------------------------------
    def set_agent(self, cmd: AgentCommand | None, alive: bool, now: float) -> bool:
        """Take the agent's newest command and liveliness; True when a send is due now."""
        self._alive = bool(alive)
        new = False
        if cmd is not None and cmd.received != self._cmd_stamp:
            new = True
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
                # Its age on our clock: the stamp may make it older, never newer.
                self._cmd = AgentCommand(vc, wc, min(float(now), float(cmd.received)),
                                         int(cmd.seq) if isinstance(cmd.seq, int) else -1)
        changed = self._update_reasons(now)
        return new or changed

    def command_deadline(self) -> float:
        """Time (s, the clock of ``now``) at which the newest command goes stale (inf before
        any): ``command_timeout_s`` after ``min(now, received)`` of its ``set_agent``."""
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

    def set_control(self, ok: bool, detail: str, now: float) -> None:
        """The backend's control loop failed (``ok`` False: stop reason ``control``, event
        ``control_failure`` with ``detail``) or runs again (True: then a fresh command)."""
        if not ok:
            self._event("control_failure", detail)
        self._control_ok = bool(ok)
        self._update_reasons(now)

    # -- base side ----------------------------------------------------------------------------
    def on_report(self, report: BaseReport, now: float) -> BasePose | None:
        """Take one report of the base; returns the pose to publish (None when the odometry
        took no sample)."""
        st = self.stats
        st.packets += 1
        if report.problems:
            st.feedback_problems += len(report.problems)
            self._event("packet_error", "; ".join(report.problems))
        st.unknown_ids += report.unknown_ids
        if not self._streaming:
            self._streaming = True
        for kind, detail in report.device_events:
            self._event(kind, detail)
        if report.firmware_ok is not None:
            self._firmware_ok = report.firmware_ok
        if report.safety is not None:
            c = self.config
            self._safety_sides("bumper", report.safety.bumper, c.stop_on_bumper)
            self._safety_sides("cliff", report.safety.cliff, c.stop_on_cliff)
            self._safety_sides("wheel_drop", report.safety.wheel_drop, c.stop_on_wheel_drop)
        st.missed_packets += report.missed_packets
        if report.implausible:
            st.implausible_samples += 1
            self._event("packet_error", report.implausible)
        pose = None
        if report.new_pose:
            pose = self.pose(now)
            self.last_pose = pose
        self._update_reasons(now)
        return pose

    def pose(self, stamp: float) -> BasePose:
        """Current pose, twist and radius, stamped ``stamp`` (s)."""
        o = self.odometry
        c = self.config
        r = min(c.r_max, self._r_anchor + c.drift_per_m * (o.distance - self._dist_anchor))
        return BasePose(o.x, o.y, o.theta, o.v, o.omega, r, stamp, self._driving_seq)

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
        if self._reasons or self._cmd is None:  # no command is a reason: awaiting_command
            self.limiter.reset(0.0, 0.0, now)
            self._driving_seq = HELD_SEQ
            return 0.0, 0.0
        # The agent pairs a twist with its command only when the pose names the command it
        # was driven under (eq. 24); the acceleration limiter shapes the command, it does not
        # replace it.
        self._driving_seq = self._cmd.seq
        v, w = self._cmd.v, self._cmd.omega
        if self.config.accel_limit:
            v, w = self.limiter.limit(v, w, now)
        return v, w

    def drain_events(self) -> list[tuple[str, str]]:
        """Events since the last call, oldest first: (kind, detail)."""
        ev, self._events = self._events, []
        return ev

    # -- internals ----------------------------------------------------------------------------
    def _event(self, kind: str, detail: str) -> None:
        self._events.append((kind, detail))

    def _safety_sides(self, kind: str, sides: SensorSides, enabled: bool) -> None:
        if sides != self._safety[kind]:
            self._event(kind, sides.describe())
        self._safety[kind] = sides if enabled else SensorSides()

    def _update_reasons(self, now: float) -> bool:
        """Recompute the stop reasons; emit stop/resume on change; True if they changed."""
        held: set[str] = set()
        if not self._alive:
            held.add("agent_lost")
        for kind, sides in self._safety.items():
            if sides.active:
                held.add(kind)
        if self._bad_command:
            held.add("bad_command")
        if not (self._connected and self._streaming) or self._stalled:
            held.add("device")
        if not self._control_ok:
            held.add("control")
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
