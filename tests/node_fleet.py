"""An in-process fleet of ``swarm.node.AgentNode``s on a delayed network, for tests: every link
(pose to agent, command to drive, state to every other agent) delivers its messages ``lat`` s
late, as the fault suite's latency case does, but deterministically and without processes.

The world is the ideal unicycle (gain 1) at 200 Hz; each drive holds the newest command that
reached it and stops 0.5 s after the last one (its watchdog); poses go out at 40 Hz, naming the
command they were executed under. Agents step at 20 Hz at the launcher's phases (robot k of n at
k / n of the period) on one clock that the wire headers share (no clock offset).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np

from swarm import keys, wire
from swarm.agent import Agent
from swarm.mission.build import agent_params_of, workspace_of
from swarm.mission.scenario import Scenario
from swarm.node import AgentNode

FLEET = "nf"
WATCHDOG_S = 0.5
GOAL_M = 0.05


@dataclass
class FleetRun:
    """What a run saw: the smallest true axle-centre distance (m), steps with a true distance
    below 2 r_robot, every robot's final distance of P to its goal (m), the first time (s) at
    which every P was within ``GOAL_M`` of its goal (inf: never), the nodes."""

    min_distance: float
    contacts: int
    goal_errors: list[float]
    completed_at: float
    nodes: list[AgentNode]


def run_fleet(sc: Scenario, lat: float, duration: float, wall0: float = 1.0e9,
              lat_from: float = 0.0) -> FleetRun:
    """``sc`` (goal mode) with every link delayed by ``lat`` (s) from ``lat_from`` (s, as the
    fault suite's ``at_s``) for ``duration`` (s)."""
    params, ws = agent_params_of(sc), workspace_of(sc)
    clock = [0.0]
    robots = list(sc.robots)
    n = len(robots)
    nodes = [AgentNode(FLEET, Agent(r.id, params, ws, goal=r.goal),
                       neighbour_timeout_s=max(1.0, 5.0 / sc.control_hz), pose_timeout_s=0.5,
                       epoch_ns=1000 + r.id, wall_clock=lambda: wall0 + clock[0],
                       wall_of=lambda t: wall0 + t) for r in robots]
    true = np.array([r.pose for r in robots], dtype=float)
    l, r_robot = params.control.l, params.control.r_robot
    drive = [(0.0, 0.0, -2, -math.inf) for _ in robots]  # v, omega, cmd seq run, arrival
    newest = [-1] * n  # the newest command seq that reached each drive
    pose_seq = [0] * n
    queue: list[tuple[float, int, int, str, bytes]] = []  # (due, order, dest, key, payload)
    order = 0
    inbox: list[list[tuple[str, bytes, float]]] = [[] for _ in robots]
    h = 1.0 / 200.0
    per = int(round(200.0 / sc.control_hz))
    phase = [int(round(per * k / n)) for k in range(n)]
    dmin, contacts, completed = math.inf, 0, math.inf
    goals = np.array([r.goal for r in robots], dtype=float)
    for step in range(int(round(duration / h)) + 1):
        t = step * h
        clock[0] = t
        delay = lat if t >= lat_from else 0.0
        while queue and queue[0][0] <= t + 1e-9:
            _, _, dest, key, payload = heapq.heappop(queue)
            if dest < 0:  # a command for drive -dest - 1
                k = -dest - 1
                msg = wire.decode(payload, "cmd")
                if msg.header.seq > newest[k]:
                    newest[k] = msg.header.seq
                    drive[k] = (msg.v, msg.omega, msg.header.seq, t)
            else:
                inbox[dest].append((key, payload, t))
        if step % (per // 2) == 0:  # poses at 40 Hz
            for k, r in enumerate(robots):
                v, w, seq, _ = drive[k]
                x, y, th = (float(c) for c in true[k])
                pose = wire.Pose(wire.Header(r.id, 7, pose_seq[k], wall0 + t), x, y, th, v, w,
                                 r.radius, t, seq)
                pose_seq[k] += 1
                heapq.heappush(queue, (t + delay, order, k, keys.topic(FLEET, r.id, "pose"),
                                       wire.encode(pose)))
                order += 1
        for k, node in enumerate(nodes):
            if step % per != phase[k]:
                continue
            got, inbox[k] = inbox[k], []
            res = node.tick(t, gossip=[g for g in got if "/state" in g[0]],
                            poses=[g for g in got if g[0].endswith("/pose")])
            for key, payload in res.publish:
                if key.endswith("/cmd"):
                    heapq.heappush(queue, (t + delay, order, -k - 1, key, payload))
                    order += 1
                elif "/state" in key:
                    for d in range(n):
                        if d != k:
                            heapq.heappush(queue, (t + delay, order, d, key, payload))
                            order += 1
        for k in range(n):
            v, w, seq, at = drive[k]
            if t - at > WATCHDOG_S and seq != -2:
                v, w = 0.0, 0.0
                drive[k] = (0.0, 0.0, -2, at)
            x, y, th = true[k]
            true[k] = (x + v * math.cos(th) * h, y + v * math.sin(th) * h, th + w * h)
        d = np.hypot(true[:, None, 0] - true[None, :, 0], true[:, None, 1] - true[None, :, 1])
        d[np.diag_indices(n)] = math.inf
        dmin = min(dmin, float(d.min()))
        contacts += int(d.min() < 2 * r_robot)
        if step % per == 0 and completed == math.inf and _errors(true, goals, l).max() < GOAL_M:
            completed = t
    return FleetRun(dmin, contacts, _errors(true, goals, l).tolist(), completed, nodes)


def _errors(true: np.ndarray, goals: np.ndarray, l: float) -> np.ndarray:
    """Distances (m) of every robot's P (offset l, m) from its goal."""
    p = true[:, :2] + l * np.column_stack([np.cos(true[:, 2]), np.sin(true[:, 2])])
    return np.hypot(*(p - goals).T)
