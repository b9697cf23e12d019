"""Fleet inventory: one TOML file describing a fleet, its robots and laptops (docs/deploy.md).

:func:`parse_inventory` validates an already-read mapping and is pure; :func:`load_inventory`
reads the file. Every error is an :class:`~swarm.validation.InventoryError` naming the key path, e.g.
``robots[2].id: 3 is used twice (robots[0] and robots[2])``; array indices count from 0.

Schema (keys not listed are rejected):

- ``fleet`` (letters, digits, ``_``, ``-``; the Zenoh key namespace), ``description`` (optional);
- the scenario, exactly one of: ``scenario = "NAME-or-PATH"`` (a bundled scenario or a TOML path
  relative to the inventory) or a ``[scenario]`` table with the scenario keys of
  ``swarm/mission/scenario.py`` except ``[[robots]]`` (the robots come from this inventory);
- ``[agent]`` (optional): fleet-wide agent settings of docs/protocol.md (``estimator``,
  ``weight_law``, ``initial_weight``, ``control_hz``, ``status_hz``, ``[agent.timeouts]``,
  ``[agent.workspace]``: the robots' room over the scenario's, its ``map`` relative to the
  inventory; ``deploy render`` copies the map into the bundles);
- ``[bridge]`` (optional): fleet-wide drive settings (``watchdog_s``, default 0.5);
- ``[zenoh]`` (optional): ``security`` ("mtls" default, or "none" for a closed bench network),
  ``mode`` ("peer" default, or "client" through the routers), ``port`` (agent listener, 7447),
  ``bridge_port`` (7448), ``multicast`` (true), ``multicast_address`` ("224.0.0.224:7446"),
  ``lease_ms`` (2000), ``open_timeout_ms`` (3000);
- ``[install]`` (optional): ``user`` (service user, "turtlebot"), ``config_dir``
  ("/etc/swarm"), ``bin_dir`` (where ``swarm`` and ``swarm-bridge`` are installed,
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
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from swarm.validation import (
    InventoryError,
    array,
    boolean,
    check_keys,
    choice,
    errors_as,
    fail,
    get,
    integer,
    item,
    join,
    number,
    read_toml,
    string,
    table,
    vector,
)

BACKENDS = ("kobuki", "ros2")
SECURITY = ("mtls", "none")
MODES = ("peer", "client")
AGENT_KEYS = ("estimator", "weight_law", "initial_weight", "control_hz", "status_hz", "timeouts",
              "workspace")
AGENT_TIMEOUT_KEYS = ("neighbour_s", "pose_s")
BRIDGE_KEYS = ("watchdog_s", "namespace", "extra")

_FLEET = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_-]{0,62}$")
_LABEL = re.compile(r"^(?!-)[A-Za-z0-9-]{1,63}(?<!-)$")
_USER = re.compile(r"^[A-Za-z_][A-Za-z0-9_.-]{0,31}$")
_IFACE = re.compile(r"^[A-Za-z0-9_.:-]{1,15}$")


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


def check_address(value: Any, path: str) -> str:
    """An IP address literal or a DNS host name (what an endpoint may point at)."""
    s = string(value, path)
    try:
        ipaddress.ip_address(s)
        return s
    except ValueError:
        pass
    if len(s) > 253 or not all(_LABEL.match(part) for part in s.rstrip(".").split(".")) \
            or s.replace(".", "").isdigit():
        fail(path, f"{s!r} is not an IP address or a host name")
    return s


def _host(value: Any, path: str) -> str:
    s = string(value, path)
    user, at, name = s.rpartition("@")
    if at and not _USER.match(user):
        fail(path, f"{s!r}: bad ssh user {user!r}")
    if name.startswith("-"):
        fail(path, f"{s!r} is not a host name")
    check_address(name, path)
    return s


def check_multicast(value: Any, path: str) -> str:
    """A multicast group ``ip:port``."""
    s = string(value, path)
    ip, sep, port = s.rpartition(":")
    try:
        addr = ipaddress.ip_address(ip.strip("[]"))
        ok = sep and addr.is_multicast and 1 <= int(port) <= 65535
    except ValueError:
        ok = False
    if not ok:
        fail(path, f"{s!r} is not a multicast group like '224.0.0.224:7446'")
    return s


def _absolute(value: Any, path: str) -> str:
    s = string(value, path)
    if not s.startswith("/") or any(c in s for c in " \t\n'\"$`\\"):
        fail(path, f"must be an absolute path without spaces or quotes, got {s!r}")
    return s


def _path(value: Any, path: str) -> str:
    s = string(value, path)
    if any(c in s for c in " \t\n'\"$`\\~") or s.startswith("-") or ".." in s.split("/"):
        fail(path, f"must be a plain path without spaces, quotes, '~' or '..', got {s!r}")
    return s


# ------------------------------------------------------------------------------------------
# Sections
# ------------------------------------------------------------------------------------------


def _agent_table(value: Any, path: str) -> dict[str, Any]:
    t = dict(table(value, path))
    check_keys(t, path, (), AGENT_KEYS)
    if "timeouts" in t:
        tt = table(t["timeouts"], f"{path}.timeouts")
        check_keys(tt, f"{path}.timeouts", (), AGENT_TIMEOUT_KEYS)
        for k, v in tt.items():
            number(v, f"{path}.timeouts.{k}", gt=0.0)
        t["timeouts"] = dict(tt)
    for k in ("initial_weight",):
        if k in t:
            number(t[k], f"{path}.{k}")
    for k in ("control_hz", "status_hz"):
        if k in t:
            number(t[k], f"{path}.{k}", gt=0.0)
    for k in ("estimator", "weight_law"):
        if k in t:
            string(t[k], f"{path}.{k}")
    if "workspace" in t:  # checked in full as the agent's config (``render._check_agent``)
        t["workspace"] = dict(table(t["workspace"], f"{path}.workspace"))
        if "map" in t["workspace"]:
            string(t["workspace"]["map"], f"{path}.workspace.map", nonblank=True)
    return t


def _bridge_table(value: Any, path: str) -> dict[str, Any]:
    t = dict(table(value, path))
    check_keys(t, path, (), BRIDGE_KEYS)
    if "watchdog_s" in t:
        w = number(t["watchdog_s"], f"{path}.watchdog_s", gt=0.0)
        if w > 5.0:
            fail(f"{path}.watchdog_s", f"must be <= 5 s (a robot must stop soon), got {w:g}")
    if "namespace" in t:
        string(t["namespace"], f"{path}.namespace")
    if "extra" in t:
        t["extra"] = dict(table(t["extra"], f"{path}.extra"))
    return t


def _zenoh(value: Any) -> ZenohOptions:
    t = table(value, "zenoh")
    check_keys(t, "zenoh", (), ("security", "mode", "port", "bridge_port", "multicast",
                                "multicast_address", "lease_ms", "open_timeout_ms"))
    d = ZenohOptions()
    z = ZenohOptions(
        security=choice(t.get("security", d.security), "zenoh.security", SECURITY),
        mode=choice(t.get("mode", d.mode), "zenoh.mode", MODES),
        port=integer(t.get("port", d.port), "zenoh.port", ge=1, le=65535),
        bridge_port=integer(t.get("bridge_port", d.bridge_port), "zenoh.bridge_port", ge=1, le=65535),
        multicast=boolean(t.get("multicast", d.multicast), "zenoh.multicast"),
        multicast_address=check_multicast(t.get("multicast_address", d.multicast_address),
                                          "zenoh.multicast_address"),
        lease_ms=integer(t.get("lease_ms", d.lease_ms), "zenoh.lease_ms", ge=200, le=60000),
        open_timeout_ms=integer(t.get("open_timeout_ms", d.open_timeout_ms),
                                "zenoh.open_timeout_ms", ge=100, le=60000),
    )
    if z.port == z.bridge_port:
        fail("zenoh.bridge_port", f"must differ from zenoh.port ({z.port})")
    return z


def _install(value: Any) -> InstallOptions:
    t = table(value, "install")
    check_keys(t, "install", (), ("user", "config_dir", "bin_dir", "stage_dir"))
    d = InstallOptions()
    user = string(t.get("user", d.user), "install.user")
    if not _USER.match(user):
        fail("install.user", f"{user!r} is not a user name")
    return InstallOptions(user=user,
                          config_dir=_absolute(t.get("config_dir", d.config_dir), "install.config_dir"),
                          bin_dir=_absolute(t.get("bin_dir", d.bin_dir), "install.bin_dir"),
                          stage_dir=_path(t.get("stage_dir", d.stage_dir), "install.stage_dir"))


def _routers(value: Any) -> tuple[Router, ...]:
    entries = array(value, "routers", form="an array of tables ([[routers]])")
    out: list[Router] = []
    for i, entry in enumerate(entries):
        p = item("routers", i)
        t = table(entry, p)
        check_keys(t, p, ("name", "host"), ("address", "port"))
        name = string(t["name"], f"{p}.name")
        if not _NAME.match(name):
            fail(f"{p}.name", f"{name!r}: use a letter, then letters, digits, '_' or '-'")
        host = _host(t["host"], f"{p}.host")
        address = check_address(t.get("address", host.rpartition("@")[2]), f"{p}.address")
        out.append(Router(name=name, host=host, address=address,
                          port=integer(t.get("port", 7447), f"{p}.port", ge=1, le=65535)))
    _unique([r.name for r in out], "routers", "name")
    return tuple(out)


def _robot(entry: Any, p: str) -> Robot:
    t = table(entry, p)
    check_keys(t, p, ("id", "host", "interface", "backend"),
               ("address", "device", "pose", "radius", "gain", "agent", "bridge"))
    rid = integer(t["id"], f"{p}.id", ge=0, le=2**31 - 1)
    host = _host(t["host"], f"{p}.host")
    address = check_address(t.get("address", host.rpartition("@")[2]), f"{p}.address")
    iface = string(t["interface"], f"{p}.interface")
    if not _IFACE.match(iface):
        fail(f"{p}.interface", f"{iface!r} is not a network interface name")
    backend = choice(t["backend"], f"{p}.backend", BACKENDS)
    device = t.get("device", "/dev/kobuki")
    if "device" in t and backend != "kobuki":
        fail(f"{p}.device", f"only the kobuki backend has a serial device (backend is {backend!r})")
    device = _absolute(device, f"{p}.device")
    pose = None
    if "pose" in t:
        x, y, theta = vector(t["pose"], join(p, "pose"), 3, form="[x, y, theta]")
        pose = (x, y, theta)
    radius = number(t["radius"], f"{p}.radius", ge=0.0) if "radius" in t else None
    gain = None
    if "gain" in t:
        kx, ky = vector(t["gain"], join(p, "gain"), 2, form="[kx, ky]", gt=0.0)
        gain = (kx, ky)
    agent = _agent_table(t.get("agent", {}), f"{p}.agent")
    bridge = _bridge_table(t.get("bridge", {}), f"{p}.bridge")
    return Robot(id=rid, host=host, address=address, interface=iface, backend=backend,
                 device=device, pose=pose, radius=radius, gain=gain, agent=agent, bridge=bridge)


def _unique(values: list, path: str, what: str) -> None:
    seen: dict[Any, int] = {}
    for i, v in enumerate(values):
        if v in seen:
            fail(f"{path}[{i}].{what}",
                 f"{v!r} is used twice ({path}[{seen[v]}] and {path}[{i}])")
        seen[v] = i


@errors_as(InventoryError)
def parse_inventory(data: Mapping[str, Any], base_dir: str | Path = ".", source: str = "") -> Inventory:
    """Validate an inventory mapping (as read by ``tomllib``). Pure."""
    t = table(data, "inventory")
    check_keys(t, "", ("fleet", "robots"),
               ("description", "scenario", "agent", "bridge", "zenoh", "install", "routers"))
    fleet = string(t["fleet"], "fleet")
    if not _FLEET.match(fleet):
        fail("fleet", f"{fleet!r} is not a valid name (1-64 letters, digits, '_', '-')")
    description = get(t, "description", string, "", nonempty=False)
    if "scenario" not in t:
        fail("scenario", "missing: give a bundled name or path, or a [scenario] table")
    ref, scenario_table = None, None
    sc = t["scenario"]
    if isinstance(sc, str):
        ref = string(sc, "scenario")
        p = Path(ref)
        if p.suffix == ".toml" or len(p.parts) > 1:
            p = p if p.is_absolute() else Path(base_dir) / p
            if not p.is_file():
                fail("scenario", f"file not found: {p}")
            ref = str(p.resolve())
    elif isinstance(sc, Mapping):
        scenario_table = dict(sc)
        if "robots" in scenario_table:
            fail("scenario.robots", "not allowed: the robots come from [[robots]]")
        for k in ("workspace", "params"):
            if k not in scenario_table:
                fail(f"scenario.{k}", "missing required key")
    else:
        fail("scenario", "must be a scenario name or path, or a table")
    robots_raw = array(t["robots"], "robots", form="a non-empty array of tables ([[robots]])")
    if not robots_raw:
        fail("robots", "must be a non-empty array of tables ([[robots]])")
    robots = tuple(_robot(entry, item("robots", i)) for i, entry in enumerate(robots_raw))
    _unique([r.id for r in robots], "robots", "id")
    _unique([r.hostname.lower() for r in robots], "robots", "host")
    _unique([r.address.lower() for r in robots], "robots", "address")
    zenoh = _zenoh(t.get("zenoh", {}))
    routers = _routers(t.get("routers", []))
    taken = {r.address.lower(): f"robots[{i}]" for i, r in enumerate(robots)}
    for i, r in enumerate(routers):
        if r.address.lower() in taken and r.port in (zenoh.port, zenoh.bridge_port):
            fail(f"routers[{i}].address",
                 f"{r.address}:{r.port} is also the endpoint of {taken[r.address.lower()]}")
    if zenoh.mode == "client" and not routers:
        fail("zenoh.mode", "client mode needs at least one [[routers]] entry")
    return Inventory(
        fleet=fleet, robots=robots, scenario_ref=ref, scenario_table=scenario_table,
        description=description,
        agent=_agent_table(t.get("agent", {}), "agent"),
        bridge=_bridge_table(t.get("bridge", {}), "bridge"),
        zenoh=zenoh, install=_install(t.get("install", {})), routers=routers,
        base_dir=str(Path(base_dir).resolve()), source=source)


def load_inventory(path: str | Path) -> Inventory:
    """Read and validate the inventory at ``path``; errors are prefixed with the file name."""
    p = Path(path)
    data = read_toml(p, InventoryError, "inventory")
    with errors_as(InventoryError, p):
        return parse_inventory(data, p.parent, str(p))
