"""The emulated Kobuki base: unicycle physics executing BaseControl, and its feedback payloads.

Ground truth (x, y m; theta rad) is integrated exactly (arcs) between command changes; the wheel
angles are integrated alongside, so the encoders (floor of wheel angle / tick_to_rad, 16-bit) and
the gyro (heading in 0.01 deg, wrapped to +-180 deg) are what a real base would report for that
motion. The firmware timestamp is the simulated time in ms (16-bit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .feedback import (
    GYRO_DEG_S_PER_DIGIT,
    UDID,
    BasicSensorData,
    CliffADC,
    ControllerInfo,
    Current,
    DockingIR,
    FirmwareVersion,
    GPInput,
    GyroSample,
    HardwareVersion,
    Inertial,
    RawGyro,
    encode_sub_payload,
)
from .kinematics import TICK_TO_RAD, WHEEL_RADIUS_M, WHEELBASE_M, speed_radius_to_velocity


def _int16(v: float) -> int:
    return max(-0x8000, min(0x7FFF, int(round(v))))


@dataclass
class ModelConfig:
    """Initial counters of the emulated base (set near 0xFFFF to exercise wraparound)."""

    left_encoder: int = 0
    right_encoder: int = 0
    timestamp_ms: int = 0
    angle_cdeg: int = 0
    battery_dv: int = 165
    firmware: tuple[int, int, int] = (1, 2, 0)   # major, minor, patch
    hardware: tuple[int, int, int] = (1, 0, 4)
    udid: tuple[int, int, int] = (0x4B4F4255, 0x4B492D45, 0x4D550001)


class KobukiModel:
    """State and physics of an emulated base; time is simulated seconds, advanced by the caller."""

    def __init__(self, config: ModelConfig | None = None) -> None:
        self.config = c = config or ModelConfig()
        self.t = 0.0
        self.x = self.y = self.theta = 0.0
        self.phi_l = self.phi_r = 0.0          # wheel angles (rad)
        self.speed_mm_s = 0
        self.radius_mm = 0
        self.v = self.omega = 0.0
        self.bumper = self.cliff = self.wheel_drop = 0
        self.gains = (0, 100_000, 100, 2_000)  # type, P, I, D
        self.gp_output = 0x00F0
        self.frame_id = 0
        self.distance = 0.0
        self._enc0 = (c.left_encoder & 0xFFFF, c.right_encoder & 0xFFFF)
        self._angle0 = math.radians(c.angle_cdeg / 100.0)

    # -- physics -----------------------------------------------------------------------------
    def set_command(self, speed_mm_s: int, radius_mm: int) -> None:
        """Execute BaseControl from now on."""
        self.speed_mm_s, self.radius_mm = speed_mm_s, radius_mm
        self.v, self.omega = speed_radius_to_velocity(speed_mm_s, radius_mm)

    def advance_to(self, t: float) -> None:
        """Integrate the current command exactly up to simulated time ``t`` (s)."""
        dt = t - self.t
        if dt <= 0:
            return
        v, w = self.v, self.omega
        dth = w * dt
        if abs(dth) < 1e-12:
            self.x += v * dt * math.cos(self.theta)
            self.y += v * dt * math.sin(self.theta)
        else:
            r = v / w
            self.x += r * (math.sin(self.theta + dth) - math.sin(self.theta))
            self.y -= r * (math.cos(self.theta + dth) - math.cos(self.theta))
        self.theta += dth
        self.phi_l += (v - w * WHEELBASE_M / 2.0) * dt / WHEEL_RADIUS_M
        self.phi_r += (v + w * WHEELBASE_M / 2.0) * dt / WHEEL_RADIUS_M
        self.distance += abs(v) * dt
        self.t = t

    # -- sensors -----------------------------------------------------------------------------
    def encoders(self) -> tuple[int, int]:
        """Left and right encoder counters (16-bit)."""
        return ((self._enc0[0] + math.floor(self.phi_l / TICK_TO_RAD)) & 0xFFFF,
                (self._enc0[1] + math.floor(self.phi_r / TICK_TO_RAD)) & 0xFFFF)

    def timestamp_ms(self) -> int:
        """Firmware timestamp (ms, 16-bit)."""
        return (self.config.timestamp_ms + int(round(self.t * 1000.0))) & 0xFFFF

    def angle_cdeg(self) -> int:
        """Gyro heading (0.01 deg) wrapped to [-18000, 18000)."""
        deg = math.degrees(self.theta + self._angle0)
        return int(round(deg * 100.0) + 18000) % 36000 - 18000

    def truth(self) -> tuple[float, float, float]:
        """Ground-truth pose (x m, y m, theta rad unwrapped) since the start."""
        return self.x, self.y, self.theta

    # -- feedback ----------------------------------------------------------------------------
    def basic(self) -> BasicSensorData:
        """Basic Sensor Data (id 1) now."""
        left, right = self.encoders()
        pwm = _int16(max(-100, min(100, self.speed_mm_s / 7)))
        return BasicSensorData(self.timestamp_ms(), self.bumper, self.wheel_drop, self.cliff,
                               left, right, max(-128, min(127, pwm)), max(-128, min(127, pwm)),
                               0, 0, self.config.battery_dv, 0)

    def stream_items(self, aa55: bool = False) -> list:
        """The sub-payloads of a regular 20 ms feedback packet (ids 1, 3, 4, 5, 6, 13, 16).

        ``aa55`` puts ``AA 55 03`` (a plausible header) into the cliff ADC and analog inputs.
        """
        rate = math.degrees(self.omega)
        self.frame_id = (self.frame_id + 1) & 0xFF
        z = _int16(rate / GYRO_DEG_S_PER_DIGIT)
        cliff = CliffADC(0x55AA, 0x0003, 0x55AA) if aa55 else CliffADC(2100, 2150, 2080)
        analog = (0x55AA, 0x4D03, 0xAA00, 0x0055) if aa55 else (0, 0, 0, 0)
        return [
            self.basic(),
            DockingIR(0, 0, 0),
            Inertial(self.angle_cdeg(), _int16(rate * 100.0)),
            cliff,
            Current(2 if self.v or self.omega else 0, 2 if self.v or self.omega else 0),
            RawGyro(self.frame_id, (GyroSample(0, 0, z), GyroSample(0, 0, z))),
            GPInput(0, analog),
        ]

    def extra_items(self, flags: int, gains: bool) -> list:
        """Sub-payloads answering RequestExtra ``flags`` and GetControllerGain."""
        c = self.config
        out: list = []
        if flags & 0x01:
            out.append(HardwareVersion(c.hardware[2], c.hardware[1], c.hardware[0]))
        if flags & 0x02:
            out.append(FirmwareVersion(c.firmware[2], c.firmware[1], c.firmware[0]))
        if flags & 0x08:
            out.append(UDID(*c.udid))
        if gains:
            out.append(ControllerInfo(*self.gains))
        return out


def payload_of(items: list) -> bytes:
    """Concatenate encoded sub-payloads."""
    return b"".join(encode_sub_payload(i) for i in items)
