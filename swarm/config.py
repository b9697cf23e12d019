"""Agent process configuration (``swarm agent --config FILE``): TOML, validated, frozen.

The format is documented in docs/protocol.md. ``parse_agent_config`` is pure; ``load_agent_config``
reads the file. Every error is an ``AgentConfigError`` (a ``ConfigError``, both from
:mod:`swarm.validation`, the readers' module) naming the key, e.g.
``timeouts.pose_s: must be > 0, got -1``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .keys import check_fleet
from .transport import ZenohSettings
from .validation import (
    AgentConfigError,
    ConfigError,
    as_config_error,
    boolean,
    check_keys,
    choice,
    errors_as,
    fail,
    get,
    integer,
    number,
    read_toml,
    string,
    strings,
    table,
)

__all__ = ["DEFAULT_ESTIMATOR", "ESTIMATOR_NAMES", "WEIGHT_LAWS", "AgentConfig", "AgentConfigError",
           "ConfigError", "load_agent_config", "parse_agent_config"]

WEIGHT_LAWS = ("paper", "pierson")
#: The estimators' names (``swarm.estimation.registry.ESTIMATOR_NAMES``; a test keeps them
#: equal). Spelled out here so that reading a config does not import the numeric kernels: the
#: bridge parses its Zenoh table with this module.
ESTIMATOR_NAMES = ("hnn", "base", "explicit", "wls")
#: The estimator used wherever none is named: the agent's config, its parameters, the scenario
#: runs, the world and every command line (the one place that decides). Our windowed least
#: squares (docs/estimation-and-control.md section 3b), chosen on the numbers of docs/results.md
#: ("Under realistic sensing"); the paper's Hopfield network is ``"hnn"``, named explicitly for a
#: reproduction of the paper.
DEFAULT_ESTIMATOR = "wls"


@dataclass(frozen=True)
class AgentConfig:
    """What one agent process needs besides its scenario (see docs/protocol.md)."""

    fleet: str
    robot: int
    scenario: str
    estimator: str = DEFAULT_ESTIMATOR
    weight_law: str = "paper"
    initial_weight: float = 0.0
    control_hz: float | None = None
    time_scale: float = 1.0
    start_time: float | None = None
    start_file: str | None = None
    status_hz: float = 1.0
    tick_phase: float | None = None
    r_max: float | None = None  # m: largest uncertainty radius a member may report (None: the scenario's)
    neighbour_timeout_s: float = 1.0
    pose_timeout_s: float = 0.5
    emulate_network: bool = False
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    base_dir: str = "."
    #: The config's ``[safety]`` table, validated (``swarm.mission.scenario.parse_safety``): its
    #: keys override the scenario's ``[safety]``; None: the scenario's.
    safety: Mapping[str, Any] | None = None
    #: "all": hear every robot's state; "local": only the tiles the locality certificate needs
    #: (docs/fleet.md, "Local gossip"), with tiles of ``tile_m`` m (the same for the fleet).
    gossip: str = "all"
    tile_m: float = 1.0
    #: The config's ``[workspace]`` table, checked (``check_workspace_override``), its ``map``
    #: resolved against the config's folder: its keys replace the scenario's ``[workspace]``
    #: ones (the robot's room: obstacles, a map_server map); None: the scenario's.
    workspace: Mapping[str, Any] | None = None

    def scenario_ref(self) -> str:
        """The scenario as a bundled name or a path resolved against the config's folder."""
        p = Path(self.scenario)
        if p.suffix == ".toml" and not p.is_absolute():
            return str(Path(self.base_dir) / p)
        return self.scenario


_TOP = {"fleet", "robot", "scenario", "estimator", "weight_law", "initial_weight", "control_hz",
        "time_scale", "start_time", "start_file", "status_hz", "tick_phase", "emulate_network", "r_max",
        "timeouts", "zenoh", "safety", "gossip", "tile_m", "workspace"}
#: ``gossip`` in the config and ``--gossip`` on the command lines.
GOSSIP_MODES = ("all", "local")
_TIMEOUTS = {"neighbour_s", "pose_s"}
_ZENOH = {"mode", "listen", "connect", "multicast", "multicast_interface", "lease_ms",
          "config_file"}


def _path(value: str | None, base_dir: str | Path) -> str | None:
    """A file named in the config, resolved against the config's folder."""
    if value is None or Path(value).is_absolute():
        return value
    return str(Path(base_dir) / value)


@errors_as(AgentConfigError)
def parse_agent_config(data: Mapping[str, Any], robot: int | None = None,
                       base_dir: str | Path = ".") -> AgentConfig:
    """Validate a config mapping; ``robot`` (from ``--id``) overrides the file's ``robot``."""
    table(data, "config")
    check_keys(data, "", optional=_TOP)
    try:
        fleet = check_fleet(data.get("fleet", ""))
    except ValueError as exc:
        raise as_config_error(exc) from None
    rid = robot if robot is not None else data.get("robot")
    if isinstance(rid, bool) or not isinstance(rid, int) or rid < 0:
        fail("robot", f"must be an integer id >= 0 (in the file or --id), got {rid!r}")
    if "scenario" not in data:
        fail("scenario", "missing required key (a bundled name or a .toml path)")
    scenario = string(data["scenario"], "scenario")
    estimator = get(data, "estimator", choice, DEFAULT_ESTIMATOR, choices=ESTIMATOR_NAMES)
    law = get(data, "weight_law", choice, "paper", choices=WEIGHT_LAWS)
    emulate = get(data, "emulate_network", boolean, False)
    timeouts = get(data, "timeouts", table, {})
    check_keys(timeouts, "timeouts", optional=_TIMEOUTS)
    zt = get(data, "zenoh", table, {})
    check_keys(zt, "zenoh", optional=_ZENOH)
    try:
        z = ZenohSettings(mode=get(zt, "mode", string, "peer", parent="zenoh"),
                          listen=get(zt, "listen", strings, (), parent="zenoh"),
                          connect=get(zt, "connect", strings, (), parent="zenoh"),
                          multicast=get(zt, "multicast", boolean, False, parent="zenoh"),
                          multicast_interface=get(zt, "multicast_interface", string, "auto", parent="zenoh"),
                          lease_ms=get(zt, "lease_ms", integer, 2000, parent="zenoh"),
                          config_file=_path(get(zt, "config_file", string, None, parent="zenoh"), base_dir))
    except ValueError as exc:  # ZenohSettings' own checks ("zenoh.mode: ...")
        raise as_config_error(exc) from None
    safety = None
    if "safety" in data:
        from .mission.scenario import parse_safety

        parse_safety(data["safety"])  # key-path errors now, not at the agent's start
        safety = dict(data["safety"])
    workspace = None
    if "workspace" in data:
        from .mission.scenario import check_workspace_override

        workspace = check_workspace_override(data["workspace"])
        if "map" in workspace:
            workspace["map"] = _path(workspace["map"], base_dir)
    start_file = _path(get(data, "start_file", string, None), base_dir)
    if start_file is not None and "start_time" in data:
        fail("start_file", "give either start_time or start_file, not both")
    return AgentConfig(
        fleet=fleet, start_file=start_file, robot=rid, scenario=scenario, estimator=estimator, weight_law=law,
        initial_weight=get(data, "initial_weight", number, 0.0),
        control_hz=get(data, "control_hz", number, None, gt=0.0),
        time_scale=get(data, "time_scale", number, 1.0, gt=0.0),
        start_time=get(data, "start_time", number, None, ge=0.0),
        status_hz=get(data, "status_hz", number, 1.0, gt=0.0),
        tick_phase=get(data, "tick_phase", number, None, ge=0.0, lt=1.0),
        r_max=get(data, "r_max", number, None, ge=0.0),
        neighbour_timeout_s=get(timeouts, "neighbour_s", number, 1.0, parent="timeouts", gt=0.0),
        pose_timeout_s=get(timeouts, "pose_s", number, 0.5, parent="timeouts", gt=0.0),
        emulate_network=emulate, zenoh=z, base_dir=str(base_dir), safety=safety,
        gossip=get(data, "gossip", choice, "all", choices=GOSSIP_MODES),
        tile_m=get(data, "tile_m", number, 1.0, gt=0.0), workspace=workspace)


def load_agent_config(path: str | Path, robot: int | None = None) -> AgentConfig:
    """Read and validate the agent config at ``path``; an AgentConfigError names the file."""
    p = Path(path)
    data = read_toml(p, AgentConfigError)
    with errors_as(AgentConfigError, p):
        cfg = parse_agent_config(data, robot, p.parent)
        if cfg.workspace is not None and "map" in cfg.workspace:
            _check_map(cfg.workspace["map"])
        return cfg


def _check_map(path: str) -> None:
    """The config's ``workspace.map`` read once, so that a bad map fails when the config is
    loaded, naming the key and the map's file."""
    from .mission.occupancy import load_map
    from .validation import MapError

    try:
        load_map(path)
    except MapError as exc:
        fail("workspace.map", str(exc))
