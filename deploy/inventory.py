"""Fleet inventory: one TOML file describing a fleet, its robots and laptops (docs/deploy.md).

:func:`parse_inventory` validates an already-read mapping and is pure; :func:`load_inventory`
reads the file. Every error is an :class:`InventoryError` naming the key path, e.g.
``robots[2].id: 3 is used twice (robots[0] and robots[2])``; array indices count from 0.

Schema (keys not listed are rejected):

- ``fleet`` (letters, digits, ``_``, ``-``; the Zenoh key namespace), ``description`` (optional);
- the scenario, exactly one of: ``scenario = "NAME-or-PATH"`` (a bundled scenario or a TOML path
  relative to the inventory) or a ``[scenario]`` table with the scenario keys of
  ``swarm/mission/scenario.py`` except ``[[robots]]`` (the robots come from this inventory);
- ``[agent]`` (optional): fleet-wide agent settings of docs/protocol.md (``estimator``,
  ``weight_law``, ``initial_weight``, ``control_hz``, ``status_hz``, ``[agent.timeouts]``);
- ``[bridge]`` (optional): fleet-wide drive settings (``watchdog_s``, default 0.5);
- ``[zenoh]`` (optional): ``security`` ("mtls" default, or "none" for a closed bench network),
  ``mode`` ("peer" default, or "client" through the routers), ``port`` (agent listener, 7447),
  ``bridge_port`` (7448), ``multicast`` (true), ``multicast_address`` ("224.0.0.224:7446"),
  ``lease_ms`` (2000), ``open_timeout_ms`` (3000);
- ``[install]`` (optional): ``user`` (service user, "turtlebot"), ``config_dir``
  ("/etc/swarm"), ``bin_dir`` (where ``swarm`` and ``bridge`` are installed,
  "/opt/swarm/venv/bin"), ``stage_dir`` (where push copies a bundle before installing it;
  ".swarm-bundle", relative to the ssh user's home);
- ``[[routers]]`` (optional): ``name``, ``host`` (ssh target), ``address`` (what the robots
  connect to; default the host name), ``port`` (7447);
- ``[[robots]]``: ``id`` (integer >= 0), ``host`` (ssh target ``[user@]name``), ``address``
  (IP or DNS name the other laptops connect to; default the host name), ``interface`` (network
  interface for multicast scouting, e.g. "wlan0"), ``backend`` ("kobuki" or "ros2"),
  ``device`` (Kobuki serial device, default "/dev/kobuki"), ``pose`` ([x, y, theta], initial
  pose hint; may come from the scenario's robot of the same id), ``radius`` (r_i; default the
  scenario's or 0.1), ``gain`` (nominal gain for the scenario file; default the scenario's or
  [1, 1]),
  ``[robots.agent]`` and ``[robots.bridge]`` (overrides of the fleet-wide tables).
"""

from __future__ import annotations

import ipaddress
import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

BACKENDS = ("kobuki", "ros2")
SECURITY = ("mtls", "none")
MODES = ("peer", "client")
AGENT_KEYS = ("estimator", "weight_law", "initial_weight", "control_hz", "status_hz", "timeouts")
AGENT_TIMEOUT_KEYS = ("neighbour_s", "pose_s")
BRIDGE_KEYS = ("watchdog_s", "namespace", "extra")

_FLEET = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_-]{0,62}$")
_LABEL = re.compile(r"^(?!-)[A-Za-z0-9-]{1,63}(?<!-)$")
_USER = re.compile(r"^[A-Za-z_][A-Za-z0-9_.-]{0,31}$")
_IFACE = re.compile(r"^[A-Za-z0-9_.:-]{1,15}$")


class InventoryError(ValueError):
    """A broken inventory; the message names the key path."""


def _fail(path: str, message: str):
    raise InventoryError(f"{path}: {message}" if path else message)


@dataclass(frozen=True)
class ZenohOptions:
    """Fleet-wide Zenoh settings of the inventory's ``[zenoh]`` table."""

    security: str = "mtls"
    mode: str = "peer"
    port: int = 7447
    bridge_port: int = 7448
    multicast: bool = True
    multicast_address: str = "224.0.0.224:7446"
    lease_ms: int = 2000
    open_timeout_ms: int = 3000

    @property
    def protocol(self) -> str:
        """Link protocol of every endpoint: "tls" with mTLS, "tcp" without security."""
        return "tls" if self.security == "mtls" else "tcp"


@dataclass(frozen=True)
class InstallOptions:
    """Where things go on a laptop (the inventory's ``[install]`` table)."""

    user: str = "turtlebot"
    config_dir: str = "/etc/swarm"
    bin_dir: str = "/opt/swarm/venv/bin"
    stage_dir: str = ".swarm-bundle"


@dataclass(frozen=True)
class Router:
    """A Zenoh router on a server (for several sites or a fleet too large for a full mesh)."""

    name: str
    host: str
    address: str
    port: int = 7447

    @property
    def hostname(self) -> str:
        return self.host.rpartition("@")[2]


@dataclass(frozen=True)
class Robot:
    """One robot and its laptop."""

    id: int
    host: str
    address: str
    interface: str
    backend: str
    device: str = "/dev/kobuki"
    pose: tuple[float, float, float] | None = None
    radius: float | None = None
    gain: tuple[float, float] | None = None
    agent: Mapping[str, Any] = field(default_factory=dict)
    bridge: Mapping[str, Any] = field(default_factory=dict)

    @property
    def hostname(self) -> str:
        """The host without the ssh user."""
        return self.host.rpartition("@")[2]


@dataclass(frozen=True)
class Inventory:
    """A validated fleet inventory."""

    fleet: str
    robots: tuple[Robot, ...]
    scenario_ref: str | None = None          # bundled name or absolute path
    scenario_table: Mapping[str, Any] | None = None
    description: str = ""
    agent: Mapping[str, Any] = field(default_factory=dict)
    bridge: Mapping[str, Any] = field(default_factory=dict)
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)
    install: InstallOptions = field(default_factory=InstallOptions)
    routers: tuple[Router, ...] = ()
    base_dir: str = "."
    source: str = ""

    def robot(self, rid: int) -> Robot:
        for r in self.robots:
            if r.id == rid:
                return r
        raise KeyError(f"no robot {rid} in fleet {self.fleet!r}")

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(r.id for r in self.robots)


# ------------------------------------------------------------------------------------------
# Field checks
# ------------------------------------------------------------------------------------------


def _table(value: Any, path: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        _fail(path, f"must be a table, got {type(value).__name__}")
    return value


def _keys(table: Mapping[str, Any], path: str, required: tuple[str, ...],
          optional: tuple[str, ...] = ()) -> None:
    allowed = set(required) | set(optional)
    for k in table:
        if k not in allowed:
            where = f"{path}.{k}" if path else str(k)
            _fail(where, f"unknown key (allowed: {', '.join(sorted(allowed))})")
    for k in required:
        if k not in table:
            where = f"{path}.{k}" if path else k
            _fail(where, "missing required key")


def _int(value: Any, path: str, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        _fail(path, f"must be an integer, got {value!r}")
    if not lo <= value <= hi:
        _fail(path, f"must be in [{lo}, {hi}], got {value}")
    return value


def _num(value: Any, path: str, *, gt: float | None = None, ge: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        _fail(path, f"must be a finite number, got {value!r}")
    if gt is not None and not value > gt:
        _fail(path, f"must be > {gt:g}, got {value!r}")
    if ge is not None and not value >= ge:
        _fail(path, f"must be >= {ge:g}, got {value!r}")
    return float(value)


def _str(value: Any, path: str) -> str:
    if not isinstance(value, str) or not value:
        _fail(path, f"must be a non-empty string, got {value!r}")
    return value


def _bool(value: Any, path: str) -> bool:
    if not isinstance(value, bool):
        _fail(path, f"must be true or false, got {value!r}")
    return value


def _choice(value: Any, path: str, choices: tuple[str, ...]) -> str:
    if value not in choices:
        _fail(path, f"unknown value {value!r} (one of {', '.join(choices)})")
    return value


def check_address(value: Any, path: str) -> str:
    """An IP address literal or a DNS host name (what an endpoint may point at)."""
    s = _str(value, path)
    try:
        ipaddress.ip_address(s)
        return s
    except ValueError:
        pass
    if len(s) > 253 or not all(_LABEL.match(part) for part in s.rstrip(".").split(".")) \
            or s.replace(".", "").isdigit():
        _fail(path, f"{s!r} is not an IP address or a host name")
    return s


def _host(value: Any, path: str) -> str:
    s = _str(value, path)
    user, at, name = s.rpartition("@")
    if at and not _USER.match(user):
        _fail(path, f"{s!r}: bad ssh user {user!r}")
    if name.startswith("-"):
        _fail(path, f"{s!r} is not a host name")
    check_address(name, path)
    return s


def check_multicast(value: Any, path: str) -> str:
    """A multicast group ``ip:port``."""
    s = _str(value, path)
    ip, sep, port = s.rpartition(":")
    try:
        addr = ipaddress.ip_address(ip.strip("[]"))
        ok = sep and addr.is_multicast and 1 <= int(port) <= 65535
    except ValueError:
        ok = False
    if not ok:
        _fail(path, f"{s!r} is not a multicast group like '224.0.0.224:7446'")
    return s


def _absolute(value: Any, path: str) -> str:
    s = _str(value, path)
    if not s.startswith("/") or any(c in s for c in " \t\n'\"$`\\"):
        _fail(path, f"must be an absolute path without spaces or quotes, got {s!r}")
    return s


def _path(value: Any, path: str) -> str:
    s = _str(value, path)
    if any(c in s for c in " \t\n'\"$`\\~") or s.startswith("-") or ".." in s.split("/"):
        _fail(path, f"must be a plain path without spaces, quotes, '~' or '..', got {s!r}")
    return s


# ------------------------------------------------------------------------------------------
# Sections
# ------------------------------------------------------------------------------------------


def _agent_table(value: Any, path: str) -> dict[str, Any]:
    t = dict(_table(value, path))
    _keys(t, path, (), AGENT_KEYS)
    if "timeouts" in t:
        tt = _table(t["timeouts"], f"{path}.timeouts")
        _keys(tt, f"{path}.timeouts", (), AGENT_TIMEOUT_KEYS)
        for k, v in tt.items():
            _num(v, f"{path}.timeouts.{k}", gt=0.0)
        t["timeouts"] = dict(tt)
    for k in ("initial_weight",):
        if k in t:
            _num(t[k], f"{path}.{k}")
    for k in ("control_hz", "status_hz"):
        if k in t:
            _num(t[k], f"{path}.{k}", gt=0.0)
    for k in ("estimator", "weight_law"):
        if k in t:
            _str(t[k], f"{path}.{k}")
    return t


def _bridge_table(value: Any, path: str) -> dict[str, Any]:
    t = dict(_table(value, path))
    _keys(t, path, (), BRIDGE_KEYS)
    if "watchdog_s" in t:
        w = _num(t["watchdog_s"], f"{path}.watchdog_s", gt=0.0)
        if w > 5.0:
            _fail(f"{path}.watchdog_s", f"must be <= 5 s (a robot must stop soon), got {w:g}")
    if "namespace" in t:
        _str(t["namespace"], f"{path}.namespace")
    if "extra" in t:
        t["extra"] = dict(_table(t["extra"], f"{path}.extra"))
    return t


def _zenoh(value: Any) -> ZenohOptions:
    t = _table(value, "zenoh")
    _keys(t, "zenoh", (), ("security", "mode", "port", "bridge_port", "multicast",
                           "multicast_address", "lease_ms", "open_timeout_ms"))
    d = ZenohOptions()
    z = ZenohOptions(
        security=_choice(t.get("security", d.security), "zenoh.security", SECURITY),
        mode=_choice(t.get("mode", d.mode), "zenoh.mode", MODES),
        port=_int(t.get("port", d.port), "zenoh.port", 1, 65535),
        bridge_port=_int(t.get("bridge_port", d.bridge_port), "zenoh.bridge_port", 1, 65535),
        multicast=_bool(t.get("multicast", d.multicast), "zenoh.multicast"),
        multicast_address=check_multicast(t.get("multicast_address", d.multicast_address),
                                          "zenoh.multicast_address"),
        lease_ms=_int(t.get("lease_ms", d.lease_ms), "zenoh.lease_ms", 200, 60000),
        open_timeout_ms=_int(t.get("open_timeout_ms", d.open_timeout_ms),
                             "zenoh.open_timeout_ms", 100, 60000),
    )
    if z.port == z.bridge_port:
        _fail("zenoh.bridge_port", f"must differ from zenoh.port ({z.port})")
    return z


def _install(value: Any) -> InstallOptions:
    t = _table(value, "install")
    _keys(t, "install", (), ("user", "config_dir", "bin_dir", "stage_dir"))
    d = InstallOptions()
    user = _str(t.get("user", d.user), "install.user")
    if not _USER.match(user):
        _fail("install.user", f"{user!r} is not a user name")
    return InstallOptions(user=user,
                          config_dir=_absolute(t.get("config_dir", d.config_dir), "install.config_dir"),
                          bin_dir=_absolute(t.get("bin_dir", d.bin_dir), "install.bin_dir"),
                          stage_dir=_path(t.get("stage_dir", d.stage_dir), "install.stage_dir"))


def _routers(value: Any) -> tuple[Router, ...]:
    if not isinstance(value, list):
        _fail("routers", "must be an array of tables ([[routers]])")
    out: list[Router] = []
    for i, item in enumerate(value):
        p = f"routers[{i}]"
        t = _table(item, p)
        _keys(t, p, ("name", "host"), ("address", "port"))
        name = _str(t["name"], f"{p}.name")
        if not _NAME.match(name):
            _fail(f"{p}.name", f"{name!r}: use a letter, then letters, digits, '_' or '-'")
        host = _host(t["host"], f"{p}.host")
        address = check_address(t.get("address", host.rpartition("@")[2]), f"{p}.address")
        out.append(Router(name=name, host=host, address=address,
                          port=_int(t.get("port", 7447), f"{p}.port", 1, 65535)))
    _unique([r.name for r in out], "routers", "name")
    return tuple(out)


def _robot(item: Any, p: str) -> Robot:
    t = _table(item, p)
    _keys(t, p, ("id", "host", "interface", "backend"),
          ("address", "device", "pose", "radius", "gain", "agent", "bridge"))
    rid = _int(t["id"], f"{p}.id", 0, 2**31 - 1)
    host = _host(t["host"], f"{p}.host")
    address = check_address(t.get("address", host.rpartition("@")[2]), f"{p}.address")
    iface = _str(t["interface"], f"{p}.interface")
    if not _IFACE.match(iface):
        _fail(f"{p}.interface", f"{iface!r} is not a network interface name")
    backend = _choice(t["backend"], f"{p}.backend", BACKENDS)
    device = t.get("device", "/dev/kobuki")
    if "device" in t and backend != "kobuki":
        _fail(f"{p}.device", f"only the kobuki backend has a serial device (backend is {backend!r})")
    device = _absolute(device, f"{p}.device")
    pose = None
    if "pose" in t:
        v = t["pose"]
        if not isinstance(v, list) or len(v) != 3:
            _fail(f"{p}.pose", f"must be [x, y, theta], got {v!r}")
        pose = tuple(_num(x, f"{p}.pose[{j}]") for j, x in enumerate(v))
    radius = _num(t["radius"], f"{p}.radius", ge=0.0) if "radius" in t else None
    gain = None
    if "gain" in t:
        v = t["gain"]
        if not isinstance(v, list) or len(v) != 2:
            _fail(f"{p}.gain", f"must be [kx, ky], got {v!r}")
        gain = tuple(_num(x, f"{p}.gain[{j}]", gt=0.0) for j, x in enumerate(v))
    agent = _agent_table(t.get("agent", {}), f"{p}.agent")
    bridge = _bridge_table(t.get("bridge", {}), f"{p}.bridge")
    return Robot(id=rid, host=host, address=address, interface=iface, backend=backend,
                 device=device, pose=pose, radius=radius, gain=gain, agent=agent, bridge=bridge)


def _unique(values: list, path: str, what: str) -> None:
    seen: dict[Any, int] = {}
    for i, v in enumerate(values):
        if v in seen:
            _fail(f"{path}[{i}].{what}",
                  f"{v!r} is used twice ({path}[{seen[v]}] and {path}[{i}])")
        seen[v] = i


def parse_inventory(data: Mapping[str, Any], base_dir: str | Path = ".", source: str = "") -> Inventory:
    """Validate an inventory mapping (as read by ``tomllib``). Pure."""
    t = _table(data, "inventory")
    _keys(t, "", ("fleet", "robots"),
          ("description", "scenario", "agent", "bridge", "zenoh", "install", "routers"))
    fleet = _str(t["fleet"], "fleet")
    if not _FLEET.match(fleet):
        _fail("fleet", f"{fleet!r} is not a valid name (1-64 letters, digits, '_', '-')")
    description = t.get("description", "")
    if not isinstance(description, str):
        _fail("description", "must be a string")
    if "scenario" not in t:
        _fail("scenario", "missing: give a bundled name or path, or a [scenario] table")
    ref, table = None, None
    sc = t["scenario"]
    if isinstance(sc, str):
        ref = _str(sc, "scenario")
        p = Path(ref)
        if p.suffix == ".toml" or len(p.parts) > 1:
            p = p if p.is_absolute() else Path(base_dir) / p
            if not p.is_file():
                _fail("scenario", f"file not found: {p}")
            ref = str(p.resolve())
    elif isinstance(sc, Mapping):
        table = dict(sc)
        if "robots" in table:
            _fail("scenario.robots", "not allowed: the robots come from [[robots]]")
        for k in ("workspace", "params"):
            if k not in table:
                _fail(f"scenario.{k}", "missing required key")
    else:
        _fail("scenario", "must be a scenario name or path, or a table")
    robots_raw = t["robots"]
    if not isinstance(robots_raw, list) or not robots_raw:
        _fail("robots", "must be a non-empty array of tables ([[robots]])")
    robots = tuple(_robot(item, f"robots[{i}]") for i, item in enumerate(robots_raw))
    _unique([r.id for r in robots], "robots", "id")
    _unique([r.hostname.lower() for r in robots], "robots", "host")
    _unique([r.address.lower() for r in robots], "robots", "address")
    zenoh = _zenoh(t.get("zenoh", {}))
    routers = _routers(t.get("routers", []))
    taken = {r.address.lower(): f"robots[{i}]" for i, r in enumerate(robots)}
    for i, r in enumerate(routers):
        if r.address.lower() in taken and r.port in (zenoh.port, zenoh.bridge_port):
            _fail(f"routers[{i}].address",
                  f"{r.address}:{r.port} is also the endpoint of {taken[r.address.lower()]}")
    if zenoh.mode == "client" and not routers:
        _fail("zenoh.mode", "client mode needs at least one [[routers]] entry")
    return Inventory(
        fleet=fleet, robots=robots, scenario_ref=ref, scenario_table=table,
        description=description,
        agent=_agent_table(t.get("agent", {}), "agent"),
        bridge=_bridge_table(t.get("bridge", {}), "bridge"),
        zenoh=zenoh, install=_install(t.get("install", {})), routers=routers,
        base_dir=str(Path(base_dir).resolve()), source=source)


def load_inventory(path: str | Path) -> Inventory:
    """Read and validate the inventory at ``path``; errors are prefixed with the file name."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise InventoryError(f"{p}: no such inventory file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InventoryError(f"{p}: cannot read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise InventoryError(f"{p}: invalid TOML: {exc}") from None
    try:
        return parse_inventory(data, p.parent, str(p))
    except InventoryError as exc:
        raise InventoryError(f"{p}: {exc}") from None
