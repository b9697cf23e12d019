"""The settings only the Kobuki has: its odometry's heading source and the firmware it accepts.

``KobukiDriveCore`` takes them beside the backend-independent ``bridge.core.CoreConfig``;
``bridge.config`` fills them from the ``heading`` and ``firmware_major`` keys of the
``[kobuki]`` table (and ``swarm-bridge kobuki --heading``). The ROS 2 backend has neither.
"""

from __future__ import annotations

from dataclasses import dataclass

#: Where the odometry's heading comes from: the gyro's angle, or the wheel encoders.
HEADING_SOURCES = ("gyro", "encoders")


@dataclass
class KobukiSettings:
    """The Kobuki's own drive settings."""

    heading: str = "gyro"           # heading source of the odometry, one of HEADING_SOURCES
    firmware_major: int | None = 1  # required firmware major version, None = any
