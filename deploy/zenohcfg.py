"""Zenoh configurations of a fleet: robot peers (agent and bridge), routers and the operator.

Every configuration is a plain mapping written as JSON5 (JSON with a comment header) that
``zenoh.Config.from_file`` loads. With ``security = "mtls"`` (the default):

- every link is TLS (``transport/link/protocols = ["tls"]``: a plain TCP link is neither opened
  nor accepted), mutually authenticated against the fleet CA; a connecting side checks the
  listener's certificate against the name it dialled (``verify_name_on_connect``);
- the access-control policy (``access_control``, default deny) identifies the remote by its
  certificate's common name: robot N may put, delete and declare liveliness tokens only under
  ``swarm/<fleet>/N/**`` and may subscribe (data and liveliness) to ``swarm/<fleet>/**``;
  routers may forward anything of the fleet; the operator may only subscribe. Anything else,
  including any key outside the fleet's, is denied.

Each process enforces the policy on what it receives (ingress), so an intruder with a valid
certificate of robot 4 cannot put on robot 1's keys even if it talks to robot 1 directly.
"""

from __future__ import annotations

import ipaddress
import json
from collections.abc import Mapping
from typing import Any

from .certs import OPERATOR_CN, router_cn
from .inventory import Inventory, Robot, Router

#: Data written by the remote: allowed from robot N only under its own prefix.
WRITE_MESSAGES = ["put", "delete", "liveliness_token", "reply"]
#: Interest in the fleet's keys: subscriptions and liveliness queries.
READ_MESSAGES = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]


def host_port(address: str, port: int) -> str:
    """``address:port`` with IPv6 literals in brackets."""
    try:
        if ipaddress.ip_address(address).version == 6:
            return f"[{address}]:{port}"
    except ValueError:
        pass
    return f"{address}:{port}"


def endpoint(protocol: str, address: str, port: int) -> str:
    """A Zenoh endpoint such as ``tls/10.0.0.1:7447``."""
    return f"{protocol}/{host_port(address, port)}"


def listen_endpoint(protocol: str, address: str, port: int) -> str:
    """The listener of a laptop: bound to its address when that is an IP literal, else to every
    IPv4 address (a DNS-named laptop may change its IP)."""
    try:
        ipaddress.ip_address(address)
        return endpoint(protocol, address, port)
    except ValueError:
        return endpoint(protocol, "0.0.0.0", port)


def agent_endpoint(inv: Inventory, robot: Robot) -> str:
    return endpoint(inv.zenoh.protocol, robot.address, inv.zenoh.port)


def bridge_endpoint(inv: Inventory, robot: Robot) -> str:
    return endpoint(inv.zenoh.protocol, robot.address, inv.zenoh.bridge_port)


def router_endpoint(inv: Inventory, router: Router) -> str:
    return endpoint(inv.zenoh.protocol, router.address, router.port)


def acl_policy(inv: Inventory) -> dict[str, Any]:
    """The fleet's access-control policy (the same in every process of the fleet)."""
    fleet_keys = [f"swarm/{inv.fleet}/**"]
    rules: list[dict[str, Any]] = [
        {"id": "fleet-read", "messages": READ_MESSAGES, "flows": ["ingress", "egress"],
         "permission": "allow", "key_exprs": fleet_keys},
        # What this process sends out (its own data, or a router's forwarding) may go to any
        # member; the receiver's ingress rules decide whether it is accepted.
        {"id": "fleet-send", "messages": WRITE_MESSAGES, "flows": ["egress"],
         "permission": "allow", "key_exprs": fleet_keys},
    ]
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for r in inv.robots:
        rules.append({"id": f"own-{r.id}", "messages": WRITE_MESSAGES, "flows": ["ingress"],
                      "permission": "allow", "key_exprs": [f"swarm/{inv.fleet}/{r.id}/**"]})
        subjects.append({"id": f"robot-{r.id}", "cert_common_names": [str(r.id)]})
        policies.append({"id": f"robot-{r.id}", "rules": ["fleet-read", "fleet-send", f"own-{r.id}"],
                         "subjects": [f"robot-{r.id}"]})
    if inv.routers:
        rules.append({"id": "routed", "messages": WRITE_MESSAGES, "flows": ["ingress"],
                      "permission": "allow", "key_exprs": fleet_keys})
        subjects.append({"id": "routers",
                         "cert_common_names": [router_cn(r.name) for r in inv.routers]})
        policies.append({"id": "routers", "rules": ["fleet-read", "fleet-send", "routed"],
                         "subjects": ["routers"]})
    subjects.append({"id": "operator", "cert_common_names": [OPERATOR_CN]})
    policies.append({"id": "operator", "rules": ["fleet-read", "fleet-send"],
                     "subjects": ["operator"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def _tls(ca: str, cert: str, key: str) -> dict[str, Any]:
    return {"root_ca_certificate": ca, "enable_mtls": True,
            "listen_private_key": key, "listen_certificate": cert,
            "connect_private_key": key, "connect_certificate": cert,
            "verify_name_on_connect": True, "close_link_on_expiration": True}


def _transport(inv: Inventory, tls: dict[str, Any] | None) -> dict[str, Any]:
    z = inv.zenoh
    link: dict[str, Any] = {"protocols": [z.protocol],
                            "tx": {"lease": z.lease_ms, "keep_alive": 4}}
    if tls is not None:
        link["tls"] = tls
    return {"unicast": {"open_timeout": z.open_timeout_ms, "accept_timeout": z.open_timeout_ms},
            "link": link}


def _secure(inv: Inventory, cfg: dict[str, Any], tls: tuple[str, str, str] | None) -> None:
    secure = inv.zenoh.security == "mtls"
    cfg["transport"] = _transport(inv, _tls(*tls) if secure and tls else None)
    if secure:
        cfg["access_control"] = acl_policy(inv)


def robot_config(inv: Inventory, robot: Robot, role: str, tls_dir: str) -> dict[str, Any]:
    """The Zenoh configuration of the ``role`` ("agent" or "bridge") process of ``robot``.

    Peer mode: listens on its laptop's address, connects statically to the other laptops'
    agents (many access points drop multicast) and to the routers; multicast scouting on the
    robot's interface as well when enabled. The bridge listens on ``bridge_port`` and connects to
    its own agent (gossip brings the rest). Client mode: connects to the routers only.
    """
    if role not in ("agent", "bridge"):
        raise ValueError(f"role must be agent or bridge, got {role!r}")
    z = inv.zenoh
    routers = [router_endpoint(inv, r) for r in inv.routers]
    cfg: dict[str, Any] = {"mode": z.mode,
                           "metadata": {"name": f"swarm-{inv.fleet}-{robot.id}-{role}"}}
    if z.mode == "client":
        cfg["listen"] = {"endpoints": []}
        cfg["connect"] = {"endpoints": routers}
        cfg["scouting"] = {"multicast": {"enabled": False}}
    else:
        port = z.port if role == "agent" else z.bridge_port
        if role == "agent":
            connect = [agent_endpoint(inv, r) for r in inv.robots if r.id != robot.id]
            connect.append(bridge_endpoint(inv, robot))
        else:
            connect = [agent_endpoint(inv, robot)]
        cfg["listen"] = {"endpoints": [listen_endpoint(z.protocol, robot.address, port)]}
        cfg["connect"] = {"endpoints": connect + routers}
        multicast: dict[str, Any] = {"enabled": z.multicast}
        if z.multicast:
            multicast.update({"interface": robot.interface, "address": z.multicast_address,
                              "autoconnect": ["router", "peer"], "listen": True})
        cfg["scouting"] = {"multicast": multicast, "gossip": {"enabled": True}}
    cfg["adminspace"] = {"enabled": False}
    _secure(inv, cfg, (f"{tls_dir}/ca.crt", f"{tls_dir}/robot.crt", f"{tls_dir}/robot.key"))
    return cfg


def router_config(inv: Inventory, router: Router, tls_dir: str) -> dict[str, Any]:
    """The Zenoh configuration of a router: listens for the robots, connects to the other
    routers, no multicast scouting (a server is usually on another network)."""
    z = inv.zenoh
    cfg: dict[str, Any] = {
        "mode": "router",
        "metadata": {"name": f"swarm-{inv.fleet}-router-{router.name}"},
        "listen": {"endpoints": [listen_endpoint(z.protocol, router.address, router.port)]},
        "connect": {"endpoints": [router_endpoint(inv, r) for r in inv.routers
                                  if r.name != router.name]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}},
        "adminspace": {"enabled": False},
    }
    _secure(inv, cfg, (f"{tls_dir}/ca.crt", f"{tls_dir}/router.crt", f"{tls_dir}/router.key"))
    return cfg


def operator_config(inv: Inventory, ca: str, cert: str, key: str) -> dict[str, Any]:
    """A read-only session of the operator's machine (``deploy status --live``): connects to
    every agent, bridge and router (peers do not forward for each other), listens nowhere, no
    scouting."""
    z = inv.zenoh
    connect = [ep for r in inv.robots for ep in (agent_endpoint(inv, r), bridge_endpoint(inv, r))
               ] if z.mode == "peer" else []
    connect += [router_endpoint(inv, r) for r in inv.routers]
    cfg: dict[str, Any] = {
        "mode": "peer",
        "metadata": {"name": f"swarm-{inv.fleet}-operator"},
        "listen": {"endpoints": []},
        "connect": {"endpoints": connect},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "adminspace": {"enabled": False},
    }
    _secure(inv, cfg, (ca, cert, key))
    return cfg


def dumps_json5(cfg: Mapping[str, Any], header: str = "") -> str:
    """JSON5 text of ``cfg`` (JSON with a ``//`` comment header)."""
    lines = [f"// {line}".rstrip() for line in header.splitlines()]
    return "\n".join(lines + [json.dumps(cfg, indent=2)]) + "\n"
