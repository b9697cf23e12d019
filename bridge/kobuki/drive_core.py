"""The drive core in the Kobuki's terms: feedback packets in, BaseControl out.

``KobukiDriveCore`` is the backend-independent ``bridge.core.DriveCore`` over the Kobuki's
encoder and gyro odometry (``DiffDriveOdometry``). It turns each decoded feedback packet into a
neutral ``BaseReport`` (the safety bit masks as sides, the odometry step, the firmware check
against ``firmware_major``, the device information once) and the core's twist into BaseControl
(speed mm/s, radius mm) with kobuki_core's conversion. Beside the core's ``CoreConfig`` it takes
the Kobuki's own ``KobukiSettings`` (heading source, required firmware major version).
"""

from __future__ import annotations

from ..core import BaseReport, CoreConfig, DriveCore, SafetySensors, SensorSides
from ..link import BasePose
from .feedback import (
    BUMPER_CENTRE,
    BUMPER_LEFT,
    BUMPER_RIGHT,
    CLIFF_CENTRE,
    CLIFF_LEFT,
    CLIFF_RIGHT,
    WHEEL_DROP_LEFT,
    WHEEL_DROP_RIGHT,
    BasicSensorData,
    Feedback,
)
from .kinematics import velocity_to_speed_radius
from .odometry import DiffDriveOdometry
from .settings import KobukiSettings


def _sides(bits: int, right: int, centre: int, left: int) -> SensorSides:
    """The sides of a safety bit field (``centre`` 0 when the sensor has none)."""
    return SensorSides(right=bool(bits & right), centre=bool(bits & centre),
                       left=bool(bits & left), other=bool(bits & ~(right | centre | left)))


def safety_sensors(basic: BasicSensorData) -> SafetySensors:
    """Bumper, cliff and wheel drop of Basic Sensor Data (bits 1 right, 2 centre, 4 left; wheel
    drop 1 right, 2 left)."""
    return SafetySensors(
        bumper=_sides(basic.bumper, BUMPER_RIGHT, BUMPER_CENTRE, BUMPER_LEFT),
        cliff=_sides(basic.cliff, CLIFF_RIGHT, CLIFF_CENTRE, CLIFF_LEFT),
        wheel_drop=_sides(basic.wheel_drop, WHEEL_DROP_RIGHT, 0, WHEEL_DROP_LEFT))


class KobukiDriveCore(DriveCore[DiffDriveOdometry]):
    """A DriveCore fed with Kobuki feedback and answering in BaseControl; ``kobuki`` holds the
    Kobuki's own settings (the odometry's heading source, the firmware it accepts)."""

    def __init__(self, config: CoreConfig | None = None,
                 kobuki: KobukiSettings | None = None) -> None:
        config = config or CoreConfig()
        config.validate()  # before the odometry, whose constructor checks the heading source
        self.kobuki = kobuki or KobukiSettings()
        super().__init__(config, DiffDriveOdometry(heading=self.kobuki.heading))
        self._firmware_verdict = True  # the last firmware check, to report its changes
        self._info_sent = False        # device_info (hardware, firmware, UDID) reported once

    def on_feedback(self, fb: Feedback, now: float) -> BasePose | None:
        """Take one decoded feedback packet; returns the pose to publish (None without
        Basic Sensor Data)."""
        events: list[tuple[str, str]] = []
        firmware_ok = None
        if fb.firmware is not None:
            major = self.kobuki.firmware_major
            firmware_ok = major is None or fb.firmware.major == major
            if firmware_ok != self._firmware_verdict or not self._info_sent:
                events.append(("firmware", f"firmware {fb.firmware}" + (
                    "" if firmware_ok else f": incompatible, major version {major} required")))
            self._firmware_verdict = firmware_ok
        if fb.udid is not None and not self._info_sent:
            self._info_sent = True
            hw = fb.hardware or "?"
            events.append(("device_info", f"hardware {hw} firmware {fb.firmware or '?'} "
                           f"udid {fb.udid.udid0:08x}-{fb.udid.udid1:08x}-{fb.udid.udid2:08x}"))
        b = fb.basic
        step = None if b is None else self.odometry.update(b, fb.inertial)
        return self.on_report(BaseReport(
            problems=tuple(fb.problems), unknown_ids=len(fb.unknown_ids),
            device_events=tuple(events), firmware_ok=firmware_ok,
            safety=None if b is None else safety_sensors(b),
            new_pose=step is not None,
            missed_packets=0 if step is None else step.missed_packets,
            implausible="implausible encoder or timestamp jump ignored"
            if step is not None and step.rejected else ""), now)

    def wire_command(self, now: float) -> tuple[int, int]:
        """BaseControl (speed mm/s, radius mm) to send at ``now``: the core's twist command."""
        return velocity_to_speed_radius(*self.twist_command(now))
