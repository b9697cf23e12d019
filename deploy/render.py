"""``deploy render``: one bundle per robot (and per router) from a fleet inventory.

A robot bundle (folder ``robot-N``) holds everything its laptop needs, laid out as it is
installed in ``install.config_dir`` (``/etc/swarm`` by default):

    agent.toml            swarm agent config (docs/protocol.md), scenario and Zenoh file relative
    bridge.toml           drive-layer config (fleet, robot, backend, device, watchdog, Zenoh file)
    zenoh-agent.json5     full Zenoh config of the agent (peer, TLS + mTLS, ACL, static endpoints)
    zenoh-bridge.json5    the same for the bridge
    scenario.toml         workspace, density and params, robots = the inventory's robots
    maps/                 the map_server maps (YAML + image) the scenario or the agent config
                          name (``workspace.map``), which point at them relative to the bundle
    tls/                  ca.crt, robot.crt, robot.key (the robot's certificate, CN = its id)
    systemd/              swarm-agent.service, swarm-bridge.service
    udev/60-kobuki.rules  /dev/kobuki symlink and 1 ms FTDI latency (kobuki backend)
    install.sh            run as root on the laptop: installs, enables (and with --start starts)
    bundle.json           what this bundle is (fleet, robot, host, files)

A router bundle (``router-R``) holds router.json5, tls/ (router.crt), systemd/swarm-router.service
and install.sh. With ``in_place`` every absolute path points into the bundle itself, so a bundle
can run where it was rendered (a trial on one machine, and the tests).
"""

from __future__ import annotations

import json
import re
import shutil
import tempfile
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomli_w

from .certs import CertSet, ensure_certs
from .inventory import Inventory, InventoryError, Robot, Router
from .zenohcfg import dumps_json5, robot_config, router_config

AGENT_UNIT = "swarm-agent.service"
BRIDGE_UNIT = "swarm-bridge.service"
ROUTER_UNIT = "swarm-router.service"
UDEV_RULE = "60-kobuki.rules"
DEFAULT_WATCHDOG_S = 0.5
#: Largest uncertainty radius (m) a deployed bridge reports unless the inventory's bridge
#: settings (``extra.r_max``) say otherwise: without a cap the radius grows with every metre of
#: odometry drift, and every peer would reject it as implausible (docs/protocol.md).
DEFAULT_R_MAX_M = 1.0
RENDERED_BY = "Rendered by `deploy render` from {src}; edit the inventory and render again."


_COMMENT_UNSAFE = re.compile(r"[\x00-\x08\x0a-\x1f\x7f]")


def _toml(data: dict[str, Any], header: str) -> str:
    """The TOML document of ``data`` (tomli-w) under ``header`` as leading comment lines; control
    characters, which a TOML comment may not hold, are written as ``\\xNN``."""
    lines = [_COMMENT_UNSAFE.sub(lambda m: f"\\x{ord(m.group()):02x}", f"# {line}".rstrip())
             for line in header.splitlines()]
    return "\n".join(lines) + "\n\n" + tomli_w.dumps(data)


@dataclass
class Bundle:
    kind: str            # "robot" or "router"
    name: str            # robot id or router name
    host: str            # ssh target
    path: Path
    files: list[str] = field(default_factory=list)


@dataclass
class RenderResult:
    bundles: list[Bundle]
    certs: CertSet | None
    seconds: float


def default_certs_dir(inv: Inventory) -> Path:
    """Where the fleet's CA and certificates live unless told: beside the inventory."""
    return Path(inv.base_dir) / f"certs-{inv.fleet}"


# ------------------------------------------------------------------------------------------
# Scenario
# ------------------------------------------------------------------------------------------


#: A file a bundle carries besides its configs: (path in the bundle, source file to copy or
#: the text to write).
Extra = tuple[str, Path | str]


def bundle_map(src: Path, key: str) -> tuple[str, list[Extra]]:
    """A map_server map (``src``, its YAML) as bundle files: ``maps/<yaml name>`` (the YAML,
    its ``image`` the image's name) and ``maps/<image name>`` (copied). Returns the YAML's
    path in the bundle and the files. InventoryError naming ``key`` for a map that does not
    load (``swarm.mission.occupancy.load_map``)."""
    import yaml

    try:
        from swarm.mission.occupancy import load_map
        from swarm.validation import MapError
    except ImportError:  # no swarm here: the map is copied unchecked
        pass
    else:
        try:
            load_map(src)
        except MapError as exc:
            raise InventoryError(f"{key}: {exc}") from None
    try:
        data = yaml.safe_load(src.read_text(encoding="utf-8"))
        image = Path(str(data["image"]))
    except (OSError, UnicodeDecodeError, yaml.YAMLError, TypeError, KeyError) as exc:
        raise InventoryError(f"{key}: {src}: cannot read the map ({exc})") from None
    image = image if image.is_absolute() else src.parent / image
    data["image"] = image.name
    rel = f"maps/{src.name}"
    text = f"# {src.name}, copied by deploy render from {src}\n" + yaml.safe_dump(
        data, sort_keys=False)
    return rel, [(rel, text), (f"maps/{image.name}", image)]


def _with_map(workspace: Any, base: Path, key: str, extras: list[Extra]) -> Any:
    """A ``[workspace]`` table with its ``map`` (relative to ``base``) moved into the bundle
    (``bundle_map``, the files added to ``extras``); other values as they are."""
    if not isinstance(workspace, dict) or not isinstance(workspace.get("map"), str):
        return workspace
    src = Path(workspace["map"])
    rel, files = bundle_map(src if src.is_absolute() else base / src, f"{key}.map")
    for name, value in files:
        held = dict(extras).get(name)
        if held is not None and (held != value):
            raise InventoryError(f"{key}.map: two different maps would be bundled as {name}")
        if held is None:
            extras.append((name, value))
    return {**workspace, "map": rel}


def scenario_data(inv: Inventory) -> tuple[dict[str, Any], list[Extra]]:
    """The scenario mapping for the fleet (robots = the inventory's) and the files it needs in
    the bundle: its density file, its map (``bundle_map``)."""
    if inv.scenario_ref is not None:
        from swarm.mission.scenario import resolve_scenario

        try:
            path = resolve_scenario(inv.scenario_ref)
        except FileNotFoundError as exc:
            raise InventoryError(f"scenario: {exc}") from None
        data = tomllib.loads(path.read_text())
        base = path.parent
    else:
        assert inv.scenario_table is not None  # the inventory has a scenario name or a table
        data = {"name": inv.fleet, "duration_s": 3600.0, "control_hz": 10.0, "seed": 0,
                **inv.scenario_table}
        base = Path(inv.base_dir)
    known = {}
    for item in data.get("robots", []) or []:
        if isinstance(item, dict) and isinstance(item.get("id"), int):
            known[item["id"]] = item
    robots = []
    for i, r in enumerate(inv.robots):
        ref = known.get(r.id, {})
        pose = r.pose if r.pose is not None else ref.get("pose")
        if pose is None:
            raise InventoryError(f"robots[{i}].pose: required (the scenario has no robot {r.id})")
        robots.append({"id": r.id, "pose": [float(x) for x in pose],
                       "gain": [float(x) for x in (r.gain or ref.get("gain") or (1.0, 1.0))],
                       "radius": float(r.radius if r.radius is not None else ref.get("radius", 0.1))})
    out = {k: v for k, v in data.items() if k not in ("robots", "network", "faults")}
    out["robots"] = robots
    extras: list[Extra] = []
    density = out.get("density")
    if isinstance(density, dict) and "file" in density:
        src = Path(density["file"])
        density_file = src if src.is_absolute() else base / src
        out["density"] = {**density, "file": "density" + density_file.suffix}
        extras.append(("density" + density_file.suffix, density_file))
    if "workspace" in out:
        out["workspace"] = _with_map(out["workspace"], base, "scenario.workspace", extras)
    return out, extras


def _put_extras(folder: Path, extras: list[Extra], files: list[str] | None = None) -> None:
    """Write or copy the ``extras`` into ``folder`` (listed in ``files`` when given)."""
    listed: list[str] = [] if files is None else files
    for rel, value in extras:
        if isinstance(value, Path):
            _copy(folder, rel, value, listed)
        else:
            _write(folder, rel, value, listed)


def _check_scenario(text: str, extras: list[Extra]) -> None:
    from swarm.mission.scenario import load_scenario

    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "scenario.toml"
        p.write_text(text)
        _put_extras(Path(tmp), extras)
        try:
            load_scenario(p)
        except (ValueError, FileNotFoundError) as exc:
            raise InventoryError(f"scenario: {str(exc).replace(str(p) + ': ', '')}") from None


# ------------------------------------------------------------------------------------------
# Configs
# ------------------------------------------------------------------------------------------


def agent_data(inv: Inventory, robot: Robot, extras: list[Extra] | None = None
               ) -> dict[str, Any]:
    """The agent config mapping of ``robot`` (docs/protocol.md format). Its ``workspace.map``
    (relative to the inventory) is moved into the bundle, the files added to ``extras``."""
    data: dict[str, Any] = {"fleet": inv.fleet, "robot": robot.id, "scenario": "scenario.toml"}
    merged = {**inv.agent, **robot.agent}
    if "workspace" in merged:
        key = "robots.agent.workspace" if "workspace" in robot.agent else "agent.workspace"
        merged["workspace"] = _with_map(merged["workspace"], Path(inv.base_dir), key,
                                        [] if extras is None else extras)
    timeouts = {**inv.agent.get("timeouts", {}), **robot.agent.get("timeouts", {})}
    merged.pop("timeouts", None)
    data.update(merged)
    data["timeouts"] = {"neighbour_s": 1.0, "pose_s": 0.5, **timeouts}
    # The peers' radius bound: the largest radius any bridge of the fleet may report.
    data.setdefault("r_max", max(bridge_r_max(inv, rb) for rb in inv.robots))
    data["zenoh"] = {"config_file": "zenoh-agent.json5"}
    return data


def _check_agent(data: dict[str, Any], folder: Path, robot: Robot) -> None:
    try:
        from swarm.config import ConfigError, parse_agent_config
    except ImportError:  # the agent's config module is not there: nothing to check against
        return
    try:
        parse_agent_config(data, robot.id, folder)
    except ConfigError as exc:
        raise InventoryError(f"robot {robot.id}: agent config: {exc}") from None


def bridge_r_max(inv: Inventory, robot: Robot) -> float:
    """The cap (m) of the uncertainty radius ``robot``'s bridge reports."""
    merged = {**inv.bridge, **robot.bridge}  # as bridge_data merges them
    return float(merged.get("extra", {}).get("r_max", DEFAULT_R_MAX_M))


def bridge_data(inv: Inventory, robot: Robot) -> dict[str, Any]:
    """The bridge config mapping of ``robot``: identity and Zenoh file at the top, the backend's
    settings in its own table (``[kobuki]``: the flat keys of bridge/config.py; ``[ros2]``)."""
    merged = {**inv.bridge, **robot.bridge}
    backend: dict[str, Any] = {}
    if robot.backend == "kobuki":
        backend["device"] = robot.device
    backend["command_timeout_s"] = float(merged.get("watchdog_s", DEFAULT_WATCHDOG_S))
    if robot.pose is not None:
        backend["initial_pose"] = [float(x) for x in robot.pose]
    if robot.radius is not None:
        backend["r0"] = float(robot.radius)  # the floor of r_i the bridge reports to the agent
    if "namespace" in merged:
        backend["namespace"] = merged["namespace"]
    backend["r_max"] = DEFAULT_R_MAX_M
    backend.update(merged.get("extra", {}))
    return {"fleet": inv.fleet, "robot": robot.id,
            "zenoh": {"config_file": "zenoh-bridge.json5"}, robot.backend: backend}


def _check_bridge(data: dict[str, Any], robot: Robot) -> None:
    """Check the Kobuki settings against the bridge's own parser, when it is there."""
    if robot.backend != "kobuki":
        return
    try:
        from bridge.acceleration_limiter import LimiterConfig
        from bridge.config import BridgeConfig, apply_settings
        from bridge.core import CoreConfig
    except ImportError:
        return
    try:
        apply_settings(BridgeConfig(core=CoreConfig(limiter=LimiterConfig())), dict(data["kobuki"]))
    except ValueError as exc:
        raise InventoryError(f"robot {robot.id}: bridge config: {exc}") from None


# ------------------------------------------------------------------------------------------
# systemd, udev, install script
# ------------------------------------------------------------------------------------------


def device_unit(device: str) -> str:
    """The systemd device unit of a /dev path (``/dev/kobuki`` -> ``dev-kobuki.device``)."""
    parts = [p for p in device.split("/") if p]
    esc = ["".join(c if c.isalnum() or c in ":_." else f"\\x{ord(c):02x}" for c in p) for p in parts]
    return "-".join(esc) + ".device"


def agent_unit(inv: Inventory, robot: Robot, config_dir: str, bin_dir: str, user: str) -> str:
    return f"""# swarm agent of robot {robot.id}, fleet {inv.fleet}. {RENDERED_BY.format(src='the inventory')}
[Unit]
Description=swarm agent, robot {robot.id} of fleet {inv.fleet}
Wants=network-online.target {BRIDGE_UNIT}
After=network-online.target {BRIDGE_UNIT}
StartLimitIntervalSec=60
StartLimitBurst=20

[Service]
Type=simple
User={user}
WorkingDirectory={config_dir}
Environment=PYTHONUNBUFFERED=1
ExecStart={bin_dir}/swarm agent --id {robot.id} --config {config_dir}/agent.toml
# SIGTERM: the agent commands (0, 0), drops its liveliness token and exits 0.
KillSignal=SIGTERM
TimeoutStopSec=5
Restart=on-failure
RestartSec=2

[Install]
WantedBy=multi-user.target
"""


def bridge_unit(inv: Inventory, robot: Robot, config_dir: str, bin_dir: str, user: str) -> str:
    if robot.backend == "kobuki":
        dev = device_unit(robot.device)
        deps = f"BindsTo={dev}\nAfter=network-online.target {dev}\n"
        run = (f"ExecStart={bin_dir}/swarm-bridge kobuki --robot {robot.id} --device {robot.device} "
               f"--config {config_dir}/bridge.toml\n"
               "# However the bridge ended (clean stop, crash, kill), command the base to stop.\n"
               f"ExecStopPost=-{bin_dir}/deploy kobuki-stop --device {robot.device}\n"
               "SupplementaryGroups=dialout\n")
        why = "the base's serial device going away (BindsTo) stops the bridge"
    else:
        deps = "After=network-online.target\n"
        run = (f"ExecStart={bin_dir}/swarm-bridge ros2 --robot {robot.id} "
               f"--config {config_dir}/bridge.toml\n")
        why = "ROS 2 backend"
    return f"""# swarm drive bridge of robot {robot.id}, fleet {inv.fleet} ({why}).
# {RENDERED_BY.format(src='the inventory')}
[Unit]
Description=swarm bridge ({robot.backend}), robot {robot.id} of fleet {inv.fleet}
Wants=network-online.target
{deps}StartLimitIntervalSec=60
StartLimitBurst=30

[Service]
Type=simple
User={user}
WorkingDirectory={config_dir}
Environment=PYTHONUNBUFFERED=1
{run}# SIGTERM: the bridge sends a zero command to the base before it exits.
KillSignal=SIGTERM
TimeoutStopSec=3
Restart=on-failure
RestartSec=1

[Install]
WantedBy=multi-user.target
"""


def router_unit(inv: Inventory, router: Router, config_dir: str, bin_dir: str, user: str) -> str:
    return f"""# Zenoh router {router.name} of fleet {inv.fleet}. {RENDERED_BY.format(src='the inventory')}
[Unit]
Description=swarm Zenoh router {router.name} of fleet {inv.fleet}
Wants=network-online.target
After=network-online.target

[Service]
Type=simple
User={user}
WorkingDirectory={config_dir}
Environment=PYTHONUNBUFFERED=1
ExecStart={bin_dir}/deploy router --config {config_dir}/router.json5
KillSignal=SIGTERM
TimeoutStopSec=5
Restart=always
RestartSec=2

[Install]
WantedBy=multi-user.target
"""


KOBUKI_RULE = """# Kobuki base (FTDI FT232R 0403:6001, serial kobuki_*): /dev/kobuki for the bridge, 1 ms FTDI
# latency timer (the 16 ms default breaks up feedback packets), a systemd device unit so that the
# bridge service is bound to it. Rendered by `deploy render`.
SUBSYSTEM=="tty", ATTRS{idVendor}=="0403", ATTRS{idProduct}=="6001", ATTRS{serial}=="kobuki*", \\
  MODE="0660", GROUP="dialout", SYMLINK+="kobuki", TAG+="systemd", ATTR{device/latency_timer}="1"
"""


def _install_script(title: str, config_dir: str, user: str, bin_dir: str,
                    configs: list[str], tls_public: list[str], tls_private: list[str],
                    units: list[str], udev: list[str], executables: list[str]) -> str:
    q = " ".join
    install_first = "install the swarm-gpvd package there first (docs/deploy.md)"
    return f"""#!/bin/sh
# Install {title} on this machine: run as root from the bundle folder.
#   sh install.sh            install and enable the services (they start at boot)
#   sh install.sh --start    ... and (re)start them now
# {RENDERED_BY.format(src='the inventory')}
set -eu
HERE=$(cd "$(dirname "$0")" && pwd)
CONFIG_DIR={config_dir}
SERVICE_USER={user}
START=0
for arg in "$@"; do
  case "$arg" in
    --start) START=1 ;;
    *) echo "usage: sh install.sh [--start]" >&2; exit 2 ;;
  esac
done
[ "$(id -u)" = 0 ] || {{ echo "install.sh: run as root (sudo sh install.sh)" >&2; exit 1; }}
id -u "$SERVICE_USER" >/dev/null 2>&1 || {{ echo "install.sh: no user $SERVICE_USER" >&2; exit 1; }}
GROUP=$(id -gn "$SERVICE_USER")
for exe in {q(executables)}; do
  [ -x "{bin_dir}/$exe" ] || {{ echo "install.sh: {bin_dir}/$exe is missing: {install_first}" >&2; exit 1; }}
done
cd "$HERE"
install -d -m 0755 "$CONFIG_DIR"
for f in {q(configs)}; do
  [ "$HERE" = "$CONFIG_DIR" ] || install -D -m 0644 "$f" "$CONFIG_DIR/$f"
done
""" + (f"""install -d -m 0750 -o root -g "$GROUP" "$CONFIG_DIR/tls"
for f in {q(tls_public)}; do install -m 0644 "tls/$f" "$CONFIG_DIR/tls/$f"; done
for f in {q(tls_private)}; do install -m 0640 -o root -g "$GROUP" "tls/$f" "$CONFIG_DIR/tls/$f"; done
""" if tls_public else "") + (f"""for f in {q(udev)}; do install -m 0644 "udev/$f" "/etc/udev/rules.d/$f"; done
if command -v udevadm >/dev/null 2>&1; then
  udevadm control --reload-rules
  udevadm trigger --subsystem-match=tty
fi
""" if udev else "") + f"""for f in {q(units)}; do install -m 0644 "systemd/$f" "/etc/systemd/system/$f"; done
systemctl daemon-reload
systemctl enable {q(units)}
if [ "$START" = 1 ]; then
  systemctl restart {q(units)}
fi
echo "installed {title} in $CONFIG_DIR"
"""


# ------------------------------------------------------------------------------------------
# Bundles
# ------------------------------------------------------------------------------------------


def _write(folder: Path, rel: str, text: str, files: list[str], mode: int = 0o644) -> None:
    p = folder / rel
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text)
    p.chmod(mode)
    files.append(rel)


def _copy(folder: Path, rel: str, src: Path, files: list[str], mode: int = 0o644) -> None:
    p = folder / rel
    p.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(src, p)
    p.chmod(mode)
    files.append(rel)


def _replace(tmp: Path, final: Path) -> None:
    """Move a freshly rendered bundle into place (only a previous bundle is ever removed)."""
    if final.exists():
        if not (final / "bundle.json").is_file():
            raise InventoryError(f"{final} exists and is not a rendered bundle: not overwriting it")
        shutil.rmtree(final)
    tmp.rename(final)


def render(inv: Inventory, out: str | Path, certs_dir: str | Path | None = None,
           in_place: bool = False) -> RenderResult:
    """Render every bundle of the fleet into ``out`` (``robot-N/`` and ``router-R/``)."""
    t0 = time.perf_counter()
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    secure = inv.zenoh.security == "mtls"
    certs = ensure_certs(inv, certs_dir or default_certs_dir(inv)) if secure else None
    if certs is not None and not (certs.folder / ".gitignore").exists():
        (certs.folder / ".gitignore").write_text("# the fleet's keys: never commit them\n*\n")
    scen, scen_extras = scenario_data(inv)
    scen_text = _toml(scen, header=f"Scenario of fleet {inv.fleet}. "
                                         + RENDERED_BY.format(src=inv.source or "the inventory"))
    _check_scenario(scen_text, scen_extras)
    src = inv.source or "the inventory"
    bundles: list[Bundle] = []
    user, bin_dir = inv.install.user, inv.install.bin_dir
    for robot in inv.robots:
        final = out / f"robot-{robot.id}"
        tmp = Path(tempfile.mkdtemp(prefix=f".robot-{robot.id}-", dir=out))
        config_dir = str(final) if in_place else inv.install.config_dir
        tls_dir = f"{config_dir}/tls"
        b = Bundle("robot", str(robot.id), robot.host, final)
        extras = list(scen_extras)
        agent = agent_data(inv, robot, extras)
        _write(tmp, "agent.toml", _toml(agent, header=f"swarm agent, robot {robot.id} of "
                                              f"fleet {inv.fleet}. " + RENDERED_BY.format(src=src)), b.files)
        bridge = bridge_data(inv, robot)
        _check_bridge(bridge, robot)
        _write(tmp, "bridge.toml", _toml(bridge, header=(
            f"drive bridge ({robot.backend}), robot {robot.id} of fleet {inv.fleet}. "
            + RENDERED_BY.format(src=src))), b.files)
        for role in ("agent", "bridge"):
            _write(tmp, f"zenoh-{role}.json5", dumps_json5(
                robot_config(inv, robot, role, tls_dir),
                f"Zenoh config of the {role} of robot {robot.id}, fleet {inv.fleet}.\n"
                + RENDERED_BY.format(src=src)), b.files)
        _write(tmp, "scenario.toml", scen_text, b.files)
        _put_extras(tmp, extras, b.files)
        configs = list(b.files)
        tls_pub, tls_priv = [], []
        if certs is not None:
            stem = f"robot-{robot.id}"
            _copy(tmp, "tls/ca.crt", certs.ca, b.files)
            _copy(tmp, "tls/robot.crt", certs.cert(stem), b.files)
            _copy(tmp, "tls/robot.key", certs.key(stem), b.files, 0o600)
            tls_pub, tls_priv = ["ca.crt", "robot.crt"], ["robot.key"]
        _write(tmp, f"systemd/{AGENT_UNIT}", agent_unit(inv, robot, config_dir, bin_dir, user), b.files)
        _write(tmp, f"systemd/{BRIDGE_UNIT}", bridge_unit(inv, robot, config_dir, bin_dir, user), b.files)
        udev = []
        if robot.backend == "kobuki":
            _write(tmp, f"udev/{UDEV_RULE}", KOBUKI_RULE, b.files)
            udev = [UDEV_RULE]
        _write(tmp, "install.sh", _install_script(
            f"the swarm bundle of robot {robot.id} (fleet {inv.fleet})", config_dir, user, bin_dir,
            configs, tls_pub, tls_priv, [BRIDGE_UNIT, AGENT_UNIT], udev,
            ["swarm", "swarm-bridge", "deploy"]), b.files, 0o755)
        _check_agent(agent, tmp, robot)
        _write(tmp, "bundle.json", json.dumps({
            "kind": "robot", "fleet": inv.fleet, "robot": robot.id, "host": robot.host,
            "backend": robot.backend, "config_dir": config_dir, "units": [BRIDGE_UNIT, AGENT_UNIT],
            "files": sorted(b.files)}, indent=2) + "\n", b.files)
        _replace(tmp, final)
        bundles.append(b)
    for router in inv.routers:
        final = out / f"router-{router.name}"
        tmp = Path(tempfile.mkdtemp(prefix=f".router-{router.name}-", dir=out))
        config_dir = str(final) if in_place else inv.install.config_dir
        b = Bundle("router", router.name, router.host, final)
        _write(tmp, "router.json5", dumps_json5(
            router_config(inv, router, f"{config_dir}/tls"),
            f"Zenoh router {router.name} of fleet {inv.fleet}.\n" + RENDERED_BY.format(src=src)), b.files)
        configs = list(b.files)
        tls_pub, tls_priv = [], []
        if certs is not None:
            stem = f"router-{router.name}"
            _copy(tmp, "tls/ca.crt", certs.ca, b.files)
            _copy(tmp, "tls/router.crt", certs.cert(stem), b.files)
            _copy(tmp, "tls/router.key", certs.key(stem), b.files, 0o600)
            tls_pub, tls_priv = ["ca.crt", "router.crt"], ["router.key"]
        _write(tmp, f"systemd/{ROUTER_UNIT}", router_unit(inv, router, config_dir, bin_dir, user),
               b.files)
        _write(tmp, "install.sh", _install_script(
            f"Zenoh router {router.name} (fleet {inv.fleet})", config_dir, user, bin_dir, configs,
            tls_pub, tls_priv, [ROUTER_UNIT], [], ["deploy"]), b.files, 0o755)
        _write(tmp, "bundle.json", json.dumps({
            "kind": "router", "fleet": inv.fleet, "router": router.name, "host": router.host,
            "config_dir": config_dir, "units": [ROUTER_UNIT], "files": sorted(b.files)},
            indent=2) + "\n", b.files)
        _replace(tmp, final)
        bundles.append(b)
    return RenderResult(bundles, certs, time.perf_counter() - t0)
