"""Deterministic in-process fleet simulation: every agent steps in lockstep at the control rate.

Each control step k (t = k dt): the localisation model turns the true poses into measured ones;
every agent publishes (P, r, w, delta, its cell's neighbour ids) from its current state; every
agent then runs ``swarm.agent.Agent.step`` on that same snapshot (an ideal network: no loss, no
delay); the commands drive the unicycle world, integrated exactly at the physics rate, for dt.
The twist an agent measures is what its wheels executed over the last step (ideal sensing) or
what the bridge's odometry computes from the Kobuki's encoders and gyro (``[sensing]``, see
``simworld.world.kobuki``).
Same scenario and seed give the same run, bit for bit.

Gossip: with ``gossip="all"`` every agent gets the whole fleet's rows; with ``"local"`` each gets
only the robots its locality certificate selects (``swarm.locality``; docs/fleet.md, "Local
gossip"), and a step that cannot be certified from them is counted and recomputed wider.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import partial
from itertools import chain
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from simworld.world.kobuki import make_world
from simworld.world.localisation import LocalisationNoise
from swarm.agent import Agent, AgentState, NeighbourArrays, StepResult
from swarm.compile_progress import compile_seconds
from swarm.config import DEFAULT_ESTIMATOR
from swarm.control import offset_point
from swarm.geometry import Workspace, workspace_mass
from swarm.locality import (
    RANGE_LAWS,
    Certificate,
    FleetBounds,
    Foresight,
    cell_radius,
    fleet_bounds,
    guard_reach,
    range_step,
)
from swarm.mission.build import agent_params_of, density_of, workspace_of
from swarm.mission.scenario import Scenario

#: Polygon tolerance (m) of the cells kept for replays.
FRAME_TOL = 1e-3


@dataclass
class Recording:
    """Time series of a run, one row per control step (index k, time t = k dt).

    Arrays: t (T,); poses (T, n, 3) true; points (T, n, 2) measured generator points P;
    targets (T, n, 2) cell centroids; k_hat (T, n, 2); weights, deltas, areas, masses,
    position_error = |C - P| (T, n); cost (T,) eq. 7; commands (T, n, 2) (v, omega).
    ``cells`` keeps every agent's final cell; ``frames`` (step index -> list of boundary point
    arrays or None) the cells at the recorded frames, for replays.
    """

    scenario: Scenario
    estimator: str
    ids: np.ndarray
    radii: np.ndarray
    true_gain: np.ndarray  # (n, 2): K times Kp, what K_hat must converge to
    workspace: Workspace
    t: np.ndarray
    poses: np.ndarray
    points: np.ndarray
    targets: np.ndarray
    k_hat: np.ndarray
    weights: np.ndarray
    deltas: np.ndarray
    areas: np.ndarray
    masses: np.ndarray
    position_error: np.ndarray
    cost: np.ndarray
    commands: np.ndarray
    workspace_mass: float
    wall_time_s: float = 0.0  # the run's wall-clock time without compile_time_s (s)
    compile_time_s: float = 0.0  # numba compiling kernels during the run (s; 0 when cached)
    cells: list = field(default_factory=list)
    frames: dict = field(default_factory=dict)
    diagnostics: dict = field(default_factory=dict)
    gossip: str = "all"
    uncertified_steps: int = 0
    range_cut_steps: int = 0  # steps of the limited-range law (a cell cut at the radio's range)
    deliveries: int | None = None  # neighbour rows handed to agents, over agents and steps
    misses: list = field(default_factory=list)  # local gossip's uncertified steps (``Miss``)


@dataclass(frozen=True)
class Miss:
    """One uncertified step of local gossip: time t (s), the robot's id, the radius (m) its
    certificate ``needed`` against the radius ``heard`` (m) of its first try, and the cell's
    fallback ("" for a non-empty cell, "power-cell", "voronoi-cell", "hold")."""

    t: float
    id: int
    needed: float
    heard: float
    fallback: str


#: A step recomputed wider hears its need times this (above 1, whatever the selection's
#: factor: the widening settles, docs/geometry.md "Locality").
WIDEN = 1.25

#: Gossip modes of ``run_lockstep``: every robot hears all, or what its certificate selects.
GOSSIP_MODES = ("all", "local")


def mass_and_second(cell: Any, density: Any) -> tuple[float, float]:
    """An agent's cell's mass and second moment under the density (eqs. 4 and 7; m^2 and
    m^4 for phi = 1; None: uniform): the terms of the run's cost."""
    if density is None:
        return float(cell.area), float(cell.second)
    m = cell.moments(density)
    return float(m.mass), float(m.second)


def run_lockstep(sc: Scenario, estimator: str = DEFAULT_ESTIMATOR, duration_s: float | None = None,
                 weight_law: str = "paper", frame_every_s: float = 0.5,
                 progress: Callable[[int, int], None] | None = None,
                 gossip: str = "all", range_m: float | None = None,
                 range_law: str = "cut") -> Recording:
    """Simulate the scenario for ``duration_s`` (default: the scenario's) and record it.

    ``frame_every_s``: how often the cells' polygons are kept for replays (s; 0 for never).
    ``progress(k, n_steps)`` is called after every step. ``gossip``: "all" or "local"
    (``LocalGossip``); with "local", ``range_m`` (m) emulates a radio of that range and
    ``range_law`` says what a cell that needs more does ("cut" or "hold", ``LocalGossip``).
    """
    duration = sc.duration_s if duration_s is None else float(duration_s)
    if not duration > 0:
        raise ValueError(f"duration_s: must be > 0, got {duration_s!r}")
    if gossip not in GOSSIP_MODES:
        raise ValueError(f"gossip: expected one of {', '.join(GOSSIP_MODES)}, got {gossip!r}")
    dt = sc.dt
    n_steps = int(round(duration / dt))
    ws = workspace_of(sc)
    density = density_of(sc)
    params = agent_params_of(sc, estimator, weight_law)
    pr = sc.params
    world = make_world(sc)  # the [sensing] table's drive and sensors
    loc = LocalisationNoise(sc.radii(), sc.seed, ids=sc.ids(), tau_s=sc.localisation.tau_s,
                            spread=sc.localisation.spread,
                            heading_bound=sc.localisation.heading_bound_rad,
                            grid_s=sc.dt, drift=sc.localisation.drift)
    ids = sc.ids()
    n = len(ids)
    radii = sc.radii()
    radii_k = radii.tolist()
    agents = [Agent(int(ids[i]), params, ws, density, sc.robots[i].goal) for i in range(n)]
    states = [a.initial_state(0.0) for a in agents]
    twist = np.zeros((n, 2))
    rows = n_steps + 1
    rec = Recording(
        scenario=sc, estimator=estimator, ids=ids, radii=radii,
        true_gain=sc.gains() * np.broadcast_to(np.asarray(pr.kp, dtype=float), (2,)),
        workspace=ws, t=np.arange(rows) * dt, poses=np.empty((rows, n, 3)),
        points=np.empty((rows, n, 2)), targets=np.empty((rows, n, 2)),
        k_hat=np.empty((rows, n, 2)), weights=np.empty((rows, n)), deltas=np.empty((rows, n)),
        areas=np.empty((rows, n)), masses=np.empty((rows, n)),
        position_error=np.empty((rows, n)), cost=np.empty(rows), commands=np.empty((rows, n, 2)),
        workspace_mass=ws.area if density is None else workspace_mass(ws, density))
    frame_stride = max(1, int(round(frame_every_s / dt))) if frame_every_s > 0 else 0
    counts = {"empty_cell": 0, "fallback": 0, "site_outside_cell": 0, "guarded": 0,
              "braked": 0, "saturated": 0}
    start, compiled0 = time.perf_counter(), compile_seconds()
    # What the agents publish: weight and delta (eq. 30) from their states, then from each
    # step's results (the same values, as the new states hold them).
    published_w = [s.weight.w for s in states]
    published_d = [a.delta(s) for a, s in zip(agents, states)]
    if range_m is not None and gossip != "local":
        raise ValueError("range_m: the range-limited radio needs gossip = \"local\"")
    local = LocalGossip(agents, radii, 2.0 * pr.v_max * dt, range_m,
                        range_law) if gossip == "local" else None
    for k in range(rows):
        t = k * dt
        measured = loc.measure(world.poses)
        points = offset_point(measured, pr.l)
        # One table for the whole fleet (each agent skips its own row).
        table = NeighbourArrays(ids, points, radii, published_w, published_d, np.full(n, t),
                                [s.cell_neighbours for s in states])
        poses_k, twists_k = measured.tolist(), twist.tolist()
        if local is None:
            results = [agents[i].step_table(states[i], poses_k[i], twists_k[i], radii_k[i], table,
                                            t) for i in range(n)]
        else:
            results = local.step(table, states, poses_k, twists_k, radii_k, t)
        cost = 0.0
        areas, masses = [], []
        for i, res in enumerate(results):
            states[i] = res.state
            cell = res.cell
            if cell is None:
                areas.append(0.0)
                masses.append(0.0)
            else:
                mass, second = mass_and_second(cell, density)
                cost += second - cell.weight * mass
                areas.append(cell.area)
                masses.append(mass)
            d = res.diagnostics
            counts["empty_cell"] += d["empty_cell"]
            counts["site_outside_cell"] += d["site_outside_cell"]
            counts["guarded"] += d["guarded"]
            counts["braked"] += d["braked"]
            counts["fallback"] += bool(d["fallback"])
            counts["saturated"] += d["saturation"] < 1.0
        published_w = [r.weight for r in results]
        published_d = [r.delta for r in results]
        rec.poses[k] = world.poses
        rec.points[k] = [r.point for r in results]
        rec.targets[k] = [r.target for r in results]
        rec.k_hat[k] = [r.k_hat for r in results]
        rec.weights[k] = published_w
        rec.deltas[k] = published_d
        commands = [(r.v, r.omega) for r in results]
        rec.commands[k] = commands
        rec.position_error[k] = np.hypot(*(rec.targets[k] - rec.points[k]).T)
        rec.areas[k] = areas
        rec.masses[k] = masses
        rec.cost[k] = cost
        if frame_stride and (k % frame_stride == 0 or k == rows - 1):
            rec.frames[k] = [None if r.cell is None else r.cell.boundary_points(FRAME_TOL)
                             for r in results]
        if progress is not None:
            progress(k, n_steps)
        if k == n_steps:
            # a room's cells (swarm.rooms) are drawn from the frames' outlines
            rec.cells = [] if ws.has_obstacles else [r.cell for r in results]
            break
        world.step(np.array(commands), dt)
        loc.advance(dt)
        twist = world.measured_twist
    rec.compile_time_s = compile_seconds() - compiled0
    rec.wall_time_s = max(0.0, time.perf_counter() - start - rec.compile_time_s)
    rec.diagnostics = counts
    rec.gossip = gossip
    if local is None:
        rec.deliveries = n * (n - 1) * rows
    else:
        rec.uncertified_steps, rec.deliveries = local.uncertified, local.deliveries
        rec.range_cut_steps = local.range_cut
        rec.misses = local.misses
    return rec




class LocalGossip:
    """Local gossip in the lockstep world: each agent gets the rows of the robots within its
    heard radius, of its last cell's neighbours and of those that name it (their weight
    exchange), plus the fleet-wide radius and weight bounds a beacon gives.

    The heard radius of a step is each agent's ``swarm.locality.Foresight`` (the agents'
    rule): the largest radius its steps wanted over the last ``memory_s`` s (default 1 s; the
    certificate's need, the witnesses of an empty cell, the next fallback's bound when what
    was taken may empty, a growth), times ``HEARD_FACTOR``, plus ``margin`` (m: how far two
    robots can close in one step), widened toward robots above the bounds it assumed
    (``_beyond``); the first step hears everyone. The rows of every agent's first try are
    selected at once (``_select``,
    ``NeighbourArrays.take_many``). A step is certified against the distance to the nearest robot
    not handed (``_unheard``), and beyond that by each robot left out against its own radius and
    weight (``_none_can_bound``). One that is not is counted in ``uncertified`` (and recorded in
    ``misses``) and recomputed with the rows it needed, so the run stays what the whole fleet
    heard would give. ``deliveries`` counts the rows (other robots) handed to agents.

    With a radio of range ``range_m`` (m; None: unlimited) an agent hears only the robots within
    it (the exchange partners too), and a step whose cell needs more follows ``range_law``:
    "cut", the limited-range law (``swarm.locality.range_step``; counted in ``range_cut``), or
    "hold" (counted in ``uncertified``, the robot held for the step).
    """

    def __init__(self, agents: list[Agent], radii: np.ndarray, margin: float,
                 range_m: float | None = None, range_law: str = "cut",
                 memory_s: float | None = None) -> None:
        if range_m is not None and not (math.isfinite(range_m) and range_m > 0):
            raise ValueError(f"range_m: must be a finite distance > 0 m, got {range_m!r}")
        if range_law not in RANGE_LAWS:
            raise ValueError(f"range_law: expected one of {', '.join(RANGE_LAWS)}, "
                             f"got {range_law!r}")
        self.agents = agents
        self.radii = np.asarray(radii, dtype=float)
        self.margin = float(margin)
        self.range_m = None if range_m is None else float(range_m)
        self.range_law = range_law
        self.heard = np.full(len(agents), np.inf)
        self.foresight = [Foresight(self.margin) if memory_s is None else
                          Foresight(self.margin, memory_s=float(memory_s)) for _ in agents]
        self.uncertified = 0
        self.range_cut = 0
        self.deliveries = 0
        self.misses: list[Miss] = []

    def step(self, table: NeighbourArrays, states: list[AgentState], poses: list, twists: list,
             radii: list[float], t: float) -> list[StepResult]:
        """Every agent's step at time t (s) on its part of the fleet's ``table``."""
        n = len(self.agents)
        bounds = fleet_bounds(self.radii, table.weights)
        pts = table.positions
        tree = cKDTree(pts)
        limit = math.inf if self.range_m is None else self.range_m
        law_limit = self.range_m if self.range_law == "cut" else None
        partners = self._partners(table)
        heard0 = np.minimum(self._beyond(table, tree), limit)
        # Every agent's rows at once (the first try); a widened try selects its own.
        starts, flat = self._select(tree, pts, heard0, partners)
        subs = table.take_many(starts, flat)
        out = []
        for i, agent in enumerate(self.agents):
            heard = first = float(heard0[i])
            rows, sub = flat[starts[i]:starts[i + 1]], subs[i]
            while True:
                if not math.isfinite(heard):
                    rows, sub = np.arange(n), table
                whole = len(rows) == n

                def step(cut: float | None, agent: Agent = agent, i: int = i,
                         sub: NeighbourArrays = sub) -> StepResult:
                    return agent.step_table(states[i], poses[i], twists[i], radii[i], sub, t,
                                            cut_m=cut)

                def rows_of(_res: StepResult, sub: NeighbourArrays = sub) -> NeighbourArrays:
                    return sub

                # Rows of the whole fleet: nothing else exists to be heard.
                rs = range_step(agent, states[i], step, rows_of, radii[i], t, bounds,
                                np.inf if whole else heard, law_limit)
                res, cert = rs.result, rs.certificate
                if not (cert.certified or whole or self.range_m is not None):
                    # Heard is the radius within which every robot was: up to the nearest robot
                    # not among the rows (the partners and the query's hair may reach farther).
                    cert = Certificate(cert.needed, _unheard(tree, pts[i], rows))
                    if not cert.certified and _none_can_bound(agent, states[i], res, sub,
                                                              radii[i], t, table, tree, rows,
                                                              cert.needed):
                        cert = Certificate(cert.needed, cert.needed)
                    rs = replace(rs, certificate=cert)
                if cert.certified:
                    self.range_cut += rs.cut_m is not None
                    break
                if heard == first:
                    self.uncertified += 1
                    self.misses.append(Miss(t, agent.id, cert.needed, cert.heard,
                                            res.diagnostics["fallback"]))
                if whole or heard >= limit:  # nothing more can be heard: hold
                    res = replace(res, v=0.0, omega=0.0,
                                  state=replace(res.state, command=(0.0, 0.0)))
                    break
                heard = min(cert.needed * WIDEN + self.margin, limit)
                if math.isfinite(heard):
                    one = np.array([heard])
                    _, rows = self._select(tree, pts[i:i + 1], one, partners, i)
                    sub = table.take(rows)
            self.deliveries += len(rows) - 1
            self.foresight[i].want(agent, states[i], res, partial(rows_of, res), radii[i], t,
                                   bounds, rs.wanted)
            self.heard[i] = self.foresight[i].radius()
            out.append(res)
        return out

    def _beyond(self, table: NeighbourArrays, tree: cKDTree) -> np.ndarray:
        """The heard radii (m) of this step: each agent's ``Foresight.radius``, widened to
        reach a robot whose radius or weight exceeds the bounds the agent's last step assumed,
        as far as ``Foresight.beyond`` says (the beacons' bounds, here the table's)."""
        heard = self.heard.copy()
        known = [f.assumed for f in self.foresight if f.assumed is not None]
        if not known:
            return heard
        r_low = min(b.r_max for b in known)
        w_low = min(b.w_max for b in known)
        over = np.flatnonzero((self.radii > r_low) | (np.asarray(table.weights) > w_low))
        if not len(over):
            return heard
        top = float(np.max(heard[np.isfinite(heard)], initial=0.0))
        pts = table.positions
        for j in over.tolist():
            rj, wj = float(self.radii[j]), float(table.weights[j])
            most = max(f.beyond(rj, wj) for f in self.foresight)
            for i in tree.query_ball_point(pts[j], top + most):
                if i != j and math.isfinite(heard[i]):
                    d = math.dist(pts[i], pts[j])
                    if d <= self.heard[i] + self.foresight[i].beyond(rj, wj):
                        heard[i] = max(heard[i], d * (1.0 + 1e-9) + 1e-9)
        return heard

    def _partners(self, table: NeighbourArrays) -> tuple[np.ndarray, np.ndarray]:
        """Each row's weight-exchange partners, as (starts (n + 1,), rows): the rows its
        published list names and the rows whose list names it (a names b: b needs a's delta,
        and a keeps hearing its last neighbour b); with a range, only those within it."""
        ids, n = table.ids, len(table.ids)
        order = np.argsort(ids, kind="stable")
        known = ids[order]
        a = np.repeat(np.arange(n), np.diff(table.offsets))
        j = table.reported
        at = np.minimum(np.searchsorted(known, j), max(n - 1, 0))
        ok = known[at] == j if n else np.zeros(0, dtype=bool)
        a, b = a[ok], order[at[ok]]
        if self.range_m is not None:  # the radio reaches no partner beyond its range
            pts, limit = table.positions, self.range_m
            near = np.array([math.dist(pts[x], pts[y]) <= limit for x, y in zip(a, b)],
                            dtype=bool)
            a, b = a[near], b[near]
        src, dst = np.concatenate([a, b]), np.concatenate([b, a])
        k = np.argsort(src, kind="stable")
        return np.searchsorted(src[k], np.arange(n + 1)), dst[k]

    @staticmethod
    def _select(tree: cKDTree, at: np.ndarray, heard: np.ndarray,
                partners: tuple[np.ndarray, np.ndarray],
                first: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """The rows heard by agents first, first + 1, ... at points ``at`` (m) with radii
        ``heard`` (m): the robots within it (a hair wider: the tree's rounding drops nobody),
        the agent's partners and itself, sorted, as (starts, rows); none for an infinite
        radius (the caller takes the whole table)."""
        m, n = len(at), tree.n
        agents = np.arange(first, first + m)
        fin = np.flatnonzero(np.isfinite(heard))
        if not len(fin):
            return np.zeros(m + 1, dtype=np.int64), np.empty(0, dtype=np.int64)
        balls = tree.query_ball_point(at[fin], heard[fin] * (1.0 + 1e-12) + 1e-12)
        sizes = np.fromiter(map(len, balls), dtype=np.int64, count=len(fin))
        found = np.fromiter(chain.from_iterable(balls), dtype=np.int64, count=int(sizes.sum()))
        p_starts, p_rows = partners
        own = agents[fin]
        p_sizes = p_starts[own + 1] - p_starts[own]
        p_cum = np.zeros(len(fin) + 1, dtype=np.int64)
        np.cumsum(p_sizes, out=p_cum[1:])
        p_at = np.repeat(p_starts[own] - p_cum[:-1], p_sizes) + np.arange(p_cum[-1])
        keys = np.concatenate([np.repeat(fin, sizes) * n + found,
                               np.repeat(fin, p_sizes) * n + p_rows[p_at], fin * n + own])
        keys = np.unique(keys)
        return np.searchsorted(keys // n, np.arange(m + 1)), keys % n


def _unheard(tree: cKDTree, point: np.ndarray, rows: np.ndarray) -> float:
    """The distance (m, a hair less) from ``point`` to the nearest robot of the ``tree`` not
    among ``rows`` (sorted indices): every robot closer was heard; inf when all were."""
    n = tree.n
    if len(rows) >= n:
        return math.inf
    d, idx = tree.query(point, k=np.arange(1, len(rows) + 2))
    d, idx = np.atleast_1d(d), np.atleast_1d(idx)
    out = idx >= n  # tree.query pads with n when there are fewer points
    at = np.minimum(np.searchsorted(rows, idx), len(rows) - 1)
    out |= rows[at] != idx
    k = int(np.argmax(out))
    return float(d[k]) * (1.0 - 1e-12) if out[k] else math.inf


def _none_can_bound(agent: Agent, state: AgentState, res: StepResult, sub: NeighbourArrays,
                    r_i: float, t: float, table: NeighbourArrays, tree: cKDTree,
                    rows: np.ndarray, needed: float) -> bool:
    """Whether no robot left out of ``rows`` can shape the step ``res``: each one within the
    fleet-wide ``needed`` (m) is checked against the bound of its own radius and weight (what
    its beacon gives: ``swarm.locality`` with ``FleetBounds(r_j, w_j)``), the cell's (or its
    fallback's) D and the guard's reach; a robot beyond its own bound cannot, whatever the
    others' weights (a fleet-wide w_max that one robot's weight raised says nothing of the rest)."""
    p = res.point
    near = tree.query_ball_point(p, needed * (1.0 + 1e-12) + 1e-12)
    heard = set(rows.tolist())
    for j in sorted(set(near) - heard):
        own = FleetBounds(float(table.radii[j]), float(table.weights[j]))
        reach = max(cell_radius(agent, state, res, sub, r_i, t, own),
                    guard_reach(agent, res, r_i, own))
        if math.dist(p, table.positions[j]) <= reach * (1.0 + 1e-12) + 1e-12:
            return False
    return True
