"""Settings of ``bridge kobuki``: defaults, a TOML file (``--config``), command-line overrides.

The file holds flat keys, at top level or under a ``[kobuki]`` table, e.g.::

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

Unknown keys and wrong types are errors with the key named.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from .core import CoreConfig
from .kobuki.limiter import LimiterConfig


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


def load_config(path: str | Path | None, overrides: dict | None = None) -> BridgeConfig:
    """Defaults, then the TOML file at ``path`` (if any), then ``overrides`` (None = unset)."""
    cfg = BridgeConfig(core=CoreConfig(limiter=LimiterConfig()))
    if path is not None:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
        if "kobuki" in data and isinstance(data["kobuki"], dict):
            top = {k: v for k, v in data.items() if k != "kobuki"}
            data = {**top, **data["kobuki"]}
        try:
            apply_settings(cfg, data)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None
    if overrides:
        apply_settings(cfg, overrides)
    return cfg
