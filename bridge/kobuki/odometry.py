"""Diff-drive odometry from the Kobuki's wheel encoders and gyro.

Encoder and timestamp deltas use 16-bit wraparound; the first sample (and the first after
``reinit``) only sets the baselines. Each step (ds, dtheta) is composed onto the pose as an exact
arc (the chord taken at the mid heading), which reduces to kobuki_core's translate-then-rotate for
straight runs and turns in place. Heading from the gyro (default, as the ROS drivers) accumulates
wrapped integer deltas of the firmware angle, so it is exact to the gyro's 0.01 deg and continues
across reconnects; with ``heading="encoders"`` dtheta = r (dR - dL) / b. A sample whose encoders moved more than
MAX_STEP_TICKS or whose timestamp went back is ignored and counted (a forged or corrupt packet);
three in a row mean the counters really jumped, and the baselines are reset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from swarm.angles import wrap_angle

from .feedback import BasicSensorData, Inertial
from .kinematics import TICK_TO_RAD, WHEEL_RADIUS_M, WHEELBASE_M
from .settings import HEADING_SOURCES

PACKET_PERIOD_MS = 20
MAX_STEP_TICKS = 3000   # ~26 cm of one wheel between two samples: more is a forged or corrupt one


def wrap16(delta: int) -> int:
    """Signed 16-bit difference: ``((delta + 0x8000) & 0xFFFF) - 0x8000``."""
    return ((delta + 0x8000) & 0xFFFF) - 0x8000


def angle_delta_cdeg(current: int, last: int) -> int:
    """Change of the firmware heading (0.01 deg), whether it wraps at +-180 deg or at int16."""
    d = current - last
    if -18000 <= d <= 18000:
        return d
    return min((d + 36000, d - 36000, d + 65536, d - 65536), key=abs)


@dataclass
class OdometryStep:
    """Result of one feedback sample: the motion since the last one and the measured twist."""

    ds: float = 0.0          # m, signed, along the heading
    dtheta: float = 0.0      # rad
    dt: float = 0.0          # s, from the firmware timestamps (0 on the first sample)
    v: float = 0.0           # m/s
    omega: float = 0.0       # rad/s
    missed_packets: int = 0  # firmware periods skipped since the last sample (stalls, drops)
    initialised: bool = False  # True when this sample only set the baselines
    rejected: bool = False     # True when the sample was implausible and ignored


class DiffDriveOdometry:
    """Pose (x, y m; theta rad) in the odometry frame, integrated from feedback samples."""

    def __init__(self, heading: str = "gyro", wheel_radius_m: float = WHEEL_RADIUS_M,
                 wheelbase_m: float = WHEELBASE_M, tick_to_rad: float = TICK_TO_RAD) -> None:
        if heading not in HEADING_SOURCES:
            raise ValueError(f"heading source {heading!r}: use 'gyro' or 'encoders'")
        self.heading = heading
        self.r = wheel_radius_m
        self.b = wheelbase_m
        self.k = tick_to_rad
        self.x = 0.0
        self.y = 0.0
        self.theta = 0.0
        self.distance = 0.0   # m, total |ds| travelled
        self.v = 0.0
        self.omega = 0.0
        self._theta0 = 0.0    # heading at the last reinit
        self._gyro_acc = 0    # 0.01 deg accumulated since the last reinit
        self._enc_rad = 0.0   # encoder-heading accumulated since the last reinit
        self._last: tuple[int, int, int] | None = None
        self._last_angle: int | None = None
        self.rejected_samples = 0
        self._rejected_run = 0

    def reinit(self) -> None:
        """Forget the encoder, timestamp and gyro baselines (the pose is kept)."""
        self._last = None
        self._last_angle = None
        self._theta0 = self.theta
        self._gyro_acc = 0
        self._enc_rad = 0.0
        self.v = self.omega = 0.0

    def set_pose(self, x: float, y: float, theta: float) -> None:
        """Move the pose (m, rad); keeps the baselines, so motion continues from here."""
        self.x, self.y = float(x), float(y)
        self.theta = wrap_angle(float(theta))
        self._theta0 = self.theta
        self._gyro_acc = 0
        self._enc_rad = 0.0

    def update(self, basic: BasicSensorData, inertial: Inertial | None = None) -> OdometryStep:
        """Integrate one sample; ``inertial`` is needed when the heading comes from the gyro."""
        ds, dtheta, dt, missed, initialised, rejected = self.update_counts(
            basic.timestamp_ms, basic.left_encoder, basic.right_encoder,
            None if inertial is None else inertial.angle_cdeg)
        v, omega = (0.0, 0.0) if initialised else (self.v, self.omega)
        return OdometryStep(ds=ds, dtheta=dtheta, dt=dt, v=v, omega=omega,
                            missed_packets=missed, initialised=initialised, rejected=rejected)

    def update_counts(self, timestamp_ms: int, left: int, right: int, angle_cdeg: int | None
                      ) -> tuple[float, float, float, int, bool, bool]:
        """:meth:`update` on the sample's numbers: firmware timestamp (ms), left and right encoder
        counters (ticks, 16 bit) and the gyro's heading (0.01 deg; None: no Inertial). Returns the
        step's (ds, dtheta, dt, missed_packets, initialised, rejected); the twist is ``(v,
        omega)`` after it (the simulated world's packets come here without the records)."""
        cur = (timestamp_ms, left, right)
        need_gyro = self.heading == "gyro"
        if self._last is None or (need_gyro and self._last_angle is None):
            if need_gyro and angle_cdeg is None:
                return 0.0, 0.0, 0.0, 0, True, False  # wait for a sample with the gyro
            self._last = cur
            self._last_angle = angle_cdeg
            return 0.0, 0.0, 0.0, 0, True, False
        last = self._last
        dt_ms = wrap16(timestamp_ms - last[0])
        tl, tr = wrap16(left - last[1]), wrap16(right - last[2])
        if max(abs(tl), abs(tr)) > MAX_STEP_TICKS or dt_ms < 0:
            self.rejected_samples += 1
            self._rejected_run += 1
            if self._rejected_run >= 3:  # the counters really jumped (base reset): re-baseline
                self._rejected_run = 0
                self.reinit()
                self._last = cur
                self._last_angle = angle_cdeg
                return 0.0, 0.0, 0.0, 0, True, True
            return 0.0, 0.0, 0.0, 0, False, True
        self._rejected_run = 0
        dl, dr = tl * self.k, tr * self.k
        self._last = cur
        ds = self.r * (dl + dr) / 2.0
        d_enc = self.r * (dr - dl) / self.b
        self._enc_rad += d_enc
        if need_gyro:
            # a sample without its gyro: its turn shows up in the next. (_last_angle is always
            # set when the heading is the gyro's; its test is for the type checker.)
            if angle_cdeg is not None and self._last_angle is not None:
                d_cdeg = angle_delta_cdeg(angle_cdeg, self._last_angle)
                self._last_angle = angle_cdeg
                self._gyro_acc += d_cdeg
            new_theta = self._theta0 + math.radians(self._gyro_acc / 100.0)
        else:
            new_theta = self._theta0 + self._enc_rad
        dtheta = wrap_angle(new_theta - self.theta)
        mid = self.theta + dtheta / 2.0
        half = dtheta / 2.0
        chord = ds if abs(half) < 1e-9 else ds * math.sin(half) / half
        self.x += chord * math.cos(mid)
        self.y += chord * math.sin(mid)
        self.theta = wrap_angle(new_theta)
        self.distance += abs(ds)
        dt, missed = 0.0, 0
        if dt_ms > 0:
            dt = dt_ms / 1000.0
            self.v = ds / dt
            self.omega = dtheta / dt
            missed = max(0, round(dt_ms / PACKET_PERIOD_MS) - 1)
        return ds, dtheta, dt, missed, False, False
