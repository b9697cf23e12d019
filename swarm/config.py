"""Agent process configuration (``swarm agent --config FILE``): TOML, validated, frozen.

The format is documented in docs/protocol.md. ``parse_agent_config`` is pure; ``load_agent_config``
reads the file. Every error is a ``ConfigError`` naming the key, e.g.
``timeouts.pose_s: must be a number > 0, got -1``.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .keys import check_fleet
from .transport import ZenohSettings

WEIGHT_LAWS = ("paper", "pierson")
#: The estimators' names (``swarm.estimation.registry.ESTIMATOR_NAMES``; a test keeps them
#: equal). Spelled out here so that reading a config does not import the numeric kernels: the
#: bridge parses its Zenoh table with this module.
ESTIMATOR_NAMES = ("hnn", "base", "explicit")


class ConfigError(ValueError):
    """A broken agent configuration; the message names the key."""


@dataclass(frozen=True)
class AgentConfig:
    """What one agent process needs besides its scenario (see docs/protocol.md)."""

    fleet: str
    robot: int
    scenario: str
    estimator: str = "hnn"
    weight_law: str = "paper"
    initial_weight: float = 0.0
    control_hz: float | None = None
    time_scale: float = 1.0
    start_time: float | None = None
    start_file: str | None = None
    status_hz: float = 1.0
    tick_phase: float | None = None
    neighbour_timeout_s: float = 1.0
    pose_timeout_s: float = 0.5
    emulate_network: bool = False
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    base_dir: str = "."

    def scenario_ref(self) -> str:
        """The scenario as a bundled name or a path resolved against the config's folder."""
        p = Path(self.scenario)
        if p.suffix == ".toml" and not p.is_absolute():
            return str(Path(self.base_dir) / p)
        return self.scenario


_TOP = {"fleet", "robot", "scenario", "estimator", "weight_law", "initial_weight", "control_hz",
        "time_scale", "start_time", "start_file", "status_hz", "tick_phase", "emulate_network",
        "timeouts", "zenoh"}
_TIMEOUTS = {"neighbour_s", "pose_s"}
_ZENOH = {"mode", "listen", "connect", "multicast", "multicast_interface", "lease_ms",
          "config_file"}


def _unknown(table: Mapping, allowed: set[str], parent: str) -> None:
    for key in table:
        if key not in allowed:
            where = f"{parent}.{key}" if parent else str(key)
            raise ConfigError(f"{where}: unknown key (allowed: {', '.join(sorted(allowed))})")


def _num(table: Mapping, key: str, path: str, default: float | None, *, gt: float | None = None,
         ge: float | None = None) -> float | None:
    if key not in table:
        return default
    v = table[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
            or (gt is not None and not v > gt) or (ge is not None and not v >= ge):
        bound = f" > {gt:g}" if gt is not None else (f" >= {ge:g}" if ge is not None else "")
        raise ConfigError(f"{path}: must be a finite number{bound}, got {v!r}")
    return float(v)


def _str(table: Mapping, key: str, path: str, default: str | None = None) -> str | None:
    if key not in table:
        return default
    v = table[key]
    if not isinstance(v, str) or not v:
        raise ConfigError(f"{path}: must be a non-empty string, got {v!r}")
    return v


def _strings(table: Mapping, key: str, path: str) -> tuple[str, ...]:
    v = table.get(key, [])
    if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
        raise ConfigError(f"{path}: must be a list of strings, got {v!r}")
    return tuple(v)


def parse_agent_config(data: Mapping[str, Any], robot: int | None = None,
                       base_dir: str | Path = ".") -> AgentConfig:
    """Validate a config mapping; ``robot`` (from ``--id``) overrides the file's ``robot``."""
    if not isinstance(data, Mapping):
        raise ConfigError("config: must be a table")
    _unknown(data, _TOP, "")
    try:
        fleet = check_fleet(data.get("fleet", ""))
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    rid = robot if robot is not None else data.get("robot")
    if isinstance(rid, bool) or not isinstance(rid, int) or rid < 0:
        raise ConfigError(f"robot: must be an integer id >= 0 (in the file or --id), got {rid!r}")
    scenario = _str(data, "scenario", "scenario")
    if scenario is None:
        raise ConfigError("scenario: missing required key (a bundled name or a .toml path)")
    estimator = _str(data, "estimator", "estimator", "hnn")
    if estimator not in ESTIMATOR_NAMES:
        raise ConfigError(f"estimator: {estimator!r} is not one of {', '.join(ESTIMATOR_NAMES)}")
    law = _str(data, "weight_law", "weight_law", "paper")
    if law not in WEIGHT_LAWS:
        raise ConfigError(f"weight_law: {law!r} is not one of {', '.join(WEIGHT_LAWS)}")
    emulate = data.get("emulate_network", False)
    if not isinstance(emulate, bool):
        raise ConfigError(f"emulate_network: must be true or false, got {emulate!r}")
    timeouts = data.get("timeouts", {})
    if not isinstance(timeouts, Mapping):
        raise ConfigError("timeouts: must be a table")
    _unknown(timeouts, _TIMEOUTS, "timeouts")
    zt = data.get("zenoh", {})
    if not isinstance(zt, Mapping):
        raise ConfigError("zenoh: must be a table")
    _unknown(zt, _ZENOH, "zenoh")
    multicast = zt.get("multicast", False)
    if not isinstance(multicast, bool):
        raise ConfigError(f"zenoh.multicast: must be true or false, got {multicast!r}")
    lease = zt.get("lease_ms", 2000)
    if isinstance(lease, bool) or not isinstance(lease, int):
        raise ConfigError(f"zenoh.lease_ms: must be an integer, got {lease!r}")
    cfg_file = _str(zt, "config_file", "zenoh.config_file")
    if cfg_file is not None and not Path(cfg_file).is_absolute():
        cfg_file = str(Path(base_dir) / cfg_file)
    try:
        z = ZenohSettings(mode=_str(zt, "mode", "zenoh.mode", "peer"),
                          listen=_strings(zt, "listen", "zenoh.listen"),
                          connect=_strings(zt, "connect", "zenoh.connect"),
                          multicast=multicast,
                          multicast_interface=_str(zt, "multicast_interface",
                                                   "zenoh.multicast_interface", "auto"),
                          lease_ms=lease, config_file=cfg_file)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    start_file = _str(data, "start_file", "start_file")
    if start_file is not None and not Path(start_file).is_absolute():
        start_file = str(Path(base_dir) / start_file)
    if start_file is not None and "start_time" in data:
        raise ConfigError("start_file: give either start_time or start_file, not both")
    return AgentConfig(
        fleet=fleet, start_file=start_file, robot=rid, scenario=scenario, estimator=estimator, weight_law=law,
        initial_weight=_num(data, "initial_weight", "initial_weight", 0.0),
        control_hz=_num(data, "control_hz", "control_hz", None, gt=0.0),
        time_scale=_num(data, "time_scale", "time_scale", 1.0, gt=0.0),
        start_time=_num(data, "start_time", "start_time", None, ge=0.0),
        status_hz=_num(data, "status_hz", "status_hz", 1.0, gt=0.0),
        tick_phase=_phase(data),
        neighbour_timeout_s=_num(timeouts, "neighbour_s", "timeouts.neighbour_s", 1.0, gt=0.0),
        pose_timeout_s=_num(timeouts, "pose_s", "timeouts.pose_s", 0.5, gt=0.0),
        emulate_network=emulate, zenoh=z, base_dir=str(base_dir))


def _phase(data: Mapping) -> float | None:
    phase = _num(data, "tick_phase", "tick_phase", None, ge=0.0)
    if phase is not None and phase >= 1.0:
        raise ConfigError(f"tick_phase: a fraction of the control period in [0, 1), got {phase!r}")
    return phase


def load_agent_config(path: str | Path, robot: int | None = None) -> AgentConfig:
    """Read and validate the agent config at ``path``."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such config file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: cannot read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: invalid TOML: {exc}") from None
    try:
        return parse_agent_config(data, robot, p.parent)
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from None
