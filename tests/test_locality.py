"""The certified locality bound D_i (swarm.geometry.locality) against brute force.

Each instance: a random fleet, robot i hears the generators within a random first radius; the
cell from what it heard gives D_i; the heard radius grows to D_i until every generator within
D_i was heard. That cell must equal the cell from all generators: same area, centroid and
neighbour set (to rounding). Empty cells go through the agent's fallbacks, the power cell
(r = 0) and the Voronoi cell (r = w = 0), each certified the same way.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm.geometry import Workspace, cell_locality_radius, cell_reach, gpvd_cell, locality_radius

#: Instances in the default run, and in the slow run (``-m slow``).
N_DEFAULT = 2000
N_FULL = 10000


def _instance(rng: np.random.Generator):
    """A random fleet in a random rectangle: dense or sparse, radii and weights of both signs,
    with a share of overlapping disks (empty cells) and of large weights."""
    n = int(rng.integers(2, 41))
    wx, wy = rng.uniform(2.0, 25.0, 2)
    ws = Workspace([[0, 0], [wx, 0], [wx, wy], [0, wy]])
    p = np.column_stack([rng.uniform(0, wx, n), rng.uniform(0, wy, n)])
    kind = rng.integers(4)
    r_top = [0.0, 0.3, 0.6, 1.0][kind]
    r = rng.uniform(0, r_top, n) if r_top > 0 else np.zeros(n)
    w_top = float(rng.choice([0.0, 0.5, 2.0, 8.0]))
    w = rng.uniform(-w_top, w_top, n)
    if rng.random() < 0.2:  # a cluster of overlapping disks
        m = int(rng.integers(2, n + 1))
        centre = p[0]
        p[:m] = centre + rng.normal(0, 0.2, (m, 2))
        p[:m] = np.clip(p[:m], [0.01, 0.01], [wx - 0.01, wy - 0.01])
    return ws, p, r, w


def _local_cell(i, p, r, w, ws, h0):
    """Cell i from the generators within a heard radius grown from h0 until it holds D_i.
    Returns (cell, heard indices, D_i, rounds)."""
    d = np.hypot(*(p - p[i]).T)
    others = np.delete(np.arange(len(p)), i)
    r_max = float(np.max(r[others]))
    w_max = float(np.max(w[others]))
    h = h0
    for rounds in range(1, 100):
        heard = np.flatnonzero(d <= h)  # includes i itself
        at = int(np.flatnonzero(heard == i)[0])
        cell = gpvd_cell(at, p[heard], r[heard], w[heard], ws)
        big_d = cell_locality_radius(cell, float(r[i]), r_max, w_max)
        if big_d <= h:
            return cell, heard, big_d, rounds
        h = big_d
    raise AssertionError("the heard radius did not settle")


def _same(local, heard, full):
    assert local.is_empty == full.is_empty
    if full.is_empty:
        return
    assert local.area == pytest.approx(full.area, rel=1e-9, abs=1e-12)
    assert np.allclose(local.centroid, full.centroid, rtol=0, atol=1e-9)
    assert sorted(heard[local.neighbors].tolist()) == sorted(full.neighbors.tolist())


def _check(seed: int) -> dict[str, int]:
    rng = np.random.default_rng(seed)
    ws, p, r, w = _instance(rng)
    n = len(p)
    i = int(rng.integers(n))
    h0 = float(rng.uniform(0.0, 0.5) * ws.diameter)
    stats = {"empty": 0, "heard": 0, "n": n, "power": 0, "voronoi": 0}
    full = gpvd_cell(i, p, r, w, ws)
    local, heard, big_d, _ = _local_cell(i, p, r, w, ws, h0)
    _same(local, heard, full)
    stats["heard"] = len(heard)
    if not full.is_empty:
        # Every generator that bounds the cell lies within D_i.
        assert np.all(np.hypot(*(p[full.neighbors] - p[i]).T) <= big_d)
        return stats
    stats["empty"] = 1
    # The agent's fallbacks: the power cell (r = 0), then the Voronoi cell (r = w = 0).
    zeros = np.zeros(n)
    power = gpvd_cell(i, p, zeros, w, ws)
    local, heard, _, _ = _local_cell(i, p, zeros, w, ws, h0)
    _same(local, heard, power)
    stats["power"] = 1
    if power.is_empty:
        vor = gpvd_cell(i, p, zeros, zeros, ws)
        local, heard, _, _ = _local_cell(i, p, zeros, zeros, ws, h0)
        _same(local, heard, vor)
        stats["voronoi"] = 1
    return stats


def _run(n_instances: int, base: int) -> dict[str, int]:
    total = {"empty": 0, "heard": 0, "n": 0, "power": 0, "voronoi": 0}
    for k in range(n_instances):
        for key, v in _check(base + k).items():
            total[key] += v
    return total


def test_local_cells_equal_the_cells_from_all_generators():
    total = _run(N_DEFAULT, 0)
    # The instances reach the cases the bound must cover.
    assert total["empty"] > 20 and total["voronoi"] > 0
    assert total["heard"] < total["n"]


@pytest.mark.slow
def test_local_cells_equal_the_cells_from_all_generators_full_count():
    total = _run(N_FULL, 10**6)
    print(f"{N_FULL} instances: {total}")
    assert total["empty"] > 100


def test_the_bound_holds_on_the_disk_pointwise():
    """No point q within R of p_i can be cut by a generator beyond D: g_ij(q) <= 0 there."""
    rng = np.random.default_rng(3)
    for _ in range(2000):
        reach = rng.uniform(0, 5)
        r_i, r_j = rng.uniform(0, 1, 2)
        w_i, w_j = rng.uniform(-4, 4, 2)
        d = locality_radius(reach, r_i, w_i, r_j, w_j) * (1 + 1e-12) + 1e-12
        ang = rng.uniform(0, 2 * math.pi, 200)
        rad = reach * np.sqrt(rng.uniform(0, 1, 200))
        q = np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])
        dj = np.hypot(q[:, 0] - d, q[:, 1])
        g = (np.hypot(*q.T) + r_i) ** 2 - w_i - np.maximum(dj - r_j, 0) ** 2 + w_j
        assert np.all(g <= 1e-9)


def test_reach_bounds_the_curved_cell():
    """cell_reach is at least the farthest exact boundary point, within its tolerance."""
    rng = np.random.default_rng(4)
    ws = Workspace([[0, 0], [10, 0], [10, 10], [0, 10]])
    for _ in range(100):
        n = int(rng.integers(2, 12))
        p = rng.uniform(0, 10, (n, 2))
        r = rng.uniform(0, 0.5, n)
        w = rng.uniform(-1, 1, n)
        cell = gpvd_cell(0, p, r, w, ws)
        if cell.is_empty:
            assert cell_reach(cell) == 0.0
            continue
        fine = cell.boundary_points(1e-6)
        exact = float(np.max(np.hypot(*(fine - p[0]).T)))
        assert exact <= cell_reach(cell) <= exact + 5e-2


@pytest.mark.parametrize("args, name", [
    ((-1.0, 0.1, 0.0, 0.1, 0.0), "reach"), ((1.0, math.nan, 0.0, 0.1, 0.0), "r_i"),
    ((1.0, 0.1, 0.0, -0.1, 0.0), "r_max"), ((1.0, 0.1, math.inf, 0.1, 0.0), "w_i"),
    ((1.0, 0.1, 0.0, 0.1, math.nan), "w_max"),
])
def test_bad_numbers_are_named(args, name):
    with pytest.raises(ValueError, match=name):
        locality_radius(*args)
