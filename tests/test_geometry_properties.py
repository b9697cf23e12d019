"""Property tests of swarm.geometry (guaranteed power Voronoi cells, paper eqs. 1-7).

Only the public API of swarm.geometry is used. Every expected value comes from the independent
brute-force references in tests/geometry_reference.py (exact eq. 1 predicate, an adaptive
quadtree integral with rigorous interval bounds, half-plane power diagrams, scipy Voronoi).

Tolerances
----------
- Areas, masses, second moments: relative 1e-5; centroids 10 um (the benchmark targets are 1e-3
  and 1 mm; docs/geometry.md states 1e-10; the quadtree reference is good to ~1e-7).
- Straight-edged cells (r = 0): exact polygons, so 1e-9 relative.
- ``Cell.polygon`` is an inscribed polygon with vertices on the exact boundary, documented to be
  within 1e-4 m (Hausdorff) of the cell. So a point at a clear margin of 1e-6 m outside a cell
  must not be in its polygon, and a point at a clear margin of 2e-4 m inside must be in it.
  Points closer to a boundary than these margins (proved by interval bounds) are not used for
  polygon checks; membership itself is always decided by the exact predicate.
"""

from __future__ import annotations

import math
import os
import zlib

import geometry_reference as ref
import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

geo = pytest.importorskip("swarm.geometry")
Workspace = geo.Workspace
gpvd_cell = geo.gpvd_cell
gpvd_cells = geo.gpvd_cells

SIDE = 10.0
HP = ref.rectangle(0.0, 0.0, SIDE, SIDE)
WS = Workspace.rectangle(0.0, 0.0, SIDE, SIDE)

# The benchmark targets are 1e-3 (area) and 1 mm (centroid); docs/geometry.md states a relative
# 1e-10 for the integrals. The tests check 1e-5 and 10 um, which the quadtree reference resolves
# with a margin of about 100 (its own error is ~1e-7 relative and ~1e-7 m here).
AREA_REL = 1e-5         # relative area / mass / second-moment error
AREA_ABS = 1e-9         # m^2: floor for cells of (near) zero area
CENTROID_TOL = 1e-5     # m
POLY_HAUSDORFF = 1e-4   # m: documented Hausdorff tolerance of Cell.polygon
POLY_IN_MARGIN = 2e-4   # m: twice that
POLY_OUT_MARGIN = 1e-6  # m
ON_BOUNDARY = 1e-6      # m: polygon vertices lie on the exact boundary
CONVEX_TOL = 1e-6       # m: Hausdorff distance between a cell polygon and its convex hull
EXACT_REL = 1e-7        # relative area tolerance against exact (straight-edged) polygons
EXACT_ABS = 1e-9        # m^2
EXACT_LEN = 1e-6        # m: vertex and centroid tolerance against exact polygons
FAST_REF = dict(leaf_abs=4e-3, leaf_rel=4e-4, sub=2)

# Property tests draw a few examples in the default run (CI) and many with
# SWARM_HYPOTHESIS_EXAMPLES=200 (or any count); derandomized so that a run is repeatable.
SETTINGS = settings(deadline=None, derandomize=True,
                    max_examples=int(os.environ.get("SWARM_HYPOTHESIS_EXAMPLES", "6")),
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


def api(name):
    """A public name of swarm.geometry (skips the test while it is not exported yet)."""
    obj = getattr(geo, name, None)
    if obj is None:
        pytest.skip(f"swarm.geometry.{name} is not available")
    return obj


# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------

def check_cell_against_reference(cell, i, P, R, W, hp=HP, integrator=None, ref_kw=FAST_REF):
    """Area and centroid of one cell against the quadtree reference; returns the reference."""
    m = ref.cell_moments(i, P, R, W, hp, integrator, **ref_kw)
    ctx = f"cell {i}: P={P.tolist()}, R={R.tolist()}, W={W.tolist()}"
    if m.mass == 0.0:
        assert cell.area <= AREA_ABS, f"{ctx}: reference empty, got area {cell.area}"
    elif cell.is_empty:
        assert m.mass <= AREA_ABS, f"{ctx}: reported empty, reference area {m.mass}"
    else:
        assert abs(cell.area - m.mass) <= AREA_REL * m.mass + AREA_ABS, \
            f"{ctx}: area {cell.area} vs reference {m.mass}"
        assert np.linalg.norm(cell.centroid - m.centroid) <= CENTROID_TOL, \
            f"{ctx}: centroid {cell.centroid} vs reference {m.centroid}"
    return m


def check_empty_consistency(cell):
    if cell.is_empty:
        assert cell.area == 0.0
        assert np.all(np.isnan(cell.centroid))
        assert cell.polygon.is_empty
    else:
        assert cell.area > 0.0
        assert np.all(np.isfinite(cell.centroid))
        assert not cell.polygon.is_empty
        assert cell.centroid.shape == (2,)


def check_exact_polygon(cell, exp, i):
    """A straight-edged cell (r = 0) against its exact polygon: area, centroid, vertices."""
    if exp.is_empty or exp.area <= EXACT_ABS:
        assert cell.area <= EXACT_ABS, f"cell {i}: exact cell is empty, got area {cell.area}"
        return
    assert not cell.is_empty, f"cell {i}: reported empty, exact area {exp.area}"
    assert cell.area == pytest.approx(exp.area, rel=EXACT_REL, abs=EXACT_ABS), f"cell {i}: area"
    c = np.array(exp.centroid.coords[0])
    assert np.linalg.norm(cell.centroid - c) <= EXACT_LEN, f"cell {i}: centroid"
    poly = cell.polygon
    assert poly.symmetric_difference(exp).area <= POLY_HAUSDORFF * exp.length, f"cell {i}: polygon"
    # every exact corner is within the polygon tolerance of a polygon vertex (the polygon may cut
    # a corner by at most its Hausdorff tolerance); every polygon vertex is on the exact boundary
    pv = polygon_vertices(poly)
    ev = ref.corner_vertices(exp)
    dmin = np.min(np.hypot(ev[:, None, 0] - pv[None, :, 0], ev[:, None, 1] - pv[None, :, 1]),
                  axis=1)
    assert dmin.max() <= POLY_HAUSDORFF, \
        f"cell {i}: exact vertex {ev[dmin.argmax()].tolist()} missing from the polygon " \
        f"(nearest at {dmin.max():.2e} m)"
    assert max(exp.exterior.distance(shapely.Point(v)) for v in pv) <= EXACT_LEN, \
        f"cell {i}: polygon vertex off the exact boundary"


def polygon_vertices(poly):
    return np.asarray(poly.exterior.coords)[:-1]


def check_polygon_shape(cell, i, P, R, W, hp=HP):
    """Convex, inscribed in the exact cell, vertices on the exact boundary, area consistent."""
    poly = cell.polygon
    if cell.is_empty:
        return
    assert poly.is_valid
    hull = poly.convex_hull
    dent = shapely.hausdorff_distance(hull, poly)
    assert dent <= CONVEX_TOL, f"cell {i}: polygon is not convex (dent {dent:.2e} m)"
    assert hull.area - poly.area <= CONVEX_TOL * hull.length
    # inscribed: polygon area cannot exceed the exact area (beyond rounding)
    assert poly.area <= cell.area * (1 + 1e-9) + ON_BOUNDARY * poly.length
    # documented: the polygon's area falls short of the true area by at most tol x perimeter
    assert poly.area >= cell.area - POLY_HAUSDORFF * poly.length
    # vertices on the exact boundary: tightest constraint (edge or pair) is ~0
    v = polygon_vertices(poly)
    _, dist = ref.active_constraint(v, i, P, R, W, hp)
    assert np.all(np.abs(dist) <= ON_BOUNDARY), \
        f"cell {i}: polygon vertex off the exact boundary by {np.abs(dist).max():.2e} m"


def sample_points(rng, hp, count):
    xmin, ymin, xmax, ymax = hp.bounds
    q = np.column_stack([rng.uniform(xmin, xmax, 4 * count), rng.uniform(ymin, ymax, 4 * count)])
    q = q[(q @ hp.normals.T - hp.offsets <= 0).all(axis=1)]
    return q[:count]


def near_boundary_points(rng, cells, P, R, W, hp, refs, per_cell=60):
    """Points just inside and just outside the exact boundaries (from ray bisection)."""
    out = []
    for i, m in enumerate(refs):
        if m.mass <= 0 or not ref.predicate(m.centroid[None], i, P, R, W, hp)[0]:
            continue
        b = ref.boundary_points(i, P, R, W, hp, m.centroid, n_rays=per_cell, iters=50)
        d = b - m.centroid
        d /= np.maximum(np.linalg.norm(d, axis=1), 1e-300)[:, None]
        for delta in (-5e-4, -3e-4, -2e-6, 2e-6, 1e-5, 3e-4):
            out.append(b + delta * d)
    return np.concatenate(out) if out else np.zeros((0, 2))


def check_membership(cells, P, R, W, hp, points):
    """Exact predicate vs polygons, at most one owner, margins as documented."""
    n = len(P)
    count, _ = ref.owner(points, P, R, W, hp)
    assert np.all(count <= 1), "two cells claim the same point (exact predicate)"
    in_poly = np.zeros((len(points), n), bool)
    tested_in = tested_out = 0
    for i, cell in enumerate(cells):
        if cell.is_empty:
            assert not ref.predicate(points, i, P, R, W, hp).any() or \
                ref.cell_moments(i, P, R, W, hp, **FAST_REF).mass <= AREA_ABS
            continue
        inside = shapely.contains_xy(cell.polygon, points[:, 0], points[:, 1])
        in_poly[:, i] = inside
        exact = ref.predicate(points, i, P, R, W, hp)
        clear_in = ref.classify_disks(points, POLY_IN_MARGIN, i, P, R, W, hp) == 1
        clear_out = ref.classify_disks(points, POLY_OUT_MARGIN, i, P, R, W, hp) == -1
        assert np.all(exact[clear_in]) and not np.any(exact[clear_out])
        bad_in = clear_in & ~inside
        bad_out = clear_out & inside
        assert not bad_in.any(), \
            f"cell {i}: point {points[bad_in][0].tolist()} well inside the cell is not in its polygon"
        assert not bad_out.any(), \
            f"cell {i}: point {points[bad_out][0].tolist()} outside the cell is in its polygon"
        # polygon points always satisfy the predicate up to rounding
        assert np.all(ref.classify_disks(points[inside], 1e-9, i, P, R, W, hp) >= 0)
        tested_in += int(clear_in.sum())
        tested_out += int(clear_out.sum())
    assert np.all(in_poly.sum(axis=1) <= 1), "a point lies in two cell polygons"
    return tested_in, tested_out


def check_neighbors(cells, P, R, W, hp, refs):
    n = len(P)
    for i, (cell, m) in enumerate(zip(cells, refs)):
        nb = np.asarray(cell.neighbors)
        assert np.all((nb >= 0) & (nb < n) & (nb != i)), f"cell {i}: bad neighbours {nb}"
        assert len(set(nb.tolist())) == len(nb)
        if cell.is_empty or m.mass <= 0:
            continue
        if not ref.predicate(m.centroid[None], i, P, R, W, hp)[0]:
            continue
        b = ref.boundary_points(i, P, R, W, hp, m.centroid, n_rays=720, iters=55)
        act, _ = ref.active_constraint(b, i, P, R, W, hp)
        # an arc of constraint j seen from several rays is a bounding constraint
        js, cnt = np.unique(act[act >= 0], return_counts=True)
        needed = set(js[cnt >= 2].tolist())
        assert needed <= set(nb.tolist()), \
            f"cell {i}: constraints {sorted(needed - set(nb.tolist()))} bound the cell but are " \
            f"not in neighbors {sorted(nb.tolist())}"
        # each listed neighbour is tight somewhere on the boundary (a vertex or a sampled point)
        v = np.concatenate([polygon_vertices(cell.polygon), b])
        f = ref.pairwise_values(v, i, P, R, W)
        di = np.hypot(*(v - P[i]).T)
        for j in nb:
            dj = np.hypot(*(v - P[j]).T)
            g = 2 * (di + R[i]) + 2 * np.maximum(dj - R[j], 0)
            assert np.min(np.abs(f[:, j]) / g) <= 1e-6, \
                f"cell {i}: listed neighbour {j} does not touch the cell"


# --------------------------------------------------------------------------------------------
# Strategies
# --------------------------------------------------------------------------------------------

coord = st.one_of(st.floats(0.0, SIDE, allow_nan=False), st.sampled_from([0.0, SIDE]))


@st.composite
def configurations(draw, n_min=2, n_max=7, radii=True, weights=True):
    n = draw(st.integers(n_min, n_max))
    layout = draw(st.sampled_from(["uniform", "cluster", "boundary"]))
    if layout == "cluster":
        c = np.array([draw(st.floats(1.0, 9.0)), draw(st.floats(1.0, 9.0))])
        P = np.array([c + [draw(st.floats(-0.7, 0.7)), draw(st.floats(-0.7, 0.7))]
                      for _ in range(n)])
    elif layout == "boundary":
        P = []
        for _ in range(n):
            s = draw(coord)
            P.append([(s, 0.0), (SIDE, s), (s, SIDE), (0.0, s)][draw(st.integers(0, 3))])
        P = np.array(P, dtype=float)
    else:
        P = np.array([[draw(coord), draw(coord)] for _ in range(n)])
    R = np.array([draw(st.one_of(st.just(0.0), st.floats(0.0, 0.5))) if radii else 0.0
                  for _ in range(n)])
    W = np.array([draw(st.one_of(st.just(0.0), st.floats(-1.0, 3.0))) if weights else 0.0
                  for _ in range(n)])
    # Radii and weights below 1e-6 (m, m^2) are set to 0: for coincident sites, eq. 1 would
    # otherwise turn on differences that vanish in floating point (1e-38 + d == d), where
    # neither the reference nor any implementation can decide membership.
    R[R < 1e-6] = 0.0
    W[np.abs(W) < 1e-6] = 0.0
    D = np.hypot(P[:, None, 0] - P[None, :, 0], P[:, None, 1] - P[None, :, 1])
    iu = np.triu_indices(n, 1)
    # numerically ill-posed bisectors of almost coincident sites are tested separately
    assume(np.all((D[iu] == 0) | (D[iu] > 1e-6)))
    # coincident sites with r = 0 and equal weights define identical cells (tested separately)
    for a, b in zip(*iu):
        assume(not (D[a, b] == 0 and R[a] == 0 and R[b] == 0 and W[a] == W[b]))
    return P, R, W


# --------------------------------------------------------------------------------------------
# Properties on random configurations
# --------------------------------------------------------------------------------------------

@SETTINGS
@given(configurations())
def test_random_cells_properties(cfg):
    P, R, W = cfg
    n = len(P)
    cells = gpvd_cells(P, R, W, WS)
    assert len(cells) == n
    refs = []
    for i, cell in enumerate(cells):
        check_empty_consistency(cell)
        single = gpvd_cell(i, P, R, W, WS)
        assert single.area == pytest.approx(cell.area, rel=1e-9, abs=1e-15)
        refs.append(check_cell_against_reference(cell, i, P, R, W))
        check_polygon_shape(cell, i, P, R, W)
    # pairwise disjoint
    polys = [c.polygon for c in cells]
    for a in range(n):
        for b in range(a + 1, n):
            if not (polys[a].is_empty or polys[b].is_empty):
                assert polys[a].intersection(polys[b]).area <= 1e-9, f"cells {a} and {b} overlap"
    assert sum(c.area for c in cells) <= HP.area * (1 + 1e-9)
    rng = np.random.default_rng(zlib.crc32(P.tobytes() + R.tobytes() + W.tobytes()))
    pts = np.concatenate([sample_points(rng, HP, 1500),
                          near_boundary_points(rng, cells, P, R, W, HP, refs)])
    check_membership(cells, P, R, W, HP, pts)
    check_neighbors(cells, P, R, W, HP, refs)


@SETTINGS
@given(configurations(n_min=2, n_max=9, radii=False, weights=False))
def test_ordinary_voronoi_matches_scipy(cfg):
    P, R, W = cfg
    assume(len(np.unique(P, axis=0)) == len(P))
    cells = gpvd_cells(P, R, W, WS)
    expected = ref.voronoi_cells_scipy(P, HP)
    total = 0.0
    for i, (cell, exp) in enumerate(zip(cells, expected)):
        assert not cell.is_empty
        check_exact_polygon(cell, exp, i)
        total += cell.area
    # with r = 0 and w = 0 the cells tile S
    assert total == pytest.approx(HP.area, rel=EXACT_REL)


@SETTINGS
@given(configurations(n_min=2, n_max=9, radii=False, weights=True))
def test_power_diagram_matches_half_planes(cfg):
    P, R, W = cfg
    cells = gpvd_cells(P, R, W, WS)
    expected = ref.power_cells(P, W, HP)
    total = 0.0
    for i, (cell, exp) in enumerate(zip(cells, expected)):
        check_exact_polygon(cell, exp, i)
        total += cell.area
    # unequal weights with r = 0 still tile S (power diagram)
    assert total == pytest.approx(HP.area, rel=EXACT_REL)


def test_power_diagram_far_heavy_site():
    """A distant robot with a large weight owns space near the others (not a near neighbour)."""
    rng = np.random.default_rng(7)
    P = np.vstack([rng.uniform(3.0, 7.0, (24, 2)), [[0.2, 0.2]]])
    W = np.zeros(25)
    W[-1] = 40.0
    R = np.zeros(25)
    expected = ref.power_cells(P, W, HP)
    for i, cell in enumerate(gpvd_cells(P, R, W, WS)):
        check_exact_polygon(cell, expected[i], i)
    assert expected[-1].area > 20.0


@SETTINGS
@given(configurations(n_min=2, n_max=6, radii=True, weights=False))
def test_equal_weights_give_hyperbola_branches(cfg):
    """Equal weights: the boundary between i and j is the branch d_j - d_i = r_i + r_j."""
    P, R, W = cfg
    W = np.full(len(P), 0.7)
    for i, cell in enumerate(gpvd_cells(P, R, W, WS)):
        check_cell_against_reference(cell, i, P, R, W)
        if cell.is_empty:
            continue
        v = polygon_vertices(cell.polygon)
        act, dist = ref.active_constraint(v, i, P, R, W, HP)
        di = np.hypot(*(v - P[i]).T)
        g = v @ HP.normals.T - HP.offsets
        for k in np.flatnonzero(act >= 0):
            j = act[k]
            if g[k].max() > -1e-9:
                continue  # a corner with the workspace edge
            dj = math.hypot(*(v[k] - P[j]))
            if dj < R[j]:
                continue  # not on a hyperbola (inside disk j)
            assert abs(dj - di[k] - (R[i] + R[j])) <= ON_BOUNDARY, \
                f"cell {i}: vertex {v[k].tolist()} on pair {j} is off the hyperbola branch"


# --------------------------------------------------------------------------------------------
# Constructed special cases
# --------------------------------------------------------------------------------------------

def test_overlapping_disks_equal_weights_both_empty():
    P = np.array([[5.0, 5.0], [5.3, 5.0], [2.0, 8.0]])
    R = np.array([0.2, 0.2, 0.1])
    W = np.array([0.5, 0.5, 0.0])
    cells = gpvd_cells(P, R, W, WS)
    for i in (0, 1):
        assert cells[i].is_empty and cells[i].area == 0.0
        check_empty_consistency(cells[i])
        assert ref.cell_moments(i, P, R, W, HP, **FAST_REF).mass == 0.0
    assert not cells[2].is_empty
    check_cell_against_reference(cells[2], 2, P, R, W)
    # the lone third robot: neutral region around the overlapping pair
    assert cells[2].area < HP.area


@pytest.mark.parametrize("dw", [0.0, 0.1, 0.3])
def test_overlapping_disks_weights_not_favouring_i(dw):
    """D < r_i + r_j and w_i <= w_j: cell i is empty whatever the others do."""
    P = np.array([[4.0, 4.0], [4.5, 4.2], [8.0, 8.0], [1.0, 9.0]])
    R = np.array([0.4, 0.3, 0.2, 0.0])
    W = np.array([0.2, 0.2 + dw, 0.0, 1.0])
    cells = gpvd_cells(P, R, W, WS)
    assert cells[0].is_empty
    check_empty_consistency(cells[0])
    for i, c in enumerate(cells):
        check_cell_against_reference(c, i, P, R, W)
        check_polygon_shape(c, i, P, R, W)


@pytest.mark.parametrize("P,R,W", [
    # disjoint disks, w_j - w_i large: p_0 outside its own unbounded pairwise region
    ([[5.0, 5.0], [5.6, 5.0]], [0.1, 0.1], [0.0, 1.0]),
    # power diagram (r = 0): the power bisector passes beyond p_0
    ([[5.0, 5.0], [6.0, 5.0], [2.0, 2.0]], [0.0, 0.0, 0.0], [0.0, 2.0, 0.0]),
    # two heavier neighbours on one side of a light robot
    ([[5.0, 5.0], [5.8, 5.0], [5.4, 5.7], [5.0, 2.0]], [0.05, 0.2, 0.1, 0.3], [0.0, 1.5, 1.2, 0.0]),
    # site on the workspace boundary, pushed out of its cell along the edge
    ([[0.0, 5.0], [0.0, 5.7]], [0.1, 0.2], [0.0, 1.2]),
])
def test_site_outside_its_own_cell(P, R, W):
    P, R, W = np.array(P, float), np.array(R, float), np.array(W, float)
    assert not ref.predicate(P[0][None], 0, P, R, W, HP)[0], "construction: p_0 must be outside"
    m = ref.cell_moments(0, P, R, W, HP, **FAST_REF)
    assert m.mass > 0.01, "construction: the cell must be non-empty"
    cell = gpvd_cell(0, P, R, W, WS)
    assert cell.area > 0
    assert not cell.is_empty
    assert not cell.polygon.contains(shapely.Point(P[0]))
    check_cell_against_reference(cell, 0, P, R, W)
    check_polygon_shape(cell, 0, P, R, W)
    cells = gpvd_cells(P, R, W, WS)
    rng = np.random.default_rng(3)
    refs = [ref.cell_moments(i, P, R, W, HP, **FAST_REF) for i in range(len(P))]
    pts = np.concatenate([sample_points(rng, HP, 2000),
                          near_boundary_points(rng, cells, P, R, W, HP, refs)])
    check_membership(cells, P, R, W, HP, pts)
    check_neighbors(cells, P, R, W, HP, refs)


def test_overlapping_disks_weights_favouring_i_bounded_cell():
    """D < r_i + r_j but w_i >> w_j: cell i is a bounded region, cell j is empty."""
    P = np.array([[5.0, 5.0], [5.2, 5.1]])
    R = np.array([0.3, 0.3])
    W = np.array([3.0, 0.0])
    cells = gpvd_cells(P, R, W, WS)
    assert cells[1].is_empty
    m = check_cell_against_reference(cells[0], 0, P, R, W)
    assert 0 < m.mass < HP.area
    check_polygon_shape(cells[0], 0, P, R, W)
    assert np.array_equal(np.asarray(cells[0].neighbors), [1])


@pytest.mark.parametrize("P", [
    [[0.0, 0.0], [10.0, 10.0], [0.0, 10.0], [10.0, 0.0]],         # corners
    [[0.0, 3.0], [0.0, 7.0], [5.0, 0.0], [10.0, 5.0], [5.0, 10.0]],  # edges
    [[0.0, 5.0], [0.3, 5.0], [5.0, 5.0]],                           # near a boundary site
])
@pytest.mark.parametrize("kind", ["gpvd", "power", "voronoi"])
def test_sites_on_workspace_boundary(P, kind):
    P = np.array(P, float)
    n = len(P)
    rng = np.random.default_rng(n)
    R = rng.uniform(0.05, 0.4, n) if kind == "gpvd" else np.zeros(n)
    W = rng.uniform(0.0, 1.0, n) if kind != "voronoi" else np.zeros(n)
    cells = gpvd_cells(P, R, W, WS)
    if kind == "gpvd":
        refs = [check_cell_against_reference(c, i, P, R, W) for i, c in enumerate(cells)]
        for i, c in enumerate(cells):
            check_polygon_shape(c, i, P, R, W)
        pts = np.concatenate([sample_points(rng, HP, 1500),
                              near_boundary_points(rng, cells, P, R, W, HP, refs)])
        check_membership(cells, P, R, W, HP, pts)
    else:
        expected = ref.power_cells(P, W, HP)
        for i, (c, e) in enumerate(zip(cells, expected)):
            check_exact_polygon(c, e, i)
        assert sum(c.area for c in cells) == pytest.approx(HP.area, rel=EXACT_REL)


def test_coincident_robots():
    # r > 0, equal weights: both guaranteed cells are empty
    P = np.array([[4.0, 4.0], [4.0, 4.0], [7.0, 7.0]])
    R = np.array([0.2, 0.2, 0.1])
    W = np.array([0.0, 0.0, 0.0])
    cells = gpvd_cells(P, R, W, WS)
    assert cells[0].is_empty and cells[1].is_empty
    check_cell_against_reference(cells[2], 2, P, R, W)
    # r > 0, one much heavier: it owns a region, the other is empty
    W = np.array([2.0, 0.0, 0.0])
    cells = gpvd_cells(P, R, W, WS)
    assert cells[1].is_empty
    for i, c in enumerate(cells):
        check_cell_against_reference(c, i, P, R, W)
        check_polygon_shape(c, i, P, R, W)
    # r = 0, w_0 > w_1: cell 1 is empty, cell 0 is the cell of the site without robot 1
    R = np.zeros(3)
    W = np.array([0.5, 0.0, 0.0])
    cells = gpvd_cells(P, R, W, WS)
    assert cells[1].is_empty
    alone = ref.power_cells(P[[0, 2]], W[[0, 2]], HP)[0]
    check_exact_polygon(cells[0], alone, 0)
    # r = 0, equal weights: by eq. 1 both cells are the cell of the shared site
    W = np.zeros(3)
    cells = gpvd_cells(P, R, W, WS)
    exp = ref.power_cells(P[[0, 2]], W[[0, 2]], HP)[0]
    for k, c in enumerate(cells[:2]):
        check_exact_polygon(c, exp, k)
    # almost coincident sites: no crash, finite results, reference agreement
    P2 = np.array([[4.0, 4.0], [4.0 + 1e-9, 4.0], [7.0, 7.0]])
    R2 = np.array([0.1, 0.0, 0.1])
    W2 = np.array([0.3, 0.0, 0.0])
    for i, c in enumerate(gpvd_cells(P2, R2, W2, WS)):
        check_empty_consistency(c)
        check_cell_against_reference(c, i, P2, R2, W2)


def test_single_robot_owns_workspace_and_general_convex_workspace():
    ws = Workspace([(0.0, 0.0), (6.0, -1.0), (9.0, 3.0), (7.0, 8.0), (1.0, 6.0)])
    hp = ref.half_planes([(0.0, 0.0), (6.0, -1.0), (9.0, 3.0), (7.0, 8.0), (1.0, 6.0)])
    one = gpvd_cell(0, np.array([[3.0, 3.0]]), np.array([0.3]), np.array([0.0]), ws)
    assert one.area == pytest.approx(hp.area, rel=1e-12)
    rng = np.random.default_rng(11)
    P = rng.uniform(1.0, 6.0, (6, 2))
    R = rng.uniform(0.0, 0.4, 6)
    W = rng.uniform(0.0, 1.0, 6)
    assert np.all((P @ hp.normals.T - hp.offsets <= 0).all(axis=1))
    cells = gpvd_cells(P, R, W, ws)
    refs = []
    for i, c in enumerate(cells):
        refs.append(check_cell_against_reference(c, i, P, R, W, hp))
        check_polygon_shape(c, i, P, R, W, hp)
        assert hp.polygon.buffer(1e-9).contains(c.polygon)
    pts = np.concatenate([sample_points(rng, hp, 2000),
                          near_boundary_points(rng, cells, P, R, W, hp, refs)])
    check_membership(cells, P, R, W, hp, pts)
    # Voronoi in the pentagon tiles it and matches scipy
    Z = np.zeros(6)
    for k, (c, e) in enumerate(zip(gpvd_cells(P, Z, Z, ws), ref.voronoi_cells_scipy(P, hp))):
        check_exact_polygon(c, e, k)


# --------------------------------------------------------------------------------------------
# Densities, moments, coverage cost (eqs. 4-7)
# --------------------------------------------------------------------------------------------

GM = dict(means=np.array([[3.0, 3.0], [7.0, 6.0]]), sigmas=np.array([1.2, 0.8]),
          weights=np.array([30.0, 20.0]), baseline=0.1)
CFG = (np.array([[2.0, 2.5], [5.0, 5.0], [8.0, 3.0], [3.0, 8.0], [7.5, 7.5], [5.2, 5.4]]),
       np.array([0.1, 0.3, 0.0, 0.2, 0.4, 0.05]),
       np.array([0.0, 1.0, 0.5, 0.2, 0.0, 0.0]))


def raster_values():
    rng = np.random.default_rng(5)
    return rng.uniform(0.0, 2.0, (23, 17)), (-0.5, 0.25, 10.4, 9.9)


def test_density_callables():
    GaussianMixture = api("GaussianMixture")
    RasterDensity = api("RasterDensity")
    UniformDensity = api("UniformDensity")
    rng = np.random.default_rng(0)
    q = rng.uniform(-1, 11, (4, 5, 2))
    g = GaussianMixture(GM["means"], GM["sigmas"], GM["weights"], baseline=GM["baseline"])
    mine = ref.GaussianIntegrator(**GM)
    assert np.allclose(g(q), mine.density(q), rtol=1e-12, atol=1e-15)
    assert np.shape(g(q)) == (4, 5)
    # normalised Gaussians: the mixture's mass over the plane is sum(weights) (+ baseline * area)
    big = ref.rectangle(-30, -30, 40, 40)
    mm = ref.cell_moments(0, np.zeros((1, 2)), [0.0], [0.0], big,
                          ref.GaussianIntegrator(GM["means"], GM["sigmas"], GM["weights"]))
    assert mm.mass == pytest.approx(GM["weights"].sum(), rel=1e-9)
    vals, bounds = raster_values()
    rd = RasterDensity(vals, bounds)
    mine_r = ref.RasterIntegrator(vals, bounds)
    assert np.array_equal(rd(q), mine_r.density(q))
    ny, nx = vals.shape
    dx, dy = (bounds[2] - bounds[0]) / nx, (bounds[3] - bounds[1]) / ny
    centre = np.array([bounds[0] + 0.5 * dx, bounds[1] + 0.5 * dy])
    assert rd(centre[None])[0] == vals[0, 0]           # row 0 at ymin
    assert rd((centre + [0.0, dy])[None])[0] == vals[1, 0]
    assert rd(np.array([[bounds[0] - 0.1, 5.0], [5.0, bounds[3] + 0.1]])).tolist() == [0.0, 0.0]
    u = UniformDensity()
    assert np.allclose(u(q), 1.0)


@pytest.mark.parametrize("kind", ["uniform", "gaussian", "raster"])
def test_mass_centroid_second_moment(kind):
    P, R, W = CFG
    if kind == "uniform":
        dens, integ = api("UniformDensity")(), ref.UniformIntegrator()
    elif kind == "gaussian":
        dens = api("GaussianMixture")(GM["means"], GM["sigmas"], GM["weights"],
                                      baseline=GM["baseline"])
        integ = ref.GaussianIntegrator(**GM)
    else:
        vals, bounds = raster_values()
        dens, integ = api("RasterDensity")(vals, bounds), ref.RasterIntegrator(vals, bounds)
    for i, cell in enumerate(gpvd_cells(P, R, W, WS)):
        m = ref.cell_moments(i, P, R, W, HP, integ, **FAST_REF)
        mom = cell.moments(dens)
        if m.mass == 0:
            assert cell.mass(dens) == 0.0 and mom.mass == 0.0
            continue
        assert cell.mass(dens) == pytest.approx(m.mass, rel=AREA_REL), f"cell {i}"
        assert mom.mass == pytest.approx(m.mass, rel=AREA_REL), f"cell {i}"
        assert np.linalg.norm(cell.mass_centroid(dens) - m.centroid) <= CENTROID_TOL, f"cell {i}"
        assert np.linalg.norm(np.asarray(mom.centroid) - m.centroid) <= CENTROID_TOL
        assert mom.second == pytest.approx(m.second, rel=AREA_REL), f"cell {i}"
    # no density = uniform
    cell = gpvd_cell(1, P, R, W, WS)
    assert cell.moments(None).mass == pytest.approx(cell.area, rel=1e-9)


@pytest.mark.parametrize("kind", ["none", "gaussian", "raster"])
def test_coverage_cost_matches_brute_force(kind):
    coverage_cost = api("coverage_cost")
    P, R, W = CFG
    if kind == "none":
        dens, integ = None, ref.UniformIntegrator()
    elif kind == "gaussian":
        dens = api("GaussianMixture")(GM["means"], GM["sigmas"], GM["weights"],
                                      baseline=GM["baseline"])
        integ = ref.GaussianIntegrator(**GM)
    else:
        vals, bounds = raster_values()
        dens, integ = api("RasterDensity")(vals, bounds), ref.RasterIntegrator(vals, bounds)
    terms = []
    for i in range(len(P)):
        m = ref.cell_moments(i, P, R, W, HP, integ, **FAST_REF)
        terms.append((m.second, W[i] * m.mass))
    expected = sum(a - b for a, b in terms)
    scale = sum(abs(a) + abs(b) for a, b in terms)
    got = coverage_cost(P, R, W, WS, density=dens)
    assert abs(got - expected) <= AREA_REL * scale, f"{got} vs {expected}"
    if kind == "none":
        assert coverage_cost(P, R, W, WS) == pytest.approx(got, rel=1e-12)


def test_coverage_cost_brute_force_raster_uniform_voronoi():
    """Independent of the quadtree: a plain midpoint raster of eq. 7 for an ordinary Voronoi."""
    coverage_cost = api("coverage_cost")
    rng = np.random.default_rng(4)
    P = rng.uniform(0, SIDE, (5, 2))
    Z = np.zeros(5)
    h = 0.005
    x = np.arange(h / 2, SIDE, h)
    X, Y = np.meshgrid(x, x)
    d2 = (X[..., None] - P[:, 0]) ** 2 + (Y[..., None] - P[:, 1]) ** 2
    expected = d2.min(axis=-1).sum() * h * h
    assert coverage_cost(P, Z, Z, WS) == pytest.approx(expected, rel=1e-5)


@SETTINGS
@given(configurations(n_min=2, n_max=6))
def test_region_ratios_and_neutral_region(cfg):
    region_ratios = api("region_ratios")
    neutral_region = api("neutral_region")
    P, R, W = cfg
    cells = gpvd_cells(P, R, W, WS)
    areas = np.array([c.area for c in cells])
    ratios = np.asarray(region_ratios(P, R, W, WS))
    assert ratios.shape == (len(P),)
    assert np.all(ratios >= 0)
    assert ratios.sum() <= 1 + 1e-12
    assert np.allclose(ratios, areas / HP.area, rtol=1e-9, atol=1e-15)
    neu = neutral_region(P, R, W, WS)
    assert neu.area + areas.sum() == pytest.approx(HP.area, rel=1e-9)
    assert neu.ratio == pytest.approx(neu.area / HP.area, rel=1e-9, abs=1e-15)
    assert neu.ratio + ratios.sum() == pytest.approx(1.0, rel=1e-9)
    # the neutral polygon: points claimed by no cell, at a clear margin
    rng = np.random.default_rng(1)
    pts = sample_points(rng, HP, 3000)
    count, _ = ref.owner(pts, P, R, W, HP)
    clear_claimed = np.zeros(len(pts), bool)
    clear_free = np.ones(len(pts), bool)
    for i in range(len(P)):
        cls_in = ref.classify_disks(pts, POLY_OUT_MARGIN, i, P, R, W, HP)
        cls_out = ref.classify_disks(pts, POLY_IN_MARGIN, i, P, R, W, HP)
        clear_claimed |= cls_in == 1
        clear_free &= cls_out == -1
    assert np.all(count[clear_claimed] == 1) and np.all(count[clear_free] == 0)
    poly = neu.polygon
    in_neu = shapely.contains_xy(poly, pts[:, 0], pts[:, 1]) if not poly.is_empty else \
        np.zeros(len(pts), bool)
    assert not np.any(in_neu & clear_claimed), "a point of a cell lies in the neutral region"
    assert np.all(in_neu[clear_free]), "an unclaimed point is missing from the neutral region"


def test_region_ratios_under_density():
    region_ratios = api("region_ratios")
    P, R, W = CFG
    dens = api("GaussianMixture")(GM["means"], GM["sigmas"], GM["weights"],
                                  baseline=GM["baseline"])
    integ = ref.GaussianIntegrator(**GM)
    total = ref.cell_moments(0, np.zeros((1, 2)), [0.0], [0.0], HP, integ).mass
    expected = np.array([ref.cell_moments(i, P, R, W, HP, integ, **FAST_REF).mass
                         for i in range(len(P))]) / total
    got = np.asarray(region_ratios(P, R, W, WS, density=dens))
    assert np.allclose(got, expected, rtol=AREA_REL, atol=1e-9)
    assert got.sum() <= 1 + 1e-12


# --------------------------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------------------------

def _good():
    return (np.array([[1.0, 1.0], [5.0, 5.0], [8.0, 2.0]]), np.array([0.1, 0.2, 0.0]),
            np.array([0.0, 0.5, 0.1]))


def _bad_cases():
    P, R, W = _good()
    nanP = P.copy()
    nanP[1, 0] = np.nan
    infP = P.copy()
    infP[0, 1] = np.inf
    nanR = R.copy()
    nanR[0] = np.nan
    negR = R.copy()
    negR[2] = -0.1
    nanW = W.copy()
    nanW[1] = np.nan
    return [
        ("positions", (0, nanP, R, W)),
        ("positions", (0, infP, R, W)),
        ("positions", (0, np.zeros((3, 3)), R, W)),
        ("positions", (0, np.zeros(6), R, W)),
        ("radii", (0, P, nanR, W)),
        ("radii", (0, P, negR, W)),
        ("radii", (0, P, R[:2], W)),
        ("radii", (0, P, np.zeros((3, 2)), W)),
        ("weights", (0, P, R, nanW)),
        ("weights", (0, P, R, W[:2])),
        ("weights", (0, P, R, np.zeros(4))),
        ("i", (3, P, R, W)),
        ("i", (7, P, R, W)),
        ("i", (-4, P, R, W)),
    ]


@pytest.mark.parametrize("name,args", _bad_cases(), ids=lambda v: v if isinstance(v, str) else "")
def test_gpvd_cell_bad_input(name, args):
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        gpvd_cell(*args, WS)


@pytest.mark.parametrize("fname", ["gpvd_cells", "coverage_cost", "region_ratios", "neutral_region"])
@pytest.mark.parametrize("name,args", [c for c in _bad_cases() if c[0] != "i"],
                         ids=lambda v: v if isinstance(v, str) else "")
def test_collective_functions_bad_input(fname, name, args):
    fn = api(fname)
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        fn(*args[1:], WS)


@pytest.mark.parametrize("make,name", [
    (lambda: Workspace([(0, 0), (1, 1), (2, 2)]), "vertices"),
    (lambda: Workspace([(0, 0), (1, 0)]), "vertices"),
    (lambda: Workspace([(0, 0), (1, 0), (np.nan, 1)]), "vertices"),
    (lambda: Workspace([(0, 0), (2, 0), (1, 0.5), (2, 2), (0, 2)]), "vertices"),  # not convex
    (lambda: Workspace.rectangle(0, 0, 0, 1), "xmax"),
    (lambda: Workspace.rectangle(0, 0, 1, -1), "ymax"),
    (lambda: Workspace.rectangle(0, np.nan, 1, 1), "ymin"),
])
def test_workspace_bad_input(make, name):
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        make()


@pytest.mark.parametrize("kw,name", [
    (dict(means=[[0.0, 0.0, 0.0]], sigmas=[1.0], weights=[1.0]), "means"),
    (dict(means=[[np.nan, 0.0]], sigmas=[1.0], weights=[1.0]), "means"),
    (dict(means=[[0.0, 0.0]], sigmas=[1.0, 2.0], weights=[1.0]), "sigmas"),
    (dict(means=[[0.0, 0.0]], sigmas=[-1.0], weights=[1.0]), "sigmas"),
    (dict(means=[[0.0, 0.0]], sigmas=[np.nan], weights=[1.0]), "sigmas"),
    (dict(means=[[0.0, 0.0]], sigmas=[1.0], weights=[1.0, 1.0]), "weights"),
    (dict(means=[[0.0, 0.0]], sigmas=[1.0], weights=[np.nan]), "weights"),
    (dict(means=[[0.0, 0.0]], sigmas=[1.0], weights=[1.0], baseline=np.nan), "baseline"),
])
def test_gaussian_mixture_bad_input(kw, name):
    GaussianMixture = api("GaussianMixture")
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        GaussianMixture(**kw)


@pytest.mark.parametrize("values,bounds,name", [
    (np.array([[1.0, np.nan], [1.0, 1.0]]), (0, 0, 1, 1), "values"),
    (np.ones(4), (0, 0, 1, 1), "values"),
    (np.ones((2, 2)), (0, 0, 0, 1), "bounds"),
    (np.ones((2, 2)), (0, 0, 1), "bounds"),
    (np.ones((2, 2)), (0, np.nan, 1, 1), "bounds"),
])
def test_raster_density_bad_input(values, bounds, name):
    RasterDensity = api("RasterDensity")
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        RasterDensity(values, bounds)
