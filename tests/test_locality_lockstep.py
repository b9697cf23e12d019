"""Local gossip in the lockstep world: the fleet-wide selection (``LocalGossip._select``,
``NeighbourArrays.take_many``) against a brute-force one, the radius certified against (the
nearest robot not heard), and the bundled cases that used to have uncertified steps."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from simworld.lockstep import LocalGossip, _unheard
from swarm.agent import NeighbourArrays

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
