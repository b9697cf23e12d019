"""kobuki_ros's bumper, cliff and wheel-drop state, read from its ROS 2 messages (no rclpy here).

kobuki_ros (``kobuki_node``) reports the three safety sensors in two ways, and ``KobukiSafety``
reads both into the drive core's neutral ``SafetySensors``:

- ``/diagnostics`` (diagnostic_msgs/DiagnosticArray, about 10 Hz: its 100 ms update timer
  calls ``force_update``). diagnostic_updater names each status ``<node name>: <task>``, the
  node's name without its namespace (``kobuki_ros_node: Wall Sensor``), hardware id
  ``Kobuki``. The three tasks and their values:

  ============== ================================ ===================================
  task           summary (level, message)         values (key: value)
  ============== ================================ ===================================
  Wall Sensor    WARN "Wall Hit!" / OK "All right" Left, Center, Right: "YES" / "NO"
  Cliff Sensor   WARN "Cliff Detected!" / OK       Left, Center, Right:
                                                  "Reading: <adc>  Cliff: YES" / "... NO"
  Wheel Drop     WARN "Wheel Drop!" / OK           Left, Right: "YES" / "NO"
  ============== ================================ ===================================

  A status with level WARN or worse but no side reported active (a bit kobuki_ros does not
  name, or values missing) holds the robot as an unplaced (``other``) signal; an OK status with
  a side "YES" holds it too. Each status replaces that sensor's state as a whole.

- ``events/bumper``, ``events/cliff``, ``events/wheel_drop`` (kobuki_ros_interfaces
  BumperEvent, CliffEvent, WheelDropEvent), published on every change: one side of one sensor
  (bumper/sensor 0 left, 1 centre, 2 right; wheel 0 left, 1 right) and its new state
  (1 pressed / cliff / dropped, 0 released / floor / raised). An event changes that side only.

Both update the same state, so whichever arrives first stops the robot; the core then holds
it exactly as the serial backend's bit masks do (``bridge.core``: stop reasons ``bumper``,
``cliff``, ``wheel_drop``, events with the active sides, a fresh command after the release).
"""

from __future__ import annotations

import re
from dataclasses import replace
from typing import Any

from ..core import SafetySensors, SensorSides

#: kobuki_ros's diagnostic task of each safety sensor.
DIAGNOSTIC_TASKS = {"Wall Sensor": "bumper", "Cliff Sensor": "cliff", "Wheel Drop": "wheel_drop"}
#: diagnostic_msgs/DiagnosticStatus levels.
LEVEL_OK, LEVEL_WARN = 0, 1
#: The value keys of the sides, as kobuki_ros writes them.
_SIDE_KEYS = {"Left": "left", "Center": "centre", "Right": "right"}
_CLIFF_VALUE = re.compile(r"Cliff:\s*(YES|NO)\b")
#: The event topics (relative: in the base's namespace) and their sensor.
EVENT_TOPICS = {"bumper": "events/bumper", "cliff": "events/cliff",
                "wheel_drop": "events/wheel_drop"}
#: Sides by the index an event message carries (bumper / cliff sensor / wheel).
_EVENT_SIDES = {"bumper": ("left", "centre", "right"), "cliff": ("left", "centre", "right"),
                "wheel_drop": ("left", "right")}


def _level(raw: Any) -> int:
    """A status level as an int (rclpy gives ``bytes`` of length 1 for the ``byte`` type)."""
    if isinstance(raw, (bytes, bytearray)):
        return raw[0] if raw else 0
    return int(raw)


def _side_active(sensor: str, value: str) -> bool | None:
    """True / False for one side's value, None when the value is not kobuki_ros's form."""
    if sensor == "cliff":
        m = _CLIFF_VALUE.search(value)
        return None if m is None else m.group(1) == "YES"
    v = value.strip().upper()
    return True if v == "YES" else False if v == "NO" else None


def sides_of_status(sensor: str, status: Any) -> SensorSides:
    """The sides of one kobuki_ros safety status (a DiagnosticStatus of ``DIAGNOSTIC_TASKS``)."""
    sides = {"left": False, "centre": False, "right": False}
    for kv in status.values:
        side = _SIDE_KEYS.get(str(kv.key))
        on = None if side is None else _side_active(sensor, str(kv.value))
        if side is not None and on:
            sides[side] = True
    warned = _level(status.level) >= LEVEL_WARN
    return SensorSides(other=warned and not any(sides.values()), **sides)


class KobukiSafety:
    """The newest state of kobuki_ros's three safety sensors (module docstring).

    ``node``: the name prefix of kobuki_ros's diagnostic statuses (its node name, default
    ``kobuki_ros_node``); "" takes a status of any node whose name ends in a task name.
    """

    def __init__(self, node: str = "kobuki_ros_node") -> None:
        self.node = node
        self._state = {"bumper": SensorSides(), "cliff": SensorSides(),
                       "wheel_drop": SensorSides()}
        self.diagnostics = 0      # DiagnosticArrays that held a safety status of our node
        self.events = 0           # event messages taken
        self.bad_events = 0       # event messages with an unknown side or state

    def sensors(self) -> SafetySensors:
        """The current state, for a ``BaseReport``."""
        s = self._state
        return SafetySensors(bumper=s["bumper"], cliff=s["cliff"], wheel_drop=s["wheel_drop"])

    def _sensor_of(self, name: str) -> str | None:
        node, sep, task = str(name).rpartition(": ")
        if not sep or task not in DIAGNOSTIC_TASKS:
            return None
        if self.node and node.lstrip("/") != self.node.lstrip("/"):
            return None
        return DIAGNOSTIC_TASKS[task]

    def on_diagnostics(self, array: Any) -> bool:
        """Take a DiagnosticArray; True when it held a safety status of kobuki_ros."""
        seen = False
        for status in array.status:
            sensor = self._sensor_of(status.name)
            if sensor is None:
                continue
            seen = True
            self._state[sensor] = sides_of_status(sensor, status)
        if seen:
            self.diagnostics += 1
        return seen

    def on_event(self, sensor: str, index: int, state: int) -> bool:
        """Take one event of ``sensor`` ("bumper", "cliff", "wheel_drop"): the side's index and
        its new state (non-zero: active); False (counted) for an unknown side or state."""
        sides = _EVENT_SIDES[sensor]
        if not (0 <= int(index) < len(sides)) or int(state) not in (0, 1):
            self.bad_events += 1
            return False
        self.events += 1
        self._state[sensor] = replace(self._state[sensor], **{sides[int(index)]: bool(state)})
        return True
