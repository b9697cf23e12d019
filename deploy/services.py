"""Processes ``deploy`` runs itself: the Zenoh router, the Kobuki stop, the live fleet view.

- ``run_router(config)``: the eclipse-zenoh package as a router (``deploy router --config``),
  until SIGINT or SIGTERM, for the ``swarm-router`` systemd unit.
- ``kobuki_stop(device)``: a zero BaseControl command straight on the serial port, the bridge
  unit's ``ExecStopPost`` (whatever ended the bridge, the base is told to stop).
- ``watch(inventory, certs)``: a read-only operator session (certificate CN "operator") that
  collects the fleet's liveliness tokens and status messages for a few seconds
  (``deploy status --live``).
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from swarm.signals import stop_on_signals

from .inventory import Inventory


def run_router(config: str | Path, ready=None) -> int:
    """Run a Zenoh router with the JSON5 ``config`` until SIGINT/SIGTERM; 0 on a clean stop."""
    import zenoh

    zenoh.init_log_from_env_or("error")
    conf = zenoh.Config.from_file(str(config))
    stop = threading.Event()
    stop_on_signals(stop)
    session = zenoh.open(conf)
    try:
        print(f"zenoh router {session.info.zid()} up with {config}", flush=True)
        if ready is not None:
            ready()
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
    print("zenoh router stopped", flush=True)
    return 0


def _kobuki_stop_frame() -> bytes:
    try:
        from bridge.kobuki.commands import encode_base_control

        return encode_base_control(0, 0)
    except ImportError:  # the frame by hand: AA 55, length 4+2, BaseControl id 1 len 4, 0, 0
        payload = bytes([1, 4, 0, 0, 0, 0])
        cs = len(payload)
        for b in payload:
            cs ^= b
        return bytes([0xAA, 0x55, len(payload)]) + payload + bytes([cs])


def kobuki_stop(device: str, repeat: int = 3) -> int:
    """Write a zero-velocity BaseControl to the Kobuki at ``device`` (115200 8N1 raw)."""
    import termios
    import tty

    frame = _kobuki_stop_frame()
    fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    try:
        if os.isatty(fd):
            tty.setraw(fd)
            attrs = termios.tcgetattr(fd)
            attrs[4] = attrs[5] = termios.B115200
            attrs[2] = (attrs[2] & ~(termios.PARENB | termios.CSTOPB | termios.CSIZE)) \
                | termios.CS8 | termios.CLOCAL | termios.CREAD
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        for _ in range(repeat):
            os.write(fd, frame)
            time.sleep(0.02)
        if os.isatty(fd):
            termios.tcdrain(fd)
    finally:
        os.close(fd)
    return 0


@dataclass
class RobotView:
    """What the operator session saw of one robot."""

    agent_alive: bool = False
    drive_alive: bool = False
    status: dict[str, dict] = field(default_factory=dict)   # role -> values


def watch(inv: Inventory, ca: str, cert: str, key: str, seconds: float = 3.0,
          config=None) -> tuple[dict[int, RobotView], int]:
    """Liveliness and status of every robot seen within ``seconds``; also the number of peers
    the session reached."""
    import json

    import zenoh

    from swarm import keys, wire

    from .zenohcfg import operator_config

    zenoh.init_log_from_env_or("error")
    conf = zenoh.Config()
    cfg = config if config is not None else operator_config(inv, ca, cert, key)
    for k, v in cfg.items():
        conf.insert_json5(k, json.dumps(v))
    views = {r.id: RobotView() for r in inv.robots}
    lock = threading.Lock()

    def on_status(sample) -> None:
        parsed = keys.parse(str(sample.key_expr))
        if parsed is None or parsed[0] != inv.fleet or parsed[1] not in views:
            return
        try:
            msg = wire.decode(sample.payload.to_bytes(), "status", parsed[1])
        except wire.WireError:
            return
        with lock:
            views[parsed[1]].status[msg.role] = dict(msg.values)

    def on_alive(sample) -> None:
        parsed = keys.parse(str(sample.key_expr))
        if parsed is None or parsed[1] not in views:
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        with lock:
            if parsed[2] == "alive/agent":
                views[parsed[1]].agent_alive = alive
            elif parsed[2] == "alive/drive":
                views[parsed[1]].drive_alive = alive

    session = zenoh.open(conf)
    try:
        session.declare_subscriber(keys.every(inv.fleet, "status"), on_status)
        session.liveliness().declare_subscriber(f"swarm/{inv.fleet}/*/alive/*", on_alive,
                                                history=True)
        time.sleep(seconds)
        peers = len(list(session.info.peers_zid())) + len(list(session.info.routers_zid()))
        with lock:
            return {k: RobotView(v.agent_alive, v.drive_alive, dict(v.status))
                    for k, v in views.items()}, peers
    finally:
        session.close()
