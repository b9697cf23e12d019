"""Settings of ``swarm-bridge``: defaults, a TOML file (``--config``), command-line overrides.

The file (as ``deploy render`` writes it) holds the robot's identity and Zenoh settings at the
top, and each backend's settings in its own table::

    fleet = "lab"                # key namespace (docs/protocol.md)
    robot = 1                    # optional; --robot overrides it
    status_hz = 1.0              # drive_status rate (Hz)
    fix_max_age_s = 1.0          # fixes on swarm/F/N/fix older (by their send time) are rejected

    [zenoh]                      # parsed exactly like the agent's [zenoh] (swarm/config.py)
    config_file = "zenoh-bridge.json5"   # or listen / connect / mode / multicast / lease_ms

    [kobuki]                     # swarm-bridge kobuki
    device = "/dev/kobuki"
    command_timeout_s = 0.5      # watchdog (s)
    max_v = 0.7                  # m/s
    max_omega = 3.14159          # rad/s
    accel_limit = false          # kobuki_core's limiter, with the four limits below
    linear_accel = 0.5           # m/s^2
    angular_accel = 3.5          # rad/s^2
    linear_decel = 0.6
    angular_decel = 4.2
    r0 = 0.05                    # m, floor of the uncertainty radius
    drift_per_m = 0.02           # m of radius per m travelled
    r_max = 1.0                  # m
    initial_pose = [0.0, 0.0, 0.0]   # x m, y m, theta rad
    heading = "gyro"             # or "encoders"
    stop_on_bumper = true
    stop_on_cliff = true
    stop_on_wheel_drop = true
    firmware_major = 1           # -1 accepts any firmware
    stall_timeout_s = 0.1
    reconnect_interval_s = 1.0

    [ros2]                       # swarm-bridge ros2: the same drive keys (command_timeout_s, max_v,
    namespace = "tb5"            # max_omega, accel_limit and its limits, r0, drift_per_m,
    command_topic = "commands/velocity"  # r_max, initial_pose), and its own below
    odom_topic = "odom"
    resend_hz = 20.0             # the current twist is re-published at this rate
    odom_timeout_s = 0.5         # no odometry for this long: device trouble, stop
    diagnostics_topic = "/diagnostics"   # kobuki_ros's bumper/cliff/wheel-drop state ("" = off)
    diagnostics_node = "kobuki_ros_node" # the name prefix of its statuses
    safety_events = true         # also events/bumper, cliff, wheel_drop (kobuki_ros_interfaces)
    stop_on_bumper = true        # and stop_on_cliff, stop_on_wheel_drop
    fix_topic = "amcl_pose"      # position fixes ("" = none; bridge.ros2.fixes)
    fix_type = "pose_with_covariance"    # or "pose" (geometry_msgs/PoseStamped)
    fix_frame = "map"            # the header.frame_id required ("" = any)
    fix_k_sigma = 3.0            # radius = k * sqrt(largest eigenvalue of the xy covariance)
    fix_radius = 0.0             # m, the radius's floor (the radius of a PoseStamped fix)
    fix_max_age_s = 0.5          # older fixes (by header.stamp) are rejected
    fix_origin = [0.0, 0.0, 0.0] # the fix frame's pose in the workspace frame

The drive keys fill the backend-independent ``CoreConfig`` (``bridge.core``); the Kobuki-only
``heading`` and ``firmware_major`` fill ``KobukiSettings`` (``bridge.kobuki.settings``), which
only ``swarm-bridge kobuki`` has. Flat drive keys at the top level (the older layout) are still read,
under the backend's table.
Unknown keys and wrong types are ``BridgeConfigError`` (:mod:`swarm.validation`, a ValueError)
naming the key and the file.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from swarm.transport import ZenohSettings
from swarm.validation import (
    BridgeConfigError,
    as_config_error,
    boolean,
    check_keys,
    choice,
    errors_as,
    fail,
    get,
    number,
    read_toml,
    string,
    table,
    vector,
)

from .acceleration_limiter import LimiterConfig
from .core import CoreConfig
from .kobuki.settings import HEADING_SOURCES, KobukiSettings

BACKENDS = ("kobuki", "ros2")
_IDENTITY_KEYS = ("fleet", "robot", "status_hz", "fix_max_age_s", "zenoh")


@dataclass(frozen=True)
class Identity:
    """Who the bridge is on the fleet's network: fleet, robot id, Zenoh settings, status rate."""

    fleet: str
    robot: int
    zenoh: ZenohSettings
    status_hz: float = 1.0
    fix_max_age_s: float = 1.0  # fixes on swarm/F/N/fix sent longer ago (or ahead) are rejected


@dataclass
class Ros2Config:
    """Everything ``swarm-bridge ros2`` needs besides the link."""

    core: CoreConfig = field(default_factory=CoreConfig)
    namespace: str = ""
    command_topic: str = "commands/velocity"
    odom_topic: str = "odom"
    resend_hz: float = 20.0
    odom_timeout_s: float = 0.5
    tick_s: float = 0.01
    # safety sensors (bridge.ros2.safety): kobuki_ros's diagnostics ("" = not read), the name
    # prefix of its statuses (its node name), and its event topics when their messages import
    diagnostics_topic: str = "/diagnostics"
    diagnostics_node: str = "kobuki_ros_node"
    safety_events: bool = True
    # position fixes from ROS (bridge.ros2.fixes): topic ("" = none), message type, required
    # frame ("" = any), k of the k-sigma radius, radius floor (m), maximum age (s), and the pose
    # of the fix frame in the workspace frame (x m, y m, theta rad)
    fix_topic: str = ""
    fix_type: str = "pose_with_covariance"
    fix_frame: str = "map"
    fix_k_sigma: float = 3.0
    fix_radius: float = 0.0
    fix_max_age_s: float = 0.5
    fix_origin: tuple[float, float, float] = (0.0, 0.0, 0.0)


#: Message types of ``Ros2Config.fix_type``.
FIX_TYPES = ("pose_with_covariance", "pose")


@dataclass
class BridgeConfig:
    """Everything ``swarm-bridge kobuki`` needs besides the link."""

    device: str = "/dev/kobuki"
    core: CoreConfig = field(default_factory=CoreConfig)
    kobuki: KobukiSettings = field(default_factory=KobukiSettings)
    stall_timeout_s: float = 0.1
    reconnect_interval_s: float = 1.0
    tick_s: float = 0.01


#: The drive settings below that take infinity (``max_v = inf``: no limit) say so; NaN is
#: refused everywhere (swarm.validation's policy).
_UNBOUNDED: dict[str, Any] = {"allow_inf": True}
_TEXT: dict[str, Any] = {"nonempty": False}

#: Each flat setting: its reader and the reader's options.
_CORE_KEYS: dict[str, tuple[Callable[..., Any], dict[str, Any]]] = {
    "command_timeout_s": (number, {"gt": 0.0, **_UNBOUNDED}), "max_v": (number, {"gt": 0.0, **_UNBOUNDED}),
    "max_omega": (number, {"gt": 0.0, **_UNBOUNDED}), "accel_limit": (boolean, {}),
    "r0": (number, {"ge": 0.0, **_UNBOUNDED}), "drift_per_m": (number, {"ge": 0.0, **_UNBOUNDED}),
    "r_max": (number, _UNBOUNDED),
    "stop_on_bumper": (boolean, {}), "stop_on_cliff": (boolean, {}), "stop_on_wheel_drop": (boolean, {})}
_LIMITER_KEYS: dict[str, tuple[Callable[..., Any], dict[str, Any]]] = {
    "linear_accel": (number, _UNBOUNDED), "angular_accel": (number, _UNBOUNDED),
    "linear_decel": (number, _UNBOUNDED), "angular_decel": (number, _UNBOUNDED)}
_TOP_KEYS: dict[str, tuple[Callable[..., Any], dict[str, Any]]] = {
    "device": (string, _TEXT), "stall_timeout_s": (number, {"gt": 0.0}),
    "reconnect_interval_s": (number, {"gt": 0.0, **_UNBOUNDED}), "tick_s": (number, {"gt": 0.0, **_UNBOUNDED})}


def _firmware_major(value: Any, key: str) -> int | None:
    """A required firmware major version; a number < 0 (even -inf) accepts any (None)."""
    v = number(value, key, allow_inf=True)
    if v >= 0 and math.isinf(v):
        fail(key, f"must be a finite number or < 0, got {value!r}")
    return None if v < 0 else int(v)


#: The Kobuki-only settings (KobukiSettings).
_KOBUKI_SETTINGS_KEYS: dict[str, tuple[Callable[..., Any], dict[str, Any]]] = {
    "heading": (choice, {"choices": HEADING_SOURCES}), "firmware_major": (_firmware_major, {})}
_KOBUKI_KEYS = {*_TOP_KEYS, *_CORE_KEYS, *_LIMITER_KEYS, "initial_pose", *_KOBUKI_SETTINGS_KEYS}


def _read(key: str, value: Any, spec: tuple[Callable[..., Any], dict[str, Any]]) -> Any:
    read, options = spec
    return read(value, key, **options)


def _set_drive(core: CoreConfig, key: str, value: Any) -> None:
    """One drive-core setting of either backend (a key of ``_CORE_KEYS`` or ``_LIMITER_KEYS``,
    or ``initial_pose``) into ``core``."""
    if key in _CORE_KEYS:
        setattr(core, key, _read(key, value, _CORE_KEYS[key]))
    elif key in _LIMITER_KEYS:
        setattr(core.limiter, key, _read(key, value, _LIMITER_KEYS[key]))
    else:  # initial_pose
        x, y, theta = vector(value, key, 3, form="[x, y, theta]")
        core.initial_pose = (x, y, theta)


def _validate_core(cfg: CoreConfig) -> None:
    try:
        cfg.validate()
    except ValueError as exc:
        raise as_config_error(exc) from None


@errors_as(BridgeConfigError)
def apply_settings(cfg: BridgeConfig, values: dict) -> BridgeConfig:
    """Apply flat ``key: value`` settings to ``cfg`` (in place; returns it); a BridgeConfigError
    names the key."""
    values = {k: v for k, v in values.items() if v is not None}
    check_keys(values, "", optional=_KOBUKI_KEYS)
    for key, value in values.items():
        if key in _TOP_KEYS:
            setattr(cfg, key, _read(key, value, _TOP_KEYS[key]))
        elif key in _KOBUKI_SETTINGS_KEYS:
            setattr(cfg.kobuki, key, _read(key, value, _KOBUKI_SETTINGS_KEYS[key]))
        else:
            _set_drive(cfg.core, key, value)
    _validate_core(cfg.core)  # what involves two settings (r_max >= r0)
    return cfg


_ROS2_DRIVE_KEYS = {"command_timeout_s", "max_v", "max_omega", "accel_limit", "r0",
                    "drift_per_m", "r_max", "initial_pose", "stop_on_bumper", "stop_on_cliff",
                    "stop_on_wheel_drop", *_LIMITER_KEYS}
_ROS2_KEYS: dict[str, tuple[Callable[..., Any], dict[str, Any]]] = {
    "namespace": (string, _TEXT), "command_topic": (string, _TEXT), "odom_topic": (string, _TEXT),
    "resend_hz": (number, {"gt": 0.0}), "odom_timeout_s": (number, {"gt": 0.0}),
    "tick_s": (number, {"gt": 0.0, **_UNBOUNDED}),
    "diagnostics_topic": (string, _TEXT), "diagnostics_node": (string, _TEXT),
    "safety_events": (boolean, {}),
    "fix_topic": (string, _TEXT), "fix_type": (choice, {"choices": FIX_TYPES}),
    "fix_frame": (string, _TEXT), "fix_k_sigma": (number, {"gt": 0.0}),
    "fix_radius": (number, {"ge": 0.0}), "fix_max_age_s": (number, {"gt": 0.0}),
    "fix_origin": (lambda v, key: vector(v, key, 3, form="[x, y, theta]"), {})}


@errors_as(BridgeConfigError)
def apply_ros2_settings(cfg: Ros2Config, values: dict) -> Ros2Config:
    """Apply flat ``key: value`` settings of ``swarm-bridge ros2`` to ``cfg`` (in place; returns it); a
    BridgeConfigError names the key."""
    values = {k: v for k, v in values.items() if v is not None}
    check_keys(values, "", optional={*_ROS2_KEYS, *_ROS2_DRIVE_KEYS})
    drive = {}
    for key, value in values.items():
        if key in _ROS2_KEYS:
            setattr(cfg, key, _read(key, value, _ROS2_KEYS[key]))
        else:
            drive[key] = value
    for key, value in drive.items():
        _set_drive(cfg.core, key, value)
    _validate_core(cfg.core)
    for name in ("command_topic", "odom_topic"):
        if not getattr(cfg, name).strip("/"):
            fail(name, "must be a topic name")
    return cfg


def read_file(path: str | Path | None) -> dict:
    """The TOML mapping at ``path`` ({} for None); a BridgeConfigError naming the file."""
    if path is None:
        return {}
    return read_toml(path, BridgeConfigError)


def _backend_table(data: dict, backend: str) -> dict:
    """The flat settings of ``backend``: top-level drive keys, then its own table over them."""
    flat = {k: v for k, v in data.items() if k not in _IDENTITY_KEYS and k not in BACKENDS}
    own = get(data, backend, table, {})
    for other in BACKENDS:
        if other != backend and other in data:
            table(data[other], other)
    return {**flat, **own}


def _load(cfg, apply, backend: str, path: str | Path | None, overrides: dict | None):
    """``cfg`` with the file's ``[backend]`` table (and flat top-level keys), then ``overrides``."""
    if path is not None:
        data = read_file(path)
        with errors_as(BridgeConfigError, path):
            apply(cfg, _backend_table(data, backend))
    if overrides:
        apply(cfg, overrides)
    return cfg


def load_config(path: str | Path | None, overrides: dict | None = None) -> BridgeConfig:
    """``swarm-bridge kobuki``: defaults, then the file at ``path`` (if any; its ``[kobuki]`` table
    and flat top-level keys), then ``overrides`` (None = unset)."""
    return _load(BridgeConfig(core=CoreConfig(limiter=LimiterConfig())), apply_settings,
                 "kobuki", path, overrides)


def load_ros2_config(path: str | Path | None, overrides: dict | None = None) -> Ros2Config:
    """``swarm-bridge ros2``: defaults, then the file's ``[ros2]`` table (and flat top-level keys),
    then ``overrides`` (None = unset)."""
    return _load(Ros2Config(core=CoreConfig(limiter=LimiterConfig())), apply_ros2_settings,
                 "ros2", path, overrides)


def load_identity(path: str | Path | None, robot: int | None = None,
                  fleet: str | None = None) -> Identity:
    """Fleet, robot and Zenoh settings from the file at ``path`` (``robot`` and ``fleet``
    override it). The ``[zenoh]`` table goes through the agent's own parser
    (``swarm.config.parse_agent_config``), so both processes read it the same way, with a
    relative ``config_file`` resolved against the file's folder."""
    from swarm.config import parse_agent_config

    data = read_file(path)
    with errors_as(BridgeConfigError, path):
        fleet = fleet if fleet is not None else data.get("fleet")
        if fleet is None:
            fail("fleet", "missing (in the config file or --fleet)")
        status_hz = get(data, "status_hz", number, 1.0, gt=0.0, le=50.0)
        fix_max_age_s = get(data, "fix_max_age_s", number, 1.0, gt=0.0)
        probe = {"fleet": fleet, "scenario": "-", "zenoh": data.get("zenoh", {})}
        if "robot" in data:
            probe["robot"] = data["robot"]
        base = Path(path).parent if path is not None else Path(".")
        agent_like = parse_agent_config(probe, robot, base)
    return Identity(agent_like.fleet, agent_like.robot, agent_like.zenoh, float(status_hz),
                    float(fix_max_age_s))
