"""Feedback sub-payloads (base to host): one dataclass per id, with its decoder and encoder.

Streamed every 20 ms: 1 Basic Sensor Data, 3 Docking IR, 4 Inertial, 5 Cliff ADC, 6 Current,
13 raw 3-axis gyro, 16 General Purpose Input. On request only: 10 hardware version, 11 firmware
version, 19 UDID (after RequestExtra), 21 Controller Info (after GetControllerGain). Unknown ids
are skipped by their length byte and counted; a known id with a wrong length is a reported problem.
Units are the wire units (ms, ticks, 0.01 deg, 10 mA, 0.1 V) unless a property says otherwise.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field, fields

from .framing import split_sub_payloads, sub_payload

BUMPER_RIGHT, BUMPER_CENTRE, BUMPER_LEFT = 1, 2, 4
WHEEL_DROP_RIGHT, WHEEL_DROP_LEFT = 1, 2
CLIFF_RIGHT, CLIFF_CENTRE, CLIFF_LEFT = 1, 2, 4
GYRO_DEG_S_PER_DIGIT = 0.00875


@dataclass(frozen=True)
class BasicSensorData:
    """Id 1, 15 bytes: firmware timestamp (ms, wraps), safety bits, wheel encoders (ticks, wrap)."""

    ID = 1
    FORMAT = "<HBBBHHbbBBBB"
    timestamp_ms: int = 0
    bumper: int = 0
    wheel_drop: int = 0
    cliff: int = 0
    left_encoder: int = 0
    right_encoder: int = 0
    left_pwm: int = 0
    right_pwm: int = 0
    buttons: int = 0
    charger: int = 0
    battery_dv: int = 0       # 0.1 V
    overcurrent: int = 0

    @property
    def battery_v(self) -> float:
        """Battery voltage (V)."""
        return self.battery_dv / 10.0


@dataclass(frozen=True)
class DockingIR:
    """Id 3, 3 bytes: right, centre, left docking IR signals."""

    ID = 3
    FORMAT = "<BBB"
    right: int = 0
    centre: int = 0
    left: int = 0


@dataclass(frozen=True)
class Inertial:
    """Id 4, 7 bytes: int16 heading angle (0.01 deg), int16 angle rate (0.01 deg/s), 3 unused."""

    ID = 4
    FORMAT = "<hh3x"
    angle_cdeg: int = 0
    angle_rate_cdeg_s: int = 0

    @property
    def angle_rad(self) -> float:
        """Heading angle (rad), as reported (not zeroed)."""
        return math.radians(self.angle_cdeg / 100.0)

    @property
    def angle_rate_rad_s(self) -> float:
        """Yaw rate (rad/s)."""
        return math.radians(self.angle_rate_cdeg_s / 100.0)


@dataclass(frozen=True)
class CliffADC:
    """Id 5, 6 bytes: uint16 right, centre, left cliff sensor readings."""

    ID = 5
    FORMAT = "<HHH"
    right: int = 0
    centre: int = 0
    left: int = 0


@dataclass(frozen=True)
class Current:
    """Id 6, 2 bytes: left and right motor current (10 mA units)."""

    ID = 6
    FORMAT = "<BB"
    left: int = 0
    right: int = 0


@dataclass(frozen=True)
class HardwareVersion:
    """Id 10, 4 bytes: patch, minor, major, 0."""

    ID = 10
    FORMAT = "<BBBx"
    patch: int = 0
    minor: int = 0
    major: int = 0

    def __str__(self) -> str:
        return f"{self.major}.{self.minor}.{self.patch}"


@dataclass(frozen=True)
class FirmwareVersion(HardwareVersion):
    """Id 11, 4 bytes: patch, minor, major, 0 (major must be 1)."""

    ID = 11


@dataclass(frozen=True)
class GyroSample:
    """One raw gyro sample (digits, 0.00875 deg/s each; robot yaw rate is +z)."""

    x: int = 0
    y: int = 0
    z: int = 0


@dataclass(frozen=True)
class RawGyro:
    """Id 13, 2 + 6N bytes: frame id, 3N, then N (x, y, z) int16 samples."""

    ID = 13
    frame_id: int = 0
    samples: tuple[GyroSample, ...] = ()

    @property
    def yaw_rate_rad_s(self) -> float:
        """Mean yaw rate of the samples (rad/s); 0 when there are none."""
        if not self.samples:
            return 0.0
        z = sum(s.z for s in self.samples) / len(self.samples)
        return math.radians(z * GYRO_DEG_S_PER_DIGIT)


@dataclass(frozen=True)
class GPInput:
    """Id 16, 16 bytes: uint16 digital inputs, 4 uint16 analog inputs (0..4095), 6 unused bytes."""

    ID = 16
    FORMAT = "<H4H6x"
    digital: int = 0
    analog: tuple[int, int, int, int] = (0, 0, 0, 0)


@dataclass(frozen=True)
class UDID:
    """Id 19, 12 bytes: three uint32 words of the unique device id."""

    ID = 19
    FORMAT = "<III"
    udid0: int = 0
    udid1: int = 0
    udid2: int = 0


@dataclass(frozen=True)
class ControllerInfo:
    """Id 21, 13 bytes: uint8 type (0 default, 1 user), uint32 P, I, D gains (x1000)."""

    ID = 21
    FORMAT = "<BIII"
    type: int = 0
    p_gain: int = 0
    i_gain: int = 0
    d_gain: int = 0


_SIMPLE = {cls.ID: cls for cls in (BasicSensorData, DockingIR, Inertial, CliffADC, Current,
                                   HardwareVersion, FirmwareVersion, UDID, ControllerInfo)}
FEEDBACK_LENGTHS: dict[int, int] = {i: struct.calcsize(c.FORMAT) for i, c in _SIMPLE.items()}
FEEDBACK_LENGTHS[GPInput.ID] = struct.calcsize(GPInput.FORMAT)

_ATTR = {BasicSensorData.ID: "basic", DockingIR.ID: "docking_ir", Inertial.ID: "inertial",
         CliffADC.ID: "cliff_adc", Current.ID: "current", HardwareVersion.ID: "hardware",
         FirmwareVersion.ID: "firmware", RawGyro.ID: "gyro", GPInput.ID: "gp_input",
         UDID.ID: "udid", ControllerInfo.ID: "controller"}


@dataclass
class Feedback:
    """Everything one feedback packet carried; absent sub-payloads are None."""

    basic: BasicSensorData | None = None
    docking_ir: DockingIR | None = None
    inertial: Inertial | None = None
    cliff_adc: CliffADC | None = None
    current: Current | None = None
    hardware: HardwareVersion | None = None
    firmware: FirmwareVersion | None = None
    gyro: RawGyro | None = None
    gp_input: GPInput | None = None
    udid: UDID | None = None
    controller: ControllerInfo | None = None
    unknown_ids: list[int] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)


def decode_sub_payload(sub_id: int, data: bytes):
    """Decode one known feedback sub-payload; ValueError on a wrong length, KeyError if unknown."""
    if sub_id == RawGyro.ID:
        if len(data) < 2 or (len(data) - 2) % 6:
            raise ValueError(f"raw gyro with {len(data)} bytes is not 2 + 6N")
        n = (len(data) - 2) // 6
        if data[1] != 3 * n:
            raise ValueError(f"raw gyro says {data[1]} values, carries {3 * n}")
        vals = struct.unpack(f"<{3 * n}h", data[2:])
        return RawGyro(data[0], tuple(GyroSample(*vals[3 * k:3 * k + 3]) for k in range(n)))
    if sub_id == GPInput.ID:
        _check_len(sub_id, data)
        d, *a = struct.unpack(GPInput.FORMAT, data)
        return GPInput(d, tuple(a))
    cls = _SIMPLE[sub_id]
    _check_len(sub_id, data)
    return cls(*struct.unpack(cls.FORMAT, data))


def _check_len(sub_id: int, data: bytes) -> None:
    if len(data) != FEEDBACK_LENGTHS[sub_id]:
        raise ValueError(f"feedback id {sub_id} with {len(data)} bytes, "
                         f"expected {FEEDBACK_LENGTHS[sub_id]}")


def decode_feedback(payload: bytes) -> Feedback:
    """Decode a feedback payload; never raises: problems and unknown ids are listed in the result."""
    fb = Feedback()
    try:
        for sub_id, data in split_sub_payloads(payload):
            attr = _ATTR.get(sub_id)
            if attr is None:
                fb.unknown_ids.append(sub_id)
                continue
            try:
                setattr(fb, attr, decode_sub_payload(sub_id, data))
            except ValueError as exc:
                fb.problems.append(str(exc))
    except ValueError as exc:
        fb.problems.append(f"malformed feedback payload: {exc}")
    return fb


def encode_sub_payload(item) -> bytes:
    """Encode one feedback dataclass as its sub-payload (used by the emulator and tests)."""
    if isinstance(item, RawGyro):
        vals = [v for s in item.samples for v in (s.x, s.y, s.z)]
        data = bytes([item.frame_id & 0xFF, len(vals)]) + struct.pack(f"<{len(vals)}h", *vals)
        return sub_payload(RawGyro.ID, data)
    if isinstance(item, GPInput):
        return sub_payload(GPInput.ID, struct.pack(GPInput.FORMAT, item.digital, *item.analog))
    values = [getattr(item, f.name) for f in fields(item)]
    return sub_payload(item.ID, struct.pack(item.FORMAT, *values))
