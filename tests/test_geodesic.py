"""Tests of swarm.geometry.geodesic: geodesic distances and guaranteed power cells in a room with
obstacles, against the independent references of tests/geodesic_reference.py."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
import shapely.affinity
from geodesic_reference import exact_distances, fmm_distances, reference_cells, room_instance

from swarm.geometry import GaussianMixture, Workspace, gpvd_cells
from swarm.geometry.geodesic import FreeSpaceGraph, geodesic_cell, geodesic_cells, geodesic_cost


def _room(seed: int) -> tuple[Workspace, np.ndarray, np.ndarray, np.ndarray]:
    room, obstacles, p, r, w = room_instance(seed)
    return Workspace(shapely.get_coordinates(room.exterior)[:-1], obstacles), p, r, w


def _compare(seed: int, h: float) -> tuple[float, float]:
    ws, p, r, w = _room(seed)
    cells = geodesic_cells(p, r, w, ws)
    areas, cents = reference_cells(ws.free_polygon, p, r, w, h)
    worst_a = worst_c = 0.0
    for c, a, cc in zip(cells, areas, cents):
        if a == 0.0:
            assert c.area <= c.area_bound + 4 * h * h
            continue
        worst_a = max(worst_a, abs(c.area - a) / a)
        worst_c = max(worst_c, float(np.hypot(*(c.centroid - cc))) / np.sqrt(a))
        # the certified bound holds, up to the reference's own pixels along the boundary
        perimeter = 4.0 * np.sqrt(a) * 3
        assert abs(c.area - a) <= c.area_bound + h * perimeter
    return worst_a, worst_c


@pytest.mark.parametrize("seed", range(4))
def test_cells_match_the_fine_grid_reference(seed):
    area, centroid = _compare(seed, 0.01)
    assert area <= 1e-3 and centroid <= 1e-3


@pytest.mark.slow
def test_cells_match_the_fine_grid_reference_on_50_instances():
    errors = np.array([_compare(seed, 0.006) for seed in range(100, 150)])
    assert errors[:, 0].max() <= 1e-3 and errors[:, 1].max() <= 1e-3


def test_distances_are_exact_and_fast_marching_converges_to_them():
    ws, p, _, _ = _room(7)
    graph = FreeSpaceGraph(ws.free_polygon)
    rooted = graph.roots(p)
    rng = np.random.default_rng(0)
    q = rng.uniform(0, 3, (4000, 2))
    q = q[shapely.contains_xy(ws.free_polygon, q[:, 0], q[:, 1])]
    ours = graph.distances(q, rooted).T
    theirs = exact_distances(ws.free_polygon, p, q)
    assert np.allclose(ours, theirs, rtol=0, atol=1e-9)
    # fast marching (an unrelated method) agrees, and better on a finer grid
    errs = []
    for h in (0.02, 0.01):
        pts, d = fmm_distances(ws.free_polygon, p, h)
        exact = graph.distances(pts, rooted).T
        errs.append(float(np.median(np.abs(d - exact))))
    assert errs[1] < errs[0] < 0.02


def test_merged_obstacles_with_collinear_edges_block_paths_along_them():
    # two boxes merged into one obstacle: the line y = 1 runs along both bottom edges and
    # through the obstacle between them, touching edges only at their ends
    obstacles = [shapely.box(1.0, 0.5, 3.0, 1.0), shapely.box(1.5, 1.0, 2.0, 2.0)]
    ws = Workspace([(0, 0), (4, 0), (4, 3), (0, 3)], obstacles)
    p = np.array([[0.5, 0.75], [3.5, 1.0], [1.0, 1.0]])
    graph = FreeSpaceGraph(ws.free_polygon)
    rng = np.random.default_rng(2)
    q = rng.uniform(0, [4, 3], (2000, 2))
    q = q[shapely.contains_xy(ws.free_polygon, q[:, 0], q[:, 1])]
    ours = graph.distances(q, graph.roots(p)).T
    assert np.allclose(ours, exact_distances(ws.free_polygon, p, q), rtol=0, atol=1e-9)


def test_without_obstacles_the_cells_are_the_convex_cells():
    ws = Workspace.rectangle(0, 0, 10, 10)
    rng = np.random.default_rng(3)
    p = rng.uniform(1, 9, (8, 2))
    r = rng.uniform(0, 0.2, 8)
    w = rng.uniform(-0.3, 0.3, 8)
    ours = geodesic_cells(p, r, w, ws)
    exact = gpvd_cells(p, r, w, ws)
    for c, e in zip(ours, exact):
        if e.area < 1e-9:
            assert c.area <= c.area_bound
            continue
        assert abs(c.area - e.area) <= 1e-3 * e.area
        assert abs(c.area - e.area) <= c.area_bound
        assert np.hypot(*(c.centroid - e.centroid)) <= 1e-3 * np.sqrt(e.area)
        assert abs(c.second - e.second) <= 2e-3 * e.second


def test_a_wall_keeps_a_cell_in_its_room():
    # two rooms joined by a door at the top: the left robot's geodesic cell stays left of the
    # wall up to the door, the Euclidean cell reaches through the wall
    wall = shapely.box(4.9, 0.0, 5.1, 4.0)
    ws = Workspace([(0, 0), (10, 0), (10, 5), (0, 5)], [wall])
    p = np.array([[4.0, 1.0], [9.0, 4.5]])
    r = np.zeros(2)
    w = np.zeros(2)
    geo = geodesic_cells(p, r, w, ws)
    right_room = shapely.box(5.1, 0.0, 10.0, 2.0)  # farther from the door than from robot 1
    squares = geo[0].squares
    in_right = shapely.contains_xy(right_room, squares[:, 0], squares[:, 1])
    assert not np.any(in_right)
    euclid = gpvd_cells(p, r, w, Workspace([(0, 0), (10, 0), (10, 5), (0, 5)]))[0]
    assert euclid.polygon.intersection(right_room).area > 1.0


def test_densities_and_the_cost():
    ws, p, r, w = _room(11)
    phi = GaussianMixture([[1.0, 1.0]], [0.6], [2.0], 0.1)
    cells = geodesic_cells(p, r, w, ws, density=phi)
    q, area, cent = __import__("geodesic_reference").grid(ws.free_polygon, 0.01)
    g = exact_distances(ws.free_polygon, p, q)
    power = (g + r[:, None]) ** 2 - w[:, None]
    guard = np.maximum(g - r[:, None], 0.0) ** 2 - w[:, None]
    cost = 0.0
    for i, c in enumerate(cells):
        member = power[i] <= np.delete(guard, i, axis=0).min(axis=0)
        mass = float((phi(cent[member]) * area[member]).sum())
        assert c.mass == pytest.approx(mass, rel=2e-3)
        cost += float(((g[i, member] ** 2 - w[i]) * phi(cent[member]) * area[member]).sum())
    assert geodesic_cost(cells) == pytest.approx(cost, rel=2e-3)


def test_bad_input_is_named():
    ws, p, r, w = _room(1)
    with pytest.raises(ValueError, match="positions: every site must lie in the free space"):
        geodesic_cells(np.array([[1e3, 1e3]]), [0.0], [0.0], ws)
    with pytest.raises(ValueError, match="positions, radii, weights"):
        geodesic_cells(p, r[:-1], w, ws)
    with pytest.raises(ValueError, match="radii >= 0"):
        geodesic_cells(p, -np.ones(len(p)), w, ws)
    with pytest.raises(ValueError, match="the free space is empty"):
        FreeSpaceGraph(shapely.Polygon())


def _tilted_room(seed: int) -> tuple[Workspace, np.ndarray, np.ndarray, np.ndarray]:
    """A 3 m room whose obstacles are turned by random angles, one of them a wall from the
    outer boundary (so that F's outer ring is not convex), and 6 robots (m, m^2)."""
    rng = np.random.default_rng(seed)
    outer = shapely.Polygon([(0, 0), (3, 0), (3.4, 1.6), (2.0, 3.0), (0, 2.6)])
    obstacles = [shapely.box(1.3, 0.0, 1.42, 1.3)]  # a wall from the bottom edge
    for _ in range(rng.integers(1, 3)):
        c = rng.uniform(0.6, 2.2, 2)
        box = shapely.box(*(c - rng.uniform(0.1, 0.3, 2)), *(c + rng.uniform(0.1, 0.3, 2)))
        obstacles.append(shapely.affinity.rotate(box, float(rng.uniform(0, 90))))
    ws = Workspace(shapely.get_coordinates(outer.exterior)[:-1],
                   [shapely.get_coordinates(o.exterior)[:-1] for o in obstacles])
    inner = ws.free_polygon.buffer(-0.05)
    sites: list[np.ndarray] = []
    while len(sites) < 6:
        q = rng.uniform(0.05, 3.3, 2)
        if inner.contains(shapely.Point(q)) and all(np.hypot(*(q - s)) > 0.25 for s in sites):
            sites.append(q)
    return ws, np.array(sites), rng.uniform(0, 0.1, 6), rng.uniform(-0.05, 0.05, 6)


def _same_cell(a, b) -> list[str]:
    """The fields in which two GeodesicCells differ (exactly)."""
    out = []
    for f in ("area", "centroid", "second", "mass", "mass_centroid", "gradient", "area_bound",
              "neighbours", "squares"):
        x, y = getattr(a, f), getattr(b, f)
        same = np.array_equal(x, y, equal_nan=True) if isinstance(x, np.ndarray) else x == y
        if not same:
            out.append(f)
    return out


@pytest.mark.parametrize("seed", range(6))
def test_one_cell_alone_is_the_diagrams_cell(seed):
    """geodesic_cell(i) drops only squares proved to miss cell i: the same leaves and sums as
    geodesic_cells(...)[i], exactly, with axis-aligned and turned obstacles, at two leaves."""
    ws, p, r, w = _room(seed) if seed % 2 else _tilted_room(seed)
    graph = FreeSpaceGraph(ws.free_polygon)
    for leaf in (graph.size / 128, graph.size / 512):
        cells = geodesic_cells(p, r, w, graph, leaf=leaf)
        for i in range(len(p)):
            alone = geodesic_cell(i, p, r, w, graph, leaf=leaf)
            assert _same_cell(alone, cells[i]) == [], (leaf, i)
    with pytest.raises(ValueError, match="i: expected an index"):
        geodesic_cell(len(p), p, r, w, graph)


def test_fast_lines_of_sight_agree_with_shapely():
    """FreeSpaceGraph._sight (the crossing kernel, shapely only near edges) against shapely's
    covers for every pair, on random points, points on edges and the reflex vertices."""
    for seed in range(4):
        ws, p, _, _ = _tilted_room(seed)
        graph = FreeSpaceGraph(ws.free_polygon)
        rng = np.random.default_rng(seed)
        pts = rng.uniform(0, 3.4, (400, 2))
        pts = pts[shapely.contains_xy(ws.free_polygon, pts[:, 0], pts[:, 1])][:60]
        edge = ws.free_polygon.boundary
        on_edges = shapely.get_coordinates(
            [edge.interpolate(t, normalized=True) for t in rng.uniform(0, 1, 10)])
        sources = np.vstack([p, pts, on_edges])
        for targets in (graph.vertices, sources):
            fast = graph._sight(sources, targets)
            slow = np.array([[graph._sees(s, t) for t in targets] for s in sources])
            assert np.array_equal(fast, slow)


def _crossing_in_order(q, t, edges) -> bool:
    """The line-of-sight test as it was written before it became branch-free (for comparison):
    edge by edge, the edge's ends against the segment's line first, stopping at the first edge
    that crosses properly; strict opposite signs from the product, or the signs themselves
    where the product underflows."""
    def apart(a, b):
        p = a * b
        return p < 0.0 or (p == 0.0 and a != 0.0 and b != 0.0 and (a > 0.0) != (b > 0.0))

    dx, dy = t[0] - q[0], t[1] - q[1]
    for ax, ay, bx, by in zip(*edges):
        o1 = dx * (ay - q[1]) - dy * (ax - q[0])
        o2 = dx * (by - q[1]) - dy * (bx - q[0])
        if not apart(o1, o2):
            continue
        ex, ey = bx - ax, by - ay
        if apart(ex * (q[1] - ay) - ey * (q[0] - ax), ex * (t[1] - ay) - ey * (t[0] - ax)):
            return False
    return True


def test_branch_free_line_of_sight_is_the_test_in_order():
    """_visible (every edge tested, vector code) gives the answer of the edge-by-edge test with
    its early exit, on random points, the edges' ends, points on edges and on the edges' lines
    beyond their ends (collinear to rounding: the signs there are rounding noise), with
    axis-aligned and turned obstacles, and for tiny coordinates whose products underflow."""
    from swarm.geometry.geodesic import _visible

    for seed, ws in enumerate([_tilted_room(0)[0], _tilted_room(1)[0], _room(3)[0]]):
        graph = FreeSpaceGraph(ws.free_polygon)
        rng = np.random.default_rng(seed)
        a = np.column_stack([graph.ax, graph.ay])
        b = np.column_stack([graph.bx, graph.by])
        picks = rng.integers(0, len(a), 40)
        along = rng.choice([-1.5, -0.5, 0.0, 0.25, 0.5, 1.0, 1.5, 2.0], (40, 1))
        pts = np.vstack([rng.uniform(-0.2, 3.6, (50, 2)), a, graph.vertices,
                         a[picks] + along * (b[picks] - a[picks])])
        for edges in ((graph.cx, graph.cy, graph.dx, graph.dy),
                      (graph.ax, graph.ay, graph.bx, graph.by)):
            answers = set()
            for q in pts:
                for t in pts:
                    want = _crossing_in_order(q, t, edges)
                    assert _visible(q[0], q[1], t[0], t[1], *edges) == want, (seed, q, t)
                    answers.add(want)
            assert answers == {True, False}
    tiny = np.array([-1e-160, 1e-160]), np.array([-2e-160, 3e-160])  # x, y of the edge's ends
    edges = (tiny[0][:1], tiny[1][:1], tiny[0][1:], tiny[1][1:])
    for q, t in [((-1e-160, 1e-160), (1e-160, -1e-160)), ((0.0, 0.0), (1e-160, 1e-160)),
                 ((-3e-160, 0.0), (3e-160, 1e-161))]:
        assert _visible(*q, *t, *edges) == _crossing_in_order(q, t, edges), (q, t)
