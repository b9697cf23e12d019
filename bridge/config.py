"""Settings of ``bridge``: defaults, a TOML file (``--config``), command-line overrides.

The file (as ``deploy render`` writes it) holds the robot's identity and Zenoh settings at the
top, and each backend's settings in its own table::

    fleet = "lab"                # key namespace (docs/protocol.md)
    robot = 1                    # optional; --robot overrides it
    status_hz = 1.0              # drive_status rate (Hz)

    [zenoh]                      # parsed exactly like the agent's [zenoh] (swarm/config.py)
    config_file = "zenoh-bridge.json5"   # or listen / connect / mode / multicast / lease_ms

    [kobuki]                     # bridge kobuki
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

    [ros2]                       # bridge ros2: the same drive keys (command_timeout_s, max_v,
    namespace = "tb5"            # max_omega, accel_limit and its limits, r0, drift_per_m,
    command_topic = "commands/velocity"  # r_max, initial_pose), and its own below
    odom_topic = "odom"
    resend_hz = 20.0             # the current twist is re-published at this rate
    odom_timeout_s = 0.5         # no odometry for this long: device trouble, stop

Flat drive keys at the top level (the older layout) are still read, under the backend's table.
Unknown keys and wrong types are errors with the key named.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from swarm.transport import ZenohSettings

from .acceleration_limiter import LimiterConfig
from .core import CoreConfig

BACKENDS = ("kobuki", "ros2")
_IDENTITY_KEYS = ("fleet", "robot", "status_hz", "zenoh")


@dataclass(frozen=True)
class Identity:
    """Who the bridge is on the fleet's network: fleet, robot id, Zenoh settings, status rate."""

    fleet: str
    robot: int
    zenoh: ZenohSettings
    status_hz: float = 1.0


@dataclass
class Ros2Config:
    """Everything ``bridge ros2`` needs besides the link."""

    core: CoreConfig = field(default_factory=CoreConfig)
    namespace: str = ""
    command_topic: str = "commands/velocity"
    odom_topic: str = "odom"
    resend_hz: float = 20.0
    odom_timeout_s: float = 0.5
    tick_s: float = 0.01


@dataclass
class BridgeConfig:
    """Everything ``bridge kobuki`` needs besides the link."""

    device: str = "/dev/kobuki"
    core: CoreConfig = field(default_factory=CoreConfig)
    stall_timeout_s: float = 0.1
    reconnect_interval_s: float = 1.0
    tick_s: float = 0.01


_CORE_KEYS = {"command_timeout_s": float, "max_v": float, "max_omega": float,
              "accel_limit": bool, "r0": float, "drift_per_m": float, "r_max": float,
              "heading": str, "stop_on_bumper": bool, "stop_on_cliff": bool,
              "stop_on_wheel_drop": bool}
_LIMITER_KEYS = {"linear_accel": float, "angular_accel": float, "linear_decel": float,
                 "angular_decel": float}
_TOP_KEYS = {"device": str, "stall_timeout_s": float, "reconnect_interval_s": float,
             "tick_s": float}


def _typed(key: str, value, kind):
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{key} must be a number, got {value!r}")
        return float(value)
    if not isinstance(value, kind):
        raise ValueError(f"{key} must be a {kind.__name__}, got {value!r}")
    return value


def apply_settings(cfg: BridgeConfig, values: dict) -> BridgeConfig:
    """Apply flat ``key: value`` settings to ``cfg`` (in place; returns it)."""
    for key, value in values.items():
        if value is None:
            continue
        if key in _TOP_KEYS:
            setattr(cfg, key, _typed(key, value, _TOP_KEYS[key]))
        elif key in _CORE_KEYS:
            setattr(cfg.core, key, _typed(key, value, _CORE_KEYS[key]))
        elif key in _LIMITER_KEYS:
            setattr(cfg.core.limiter, key, _typed(key, value, _LIMITER_KEYS[key]))
        elif key == "initial_pose":
            if not isinstance(value, (list, tuple)) or len(value) != 3:
                raise ValueError(f"initial_pose must be [x, y, theta], got {value!r}")
            cfg.core.initial_pose = tuple(_typed(key, v, float) for v in value)
        elif key == "firmware_major":
            v = _typed(key, value, float)
            cfg.core.firmware_major = None if v < 0 else int(v)
        else:
            raise ValueError(f"unknown setting {key!r}")
    cfg.core.validate()
    if not (cfg.stall_timeout_s > 0 and cfg.reconnect_interval_s > 0 and cfg.tick_s > 0):
        raise ValueError("stall_timeout_s, reconnect_interval_s and tick_s must be > 0")
    if math.isinf(cfg.stall_timeout_s):
        raise ValueError("stall_timeout_s must be finite")
    return cfg


_ROS2_DRIVE_KEYS = {"command_timeout_s", "max_v", "max_omega", "accel_limit", "r0",
                    "drift_per_m", "r_max", "initial_pose", *_LIMITER_KEYS}
_ROS2_KEYS = {"namespace": str, "command_topic": str, "odom_topic": str, "resend_hz": float,
              "odom_timeout_s": float, "tick_s": float}


def apply_ros2_settings(cfg: Ros2Config, values: dict) -> Ros2Config:
    """Apply flat ``key: value`` settings of ``bridge ros2`` to ``cfg`` (in place; returns it)."""
    drive = {}
    for key, value in values.items():
        if value is None:
            continue
        if key in _ROS2_KEYS:
            setattr(cfg, key, _typed(key, value, _ROS2_KEYS[key]))
        elif key in _ROS2_DRIVE_KEYS:
            drive[key] = value
        else:
            raise ValueError(f"unknown setting {key!r}")
    probe = BridgeConfig(core=cfg.core)
    apply_settings(probe, drive)
    for name in ("command_topic", "odom_topic"):
        if not getattr(cfg, name).strip("/"):
            raise ValueError(f"{name} must be a topic name")
    if not (cfg.resend_hz > 0 and cfg.odom_timeout_s > 0 and cfg.tick_s > 0):
        raise ValueError("resend_hz, odom_timeout_s and tick_s must be > 0")
    if math.isinf(cfg.odom_timeout_s) or math.isinf(cfg.resend_hz):
        raise ValueError("resend_hz and odom_timeout_s must be finite")
    return cfg


def read_file(path: str | Path | None) -> dict:
    """The TOML mapping at ``path`` ({} for None); OSError or ValueError naming the file."""
    if path is None:
        return {}
    with open(path, "rb") as fh:
        try:
            return tomllib.load(fh)
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"{path}: invalid TOML: {exc}") from None


def _backend_table(data: dict, backend: str, path) -> dict:
    """The flat settings of ``backend``: top-level drive keys, then its own table over them."""
    flat = {k: v for k, v in data.items() if k not in _IDENTITY_KEYS and k not in BACKENDS}
    table = data.get(backend, {})
    if not isinstance(table, dict):
        raise ValueError(f"{path}: [{backend}] must be a table")
    for other in BACKENDS:
        if other != backend and other in data and not isinstance(data[other], dict):
            raise ValueError(f"{path}: [{other}] must be a table")
    return {**flat, **table}


def _load(cfg, apply, table: str, path: str | Path | None, overrides: dict | None):
    """``cfg`` with the file's ``[table]`` (and flat top-level keys), then ``overrides``."""
    if path is not None:
        data = _backend_table(read_file(path), table, path)
        try:
            apply(cfg, data)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None
    if overrides:
        apply(cfg, overrides)
    return cfg


def load_config(path: str | Path | None, overrides: dict | None = None) -> BridgeConfig:
    """``bridge kobuki``: defaults, then the file at ``path`` (if any; its ``[kobuki]`` table
    and flat top-level keys), then ``overrides`` (None = unset)."""
    return _load(BridgeConfig(core=CoreConfig(limiter=LimiterConfig())), apply_settings,
                 "kobuki", path, overrides)


def load_ros2_config(path: str | Path | None, overrides: dict | None = None) -> Ros2Config:
    """``bridge ros2``: defaults, then the file's ``[ros2]`` table (and flat top-level keys),
    then ``overrides`` (None = unset)."""
    return _load(Ros2Config(core=CoreConfig(limiter=LimiterConfig())), apply_ros2_settings,
                 "ros2", path, overrides)


def load_identity(path: str | Path | None, robot: int | None = None,
                  fleet: str | None = None) -> Identity:
    """Fleet, robot and Zenoh settings from the file at ``path`` (``robot`` and ``fleet``
    override it). The ``[zenoh]`` table goes through the agent's own parser
    (``swarm.config.parse_agent_config``), so both processes read it the same way, with a
    relative ``config_file`` resolved against the file's folder."""
    from swarm.config import ConfigError, parse_agent_config

    data = read_file(path)
    where = f"{path}: " if path is not None else ""
    fleet = fleet if fleet is not None else data.get("fleet")
    if fleet is None:
        raise ValueError(f"{where}fleet: missing (in the config file or --fleet)")
    status_hz = data.get("status_hz", 1.0)
    if isinstance(status_hz, bool) or not isinstance(status_hz, (int, float)) \
            or not (0 < status_hz <= 50):
        raise ValueError(f"{where}status_hz: must be a number in (0, 50], got {status_hz!r}")
    probe = {"fleet": fleet, "scenario": "-", "zenoh": data.get("zenoh", {})}
    if "robot" in data:
        probe["robot"] = data["robot"]
    base = Path(path).parent if path is not None else Path(".")
    try:
        agent_like = parse_agent_config(probe, robot, base)
    except ConfigError as exc:
        raise ValueError(f"{where}{exc}") from None
    return Identity(agent_like.fleet, agent_like.robot, agent_like.zenoh, float(status_hz))
