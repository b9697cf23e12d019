"""A fleet's estimator stream, deterministic: the world process's drive code and the agents'
nodes on one virtual clock, no processes, no network, no load.

Usage: python bench/fleet_emulated.py [--scenario paper-15] [--seeds 1,2,3] [--duration 20]
       [--estimator wls] [--pairing timeline,lockstep] [--latency-ms 1.667]

``simworld.process.drive.WorldNode`` (the world process's drive layer: the scenario's
``[sensing]`` model, the localisation noise, poses at the sensor rate naming the command each
twist was executed under) ticks at its pose rate (60 Hz for 20 Hz control); one
``swarm.node.AgentNode`` per robot ticks at the launcher's phases (robot k of n at k / n of the
control period); every pose, command and state is delivered ``--latency-ms`` late (rounded to
the 600 Hz grid the clock runs on). At one instant: deliveries, then the world's tick (poses
out, the commands that arrived taken, one pose period of physics), then the agents due. What
differs from a process fleet is only what the machine adds: no jitter, no late ticks.

``--pairing``: ``timeline`` the agent pairs on the drive's timeline (``DriveTimeline``, what
``wls`` does in a fleet), ``lockstep`` the pairing of before (the last command held over the
step, only twists that name it). Prints per seed and pairing robot 1's estimate settling (2 %,
s; inf: not settled at the end) and final K_hat, the median over the robots of the settling and
of the final error; and the lockstep world's robot-1 settling on the same seed.
"""

from __future__ import annotations

import argparse
import dataclasses
import heapq
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a clone, no install

from simworld.lockstep import run_lockstep  # noqa: E402
from simworld.process.drive import WorldNode  # noqa: E402
from swarm import keys  # noqa: E402
from swarm.agent import Agent  # noqa: E402
from swarm.mission.build import agent_params_of, workspace_of  # noqa: E402
from swarm.mission.scenario import Scenario, load_scenario  # noqa: E402
from swarm.node import AgentNode  # noqa: E402

FLEET = "emu"
GRID_HZ = 600


class Links:
    """Every message delivered ``latency_units`` grid steps after it is sent, in send order."""

    def __init__(self, latency_units: int) -> None:
        self.latency = latency_units
        self._queue: list[tuple[int, int, int, str, bytes]] = []
        self._order = 0

    def send(self, g: int, dest: int, key: str, payload: bytes) -> None:
        """Sent at grid step ``g`` to ``dest`` (an agent's index; -1: the world)."""
        heapq.heappush(self._queue, (g + self.latency, self._order, dest, key, payload))
        self._order += 1

    def due(self, g: int) -> list[tuple[int, str, bytes]]:
        """(dest, key, payload) of the messages due by grid step ``g``."""
        out = []
        while self._queue and self._queue[0][0] <= g:
            _, _, dest, key, payload = heapq.heappop(self._queue)
            out.append((dest, key, payload))
        return out


def run(sc: Scenario, estimator: str, duration: float, pairing: str,
        latency_units: int) -> tuple[np.ndarray, np.ndarray]:
    """(t (T,), K_hat (T, n, 2)) at the control rate of the emulated fleet."""
    params, ws = agent_params_of(sc, estimator), workspace_of(sc)
    wall0, clock = 1.0e9, [0.0]

    def wall() -> float:
        return wall0 + clock[0]

    pose_hz = sc.drive.pose_hz(sc.control_hz)
    world = WorldNode(sc, FLEET, 1.0 / pose_hz, 7, wall)
    robots = list(sc.robots)
    n = len(robots)
    nodes = []
    for r in robots:
        node = AgentNode(FLEET, Agent(r.id, params, ws), neighbour_timeout_s=1.0,
                         pose_timeout_s=0.5, epoch_ns=1000 + r.id, wall_clock=wall,
                         wall_of=lambda t: wall0 + t)
        if pairing == "lockstep":
            node._timed = False  # the pairing of before, for the comparison
        nodes.append(node)
    wper, aper = round(GRID_HZ / pose_hz), round(GRID_HZ / sc.control_hz)
    if abs(wper - GRID_HZ / pose_hz) > 1e-9 or abs(aper - GRID_HZ / sc.control_hz) > 1e-9:
        raise SystemExit(f"rates {pose_hz:g} / {sc.control_hz:g} Hz are not on the "
                         f"{GRID_HZ} Hz grid")
    phase = [round(aper * k / n) for k in range(n)]
    pose_dest = {keys.topic(FLEET, r.id, "pose"): k for k, r in enumerate(robots)}
    links = Links(latency_units)
    inbox: list[list[tuple[str, bytes, float]]] = [[] for _ in robots]
    cmdbox: list[tuple[str, bytes, float]] = []
    ts, ks = [], []
    for g in range(-wper, round(duration * GRID_HZ) + 1):
        t = g / GRID_HZ
        clock[0] = t
        for dest, key, payload in links.due(g):
            (cmdbox if dest < 0 else inbox[dest]).append((key, payload, t))
        if g % wper == 0:
            for key, data in world.pose_messages(world.measured()):
                links.send(g, pose_dest[key], key, data)
            if g >= 0:
                world.tick(t, cmdbox, t)
                cmdbox = []
        due = [] if g < 0 else [k for k in range(n) if g % aper == phase[k]]
        for k in due:
            got, inbox[k] = inbox[k], []
            res = nodes[k].tick(t, gossip=[x for x in got if "/state" in x[0]],
                                poses=[x for x in got if x[0].endswith("/pose")])
            for key, payload in res.publish:  # commands to the world, states to the others
                to = [-1] if key.endswith("/cmd") else [d for d in range(n) if d != k] \
                    if "/state" in key else []
                for dest in to:
                    links.send(g, dest, key, payload)
        if g % aper == 0:
            ts.append(t)
            ks.append([list(nd.state.k_hat or (math.nan, math.nan)) for nd in nodes])
    return np.array(ts), np.array(ks)


def settling(t: np.ndarray, k_hat: np.ndarray, true: np.ndarray, tol: float = 0.02) -> float:
    """Last time (s) the relative error of k_hat (T, 2) left ``tol``; inf if at the end."""
    bad = np.nonzero((np.abs(k_hat - true) / true).max(axis=1) > tol)[0]
    if len(bad) == 0:
        return 0.0
    return math.inf if bad[-1] == len(t) - 1 else float(t[bad[-1] + 1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper-15")
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--estimator", default="wls")
    ap.add_argument("--pairing", default="timeline,lockstep")
    ap.add_argument("--latency-ms", type=float, default=1000.0 / GRID_HZ)
    a = ap.parse_args()
    units = max(0, round(a.latency_ms * GRID_HZ / 1000.0))
    print(f"{a.scenario} {a.estimator}, {a.duration:g} s, links {units * 1000 / GRID_HZ:.2f} ms")
    print(f"{'seed':>4} {'pairing':9} {'r1 settle s':>11} {'r1 K_hat end':>16} "
          f"{'median settle s':>15} {'median final %':>14}")
    for seed in (int(s) for s in a.seeds.split(",")):
        sc = dataclasses.replace(load_scenario(a.scenario), seed=seed)
        true = sc.gains() * np.asarray(sc.params.kp, dtype=float)
        i = [r.id for r in sc.robots].index(1)
        rec = run_lockstep(sc, a.estimator, duration_s=a.duration)
        print(f"{seed:4d} {'(lockstep world)':26} {settling(rec.t, rec.k_hat[:, i], true[i]):>4.2f}"
              f"  K_hat {np.round(rec.k_hat[-1, i], 4)}", flush=True)
        for pairing in a.pairing.split(","):
            t, k = run(sc, a.estimator, a.duration, pairing, units)
            settle = [settling(t, k[:, j], true[j]) for j in range(len(true))]
            fin = (np.abs(k[-1] - true) / true).max(axis=1)
            print(f"{seed:4d} {pairing:9} {settle[i]:11.2f} {str(np.round(k[-1, i], 4)):>16} "
                  f"{np.median(settle):15.2f} {100 * np.median(fin):14.2f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
