"""Local gossip in the lockstep world: the fleet-wide selection (``LocalGossip._select``,
``NeighbourArrays.take_many``) against a brute-force one, the radius certified against (the
nearest robot not heard), and the bundled cases that used to have uncertified steps."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from simworld.lockstep import LocalGossip, _none_can_bound, _unheard, run_lockstep
from swarm.agent import Agent, AgentParams, NeighbourArrays
from swarm.geometry import Workspace, build_cell, locality_radius
from swarm.locality import FleetBounds, Foresight, certify, empty_witness, fleet_bounds
from swarm.mission import load_scenario

FIELDS = ("poses", "points", "k_hat", "weights", "areas", "cost", "commands")


def _fleet(rng: np.random.Generator, n: int) -> NeighbourArrays:
    """n robots in a 20 m square, each naming up to 4 random others (some unknown ids)."""
    ids = rng.permutation(np.arange(1, n + 1) * 3)
    lists = [tuple(int(j) for j in rng.choice(np.append(ids, [7001, 7002]),
                                              size=int(rng.integers(0, 5)), replace=False))
             for _ in range(n)]
    return NeighbourArrays(ids, rng.uniform(0.0, 20.0, (n, 2)), rng.uniform(0, 0.2, n),
                           rng.normal(0, 1, n), rng.normal(0, 1, n), rng.uniform(0, 1, n), lists)


def _brute_rows(table: NeighbourArrays, i: int, heard: float, range_m: float | None) -> list:
    """The rows agent i hears: within ``heard`` (a hair wider), its partners (the rows it names,
    the rows naming it; within the range, if any) and itself."""
    pts, ids = table.positions, table.ids.tolist()
    lists = [table.reported[table.offsets[k]:table.offsets[k + 1]].tolist()
             for k in range(len(ids))]
    near = {k for k in range(len(ids))
            if math.dist(pts[i], pts[k]) <= heard * (1.0 + 1e-12) + 1e-12}
    partners = {ids.index(j) for j in lists[i] if j in ids}
    partners |= {k for k in range(len(ids)) if ids[i] in lists[k]}
    if range_m is not None:
        partners = {k for k in partners if math.dist(pts[i], pts[k]) <= range_m}
    return sorted(near | partners | {i})


@pytest.mark.parametrize("range_m", [None, 3.0])
def test_the_fleet_wide_selection_is_the_brute_force_one(range_m):
    rng = np.random.default_rng(3)
    for trial in range(20):
        n = int(rng.integers(1, 60))
        table = _fleet(rng, n)
        gossip = LocalGossip([None] * n, table.radii, 0.1, range_m)  # type: ignore[list-item]
        heard = rng.uniform(0.0, 6.0, n)
        heard[rng.uniform(size=n) < 0.1] = np.inf
        tree = cKDTree(table.positions)
        starts, rows = gossip._select(tree, table.positions, heard, gossip._partners(table))
        subs = table.take_many(starts, rows)
        assert len(subs) == n
        for i in range(n):
            got = rows[starts[i]:starts[i + 1]].tolist()
            if not math.isfinite(heard[i]):
                assert got == []  # the caller hands the whole table
                continue
            assert got == _brute_rows(table, i, float(heard[i]), range_m), (trial, i)
            one = table.take(np.array(got, dtype=np.int64))
            for a, b in zip(subs[i].columns, one.columns):
                assert a.dtype == b.dtype and np.array_equal(a, b)
                assert a.flags.c_contiguous


def test_the_radius_heard_reaches_the_nearest_robot_not_heard():
    rng = np.random.default_rng(8)
    for _ in range(200):
        n = int(rng.integers(1, 30))
        pts = rng.uniform(0.0, 10.0, (n, 2))
        tree = cKDTree(pts)
        i = int(rng.integers(n))
        rows = np.flatnonzero(rng.uniform(size=n) < 0.6)
        rows = np.union1d(rows, [i]).astype(np.int64)
        left = np.setdiff1d(np.arange(n), rows)
        got = _unheard(tree, pts[i], rows)
        if len(left) == 0:
            assert math.isinf(got)
        else:
            d = min(math.dist(pts[i], pts[k]) for k in left)
            assert got < d and got == pytest.approx(d, rel=1e-11)


def test_a_robot_left_out_is_judged_by_its_own_weight():
    """A heavy robot that is heard raises w_max and so the fleet-wide bound; a light robot left
    out beyond its own bound cannot shape the cell, one within it can."""
    ws = Workspace([[0, 0], [20, 0], [20, 20], [0, 20]])
    ring = [(10 + 1.5 * math.cos(a), 10 + 1.5 * math.sin(a)) for a in np.arange(6) * math.pi / 3]
    points = np.array([(10.0, 10.0), *ring, (12.0, 10.0), (10.0, 11.0)])
    n = len(points)
    weights = np.zeros(n)
    weights[1] = 2.0  # heard, and heavier than the others
    table = NeighbourArrays(np.arange(1, n + 1), points, np.full(n, 0.1), weights, np.zeros(n),
                            np.zeros(n), [() for _ in range(n)])
    agent = Agent(1, AgentParams(), ws)
    state = agent.initial_state(0.0)
    tree = cKDTree(points)
    for far, can in ((7, False), (8, True)):  # leave out one at 2 m (shielded) or 1 m
        rows = np.array([k for k in range(n) if k != far], dtype=np.int64)
        sub = table.take(rows)
        res = agent.step_table(state, (9.9, 10.0, 0.0), (0.0, 0.0), 0.1, sub, 0.0)
        cert = certify(agent, state, res, sub, 0.1, 0.0, fleet_bounds(table.radii, weights),
                       _unheard(tree, points[0], rows))
        # the fleet-wide bound reaches the robot left out
        assert not cert.certified, (far, cert)
        ok = _none_can_bound(agent, state, res, sub, 0.1, 0.0, table, tree, rows, cert.needed)
        assert ok is not can
        if ok:  # and then the cell is the one from all of them
            full = agent.step_table(state, (9.9, 10.0, 0.0), (0.0, 0.0), 0.1, table, 0.0)
            assert res.cell.area == pytest.approx(full.cell.area, rel=1e-12)


def _same_to_rounding(a, b):
    for f in FIELDS:
        assert np.allclose(getattr(a, f), getattr(b, f), rtol=0, atol=1e-10), f


def test_hotspot_15_base_has_no_uncertified_step():
    """At 5760e07 robot 8's cell emptied at 1.1 s and its power cell needed more than the
    last step's radius: the certificate now reaches the nearest robot not heard and the heard
    radius keeps the last second's largest."""
    sc = load_scenario("hotspot-15")
    a = run_lockstep(sc, "base", duration_s=1.5, frame_every_s=0, gossip="all")
    b = run_lockstep(sc, "base", duration_s=1.5, frame_every_s=0, gossip="local")
    assert b.uncertified_steps == 0, b.misses
    _same_to_rounding(a, b)


def test_scale_100_packed_start_is_certified_in_advance():
    """scale-100 starts packed in one corner: with the last second's need alone, 5 steps of the
    first 1.5 s were uncertified (a cell growing by 0.8 m a step; cells emptying whose power cell
    reached 8-16 m; an empty cell whose Voronoi fallback needed 1 m but whose emptiness needed
    robots 2 m away). The foresight (``swarm.locality.Foresight``) hears them ahead, and the run
    is the all-to-all one."""
    sc = load_scenario("scale-100")
    a = run_lockstep(sc, "hnn", duration_s=1.5, frame_every_s=0, gossip="all")
    b = run_lockstep(sc, "hnn", duration_s=1.5, frame_every_s=0, gossip="local")
    assert b.uncertified_steps == 0, b.misses
    _same_to_rounding(a, b)
    assert b.deliveries < a.deliveries


def test_the_witness_of_an_empty_cell_is_the_fewest_nearest_rows_that_empty_it():
    rng = np.random.default_rng(21)
    ws = Workspace([[0, 0], [6, 0], [6, 6], [0, 6]])
    agent = Agent(1, AgentParams(), ws)
    state = agent.initial_state(0.0)
    seen = 0
    for _ in range(60):
        n = int(rng.integers(3, 14))
        pts = np.vstack([[3.0, 3.0], rng.normal(3.0, 0.6, (n - 1, 2))])
        radii = rng.uniform(0.05, 0.4, n)
        table = NeighbourArrays(np.arange(1, n + 1), pts, radii, rng.normal(0, 0.3, n),
                                np.zeros(n), np.zeros(n), [() for _ in range(n)])
        for kind in ("cell", "power-cell"):
            wit = empty_witness(agent, state, pts[0], table, float(radii[0]), 0.0, kind)
            d = np.hypot(*(pts[1:] - pts[0]).T)
            r = radii if kind == "cell" else np.zeros(n)
            w = np.concatenate([[state.weight.w], table.weights[1:]])  # row 0 is the agent

            def empty(rho: float, d=d, pts=pts, r=r, w=w) -> bool:
                keep = np.concatenate([[0], 1 + np.flatnonzero(d <= rho)])
                return build_cell(0, pts[keep], r[keep], w[keep], ws).is_empty
            if wit == 0.0:
                assert not empty(math.inf)
                continue
            seen += 1
            assert empty(wit)
            last = float(np.max(d[d <= wit]))  # the farthest row of the witness
            assert not empty(float(np.max(d[d < last], initial=-1.0)))
            # a hint that still empties the cell is kept; one that does not is searched again
            assert empty_witness(agent, state, pts[0], table, float(radii[0]), 0.0, kind,
                                 hint=wit * 1.01) >= wit
            assert empty_witness(agent, state, pts[0], table, float(radii[0]), 0.0, kind,
                                 hint=0.0) == wit
    assert seen > 20


def test_a_robot_beyond_the_assumed_bounds_is_heard_as_far_as_its_own_bound_reaches():
    fs = Foresight(0.1)
    assert fs.beyond(0.5, 100.0) == 0.0  # before a step: nothing assumed yet
    fs.assumed = FleetBounds(0.2, 1.0)
    assert fs.beyond(0.1, 0.5) == 0.0
    rng = np.random.default_rng(4)
    for _ in range(500):  # D grows by at most what ``beyond`` adds (before the factor)
        reach, r_i, w_i = rng.uniform(0, 3), rng.uniform(0, 0.3), rng.normal(0, 2)
        r_j, w_j = rng.uniform(0.2, 0.8), rng.uniform(1.0, 20.0)
        d0 = locality_radius(reach, r_i, w_i, 0.2, 1.0)
        d1 = locality_radius(reach, r_i, w_i, r_j, w_j)
        assert d1 <= d0 + fs.beyond(r_j, w_j) / fs.factor + 1e-12
