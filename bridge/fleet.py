"""``swarm-bridge fleet``: a whole fleet on one machine, with bridges on emulated Kobukis, not simworld.

For every robot of the scenario: a ``KobukiEmulator`` on a pty (in this process), a
``swarm-bridge kobuki`` process on it and a ``swarm agent`` process, all peers on loopback with
multicast off. The agents form a full mesh; each bridge connects to its own agent. The bridge
frame of each robot starts at the scenario's initial pose, so the agents see their workspace
poses. The emulated bases execute the commands exactly (gain 1: the scenario's actuation gains
are not emulated).

``--duration`` counts from the moment every base has driven (all processes are up). It prints
one line per robot every ``status_s``: the emulator's true pose in the workspace, the
number of BaseControls received and whether the base is moving. SIGINT or SIGTERM (or the end of
``--duration``) stops the agents first (each sends a stop), then the bridges (each writes a stop
to its base), then the emulators; every process is ended by its PID. Every process runs through
``swarm.lifeline`` and dies with this one, even when this one is SIGKILLed (then the bases'
own watchdogs stop the robots). The configs and the logs of every process are in ``--out``.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from swarm import lifeline

if TYPE_CHECKING:
    from .kobuki.emulator import KobukiEmulator


#: With --duration: the longest wait for every robot to drive (agents on a cold numba cache
#: compile their kernels first, about a minute).
STARTUP_S = 180.0


@dataclass
class Member:
    """One robot of the fleet: its emulator, processes and initial pose."""

    rid: int
    pose: tuple[float, float, float]
    emulator: KobukiEmulator
    bridge: subprocess.Popen | None = None
    agent: subprocess.Popen | None = None


def _workspace_pose(pose0, truth):
    x0, y0, th0 = pose0
    x, y, th = truth
    c, s = math.cos(th0), math.sin(th0)
    return x0 + c * x - s * y, y0 + s * x + c * y, math.remainder(th0 + th, 2 * math.pi)


def run_fleet(scenario: str, out: Path, duration_s: float | None = None, status_s: float = 2.0,
              fleet: str = "emu", stop: threading.Event | None = None,
              printer=print) -> int:
    """Run the fleet until ``stop`` is set or ``duration_s`` passed; 0 when every process
    ended cleanly (exit 0)."""
    from swarm.mission.scenario import load_scenario
    from swarm.transport import free_ports

    from .kobuki.emulator import KobukiEmulator

    sc = load_scenario(scenario)
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    ids = [int(r) for r in sc.ids()]
    poses = [(float(x), float(y), float(th)) for x, y, th in sc.poses()]
    ports = free_ports(2 * len(ids))
    agent_port = dict(zip(ids, ports[:len(ids)]))
    bridge_port = dict(zip(ids, ports[len(ids):]))
    stop = stop or threading.Event()
    members: list[Member] = []
    logs = []

    env = dict(os.environ, **lifeline.parent_env())

    def popen(role, module, args, name):
        """Start ``python -m module args`` through ``swarm.lifeline``: it dies with this
        process, even when this one is SIGKILLed."""
        fh = open(out / f"{name}.log", "w")
        logs.append(fh)
        return subprocess.Popen(lifeline.child_argv(role, module, args), stdout=fh,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env)

    sc_ref = scenario if not str(scenario).endswith(".toml") else str(Path(scenario).resolve())
    try:
        for rid, pose in zip(ids, poses):
            emu = KobukiEmulator(out / f"kobuki{rid}").start()
            m = Member(rid, pose, emu)
            members.append(m)
            connect = [f"tcp/127.0.0.1:{agent_port[j]}" for j in ids if j != rid]
            connect.append(f"tcp/127.0.0.1:{bridge_port[rid]}")
            (out / f"agent-{rid}.toml").write_text(
                f'fleet = "{fleet}"\nrobot = {rid}\nscenario = {json.dumps(sc_ref)}\n[zenoh]\n'
                f'listen = ["tcp/127.0.0.1:{agent_port[rid]}"]\nconnect = {json.dumps(connect)}\n'
                'multicast = false\nlease_ms = 1000\n')
            (out / f"bridge-{rid}.toml").write_text(
                f'fleet = "{fleet}"\nrobot = {rid}\n[zenoh]\n'
                f'listen = ["tcp/127.0.0.1:{bridge_port[rid]}"]\n'
                f'connect = ["tcp/127.0.0.1:{agent_port[rid]}"]\nmulticast = false\n'
                f'lease_ms = 1000\n[kobuki]\ndevice = {json.dumps(emu.path)}\n'
                f'initial_pose = [{pose[0]!r}, {pose[1]!r}, {pose[2]!r}]\n'
                'reconnect_interval_s = 0.2\n')
            m.bridge = popen("bridge", "bridge.cli", ["kobuki", "--robot", str(rid), "--config",
                                                       str(out / f"bridge-{rid}.toml")],
                             f"bridge-{rid}")
        for m in members:
            m.agent = popen("agent", "swarm.cli", ["agent", "--config",
                                                   str(out / f"agent-{m.rid}.toml")],
                            f"agent-{m.rid}")
        printer(f"swarm-bridge fleet: {len(members)} robots of {sc.name} on emulated Kobukis, "
                f"fleet {fleet!r}; logs and configs in {out}")
        t0 = time.monotonic()
        t_up = None  # when every base drove for the first time: --duration counts from then
        while not stop.wait(status_s):
            now = time.monotonic()
            if t_up is None and all(any(c[1] != 0 for c in m.emulator.base_controls())
                                    for m in members):
                t_up = now
                printer(f"  every robot drives, {now - t0:.1f} s after the start")
            for m in members:
                x, y, th = _workspace_pose(m.pose, m.emulator.truth())
                sent = m.emulator.base_controls()
                moving = bool(sent) and sent[-1][1] != 0
                dead = [n for n, p in (("bridge", m.bridge), ("agent", m.agent))
                        if p is not None and p.poll() is not None]
                printer(f"  t={now - t0:6.1f} s robot {m.rid}: x={x:.3f} y={y:.3f} "
                        f"theta={th:+.3f} {'moving' if moving else 'stopped'}, "
                        f"{len(sent)} commands" + (f"; exited: {', '.join(dead)}" if dead else ""))
            if duration_s is not None and (now - (t_up if t_up is not None else t0)
                                           >= (duration_s if t_up is not None else STARTUP_S)):
                if t_up is None:
                    printer(f"swarm-bridge fleet: not every robot drove within {STARTUP_S:.0f} s")
                break
    finally:
        codes = {}
        for role in ("agent", "bridge"):
            for m in members:
                p = getattr(m, role)
                if p is not None and p.poll() is None:
                    p.send_signal(signal.SIGTERM)
            for m in members:
                p = getattr(m, role)
                if p is None:
                    continue
                try:
                    codes[f"{role}-{m.rid}"] = p.wait(20)
                except subprocess.TimeoutExpired:
                    p.kill()  # by its PID
                    codes[f"{role}-{m.rid}"] = p.wait(10)
        for m in members:
            m.emulator.stop()
        for fh in logs:
            fh.close()
    bad = {k: c for k, c in codes.items() if c != 0}
    for m in members:
        x, y, th = _workspace_pose(m.pose, m.emulator.truth())
        last = m.emulator.base_controls()
        printer(f"robot {m.rid}: final x={x:.3f} y={y:.3f} theta={th:+.3f}; last BaseControl "
                f"speed {last[-1][1] if last else '-'} mm/s")
    printer("swarm-bridge fleet: stopped" + (f"; non-zero exits: {bad}" if bad else ", all exited 0"))
    return 0 if not bad else 1
