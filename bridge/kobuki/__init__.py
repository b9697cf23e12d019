"""Kobuki (Turtlebot 2 base) serial protocol, driver, odometry and emulator.

Layering, one job per module: ``settings`` (the Kobuki-only settings: heading source, firmware
major version), ``framing`` (packets and checksum), ``finder`` (resynchronising stream parser),
``commands`` and ``feedback`` (every sub-payload), ``kinematics`` ((v, omega) to (speed,
radius)), ``odometry`` (diff drive with 16-bit wraparound and gyro heading), ``drive_core`` (the
backend-independent ``bridge.core`` fed with feedback, answering in BaseControl), ``driver``
(pyserial link with reconnect), ``backend`` (the ``swarm-bridge kobuki`` process), ``model``,
``faults`` and ``emulator`` (the fake base on a pty).
"""

from .commands import encode_base_control
from .finder import PacketFinder
from .kinematics import velocity_to_speed_radius

__all__ = ["PacketFinder", "encode_base_control", "velocity_to_speed_radius",
           # modules
           "backend", "commands", "drive_core", "driver", "emulator", "faults", "feedback",
           "finder", "framing", "kinematics", "model", "odometry", "settings"]
