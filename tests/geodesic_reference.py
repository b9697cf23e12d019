"""Independent fine-grid references for geodesic guaranteed power cells.

Nothing here imports swarm.geometry. Two ways to the geodesic distance g_j(q) from p_j:

- ``exact_distances``: shapely and networkx only. The shortest-path graph joins the sources and
  the reflex vertices of the free space F wherever F covers the segment (shapely ``covers``),
  Dijkstra (networkx) gives each source's distance to every node, and each node's visibility
  polygon (F minus the shadows its edges cast, shapely set operations) says which grid points
  it sees: g_j(q) = min over the nodes u seeing q of G_j(u) + |q - u|.
- ``fmm_distances``: fast marching (scikit-fmm, second order) on the grid with the cells outside
  F masked as barriers, started from the exact distance on a small circle around each source.
  It converges to the exact distances only at first order near obstacle corners (the masked
  staircase), so the tests use it to check the exact ones, not the cells.

``reference_cells`` classifies the grid points by eq. 1 with those distances; points near F's
boundary count with the exact area of their pixel inside F (shapely), so the remaining error is
the pixels along the cells' own boundaries, which converges as the spacing h shrinks.
"""

from __future__ import annotations

import networkx as nx
import numpy as np
import shapely
import skfmm


def _reflex_vertices(free: shapely.Geometry) -> np.ndarray:
    out = []
    for poly in shapely.get_parts(free):
        for k, ring in enumerate([poly.exterior, *poly.interiors]):
            xy = np.asarray(ring.coords)[:-1]
            ccw = shapely.LinearRing(xy).is_ccw
            if ccw != (k == 0):
                xy = xy[::-1]
            for m in range(len(xy)):
                a, b, c = xy[m - 1], xy[m], xy[(m + 1) % len(xy)]
                if (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0]) < 0:
                    out.append(b)
    return np.array(out).reshape(-1, 2)


def _visibility_polygon(free: shapely.Geometry, u: np.ndarray) -> shapely.Geometry:
    """The part of F seen from u: F minus the shadow of every boundary edge."""
    far = 4.0 * max(np.ptp(np.asarray(free.bounds).reshape(2, 2), axis=0))
    shadows = []
    for poly in shapely.get_parts(free):
        for ring in [poly.exterior, *poly.interiors]:
            xy = np.asarray(ring.coords)
            for a, b in zip(xy[:-1], xy[1:]):
                da, db = a - u, b - u
                cross = da[0] * db[1] - da[1] * db[0]
                if abs(cross) < 1e-12 or min(np.hypot(*da), np.hypot(*db)) < 1e-12:
                    continue
                t0, t1 = np.arctan2(da[1], da[0]), np.arctan2(db[1], db[0])
                dt = (t1 - t0 + np.pi) % (2 * np.pi) - np.pi
                arc = t0 + dt * np.linspace(0, 1, 9)
                ring_pts = [a, b] + [u + far * np.array([np.cos(t), np.sin(t)]) for t in arc[::-1]]
                shadows.append(shapely.Polygon(ring_pts).buffer(0))
    return free.difference(shapely.union_all(shadows)) if shadows else free


def exact_distances(free: shapely.Geometry, sources: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Geodesic distances (n, m) from each source to each point (inf where unreachable)."""
    nodes = np.concatenate([sources, _reflex_vertices(free)])
    cover = free.buffer(1e-9)
    graph = nx.Graph()
    graph.add_nodes_from(range(len(nodes)))
    for s in range(len(nodes)):
        for t in range(s + 1, len(nodes)):
            if cover.covers(shapely.LineString([nodes[s], nodes[t]])):
                graph.add_edge(s, t, weight=float(np.hypot(*(nodes[s] - nodes[t]))))
    out = np.full((len(sources), len(points)), np.inf)
    vis = []
    for u in nodes:
        seen = _visibility_polygon(free, u).buffer(1e-9)
        shapely.prepare(seen)
        vis.append(shapely.intersects_xy(seen, points[:, 0], points[:, 1]))
    span = [np.hypot(points[:, 0] - u[0], points[:, 1] - u[1]) for u in nodes]
    for j in range(len(sources)):
        lengths = nx.single_source_dijkstra_path_length(graph, j)
        for u, d in lengths.items():
            out[j] = np.where(vis[u], np.minimum(out[j], d + span[u]), out[j])
    return out


def grid(free: shapely.Geometry, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel centres (m, 2) of spacing h over F's bounds that carry free area, the free area of
    each pixel (m^2) and the centroid of that area (m, 2)."""
    xmin, ymin, xmax, ymax = free.bounds
    x = np.arange(xmin + h / 2, xmax, h)
    y = np.arange(ymin + h / 2, ymax, h)
    xx, yy = np.meshgrid(x, y)
    c = np.column_stack([xx.ravel(), yy.ravel()])
    shapely.prepare(free)
    near = shapely.dwithin(free.boundary, shapely.points(c), h)
    inside = shapely.contains_xy(free, c[:, 0], c[:, 1])
    area = np.where(inside, h * h, 0.0)
    cent = c.copy()
    if np.any(near):
        boxes = shapely.box(c[near, 0] - h / 2, c[near, 1] - h / 2, c[near, 0] + h / 2,
                            c[near, 1] + h / 2)
        pieces = shapely.intersection(boxes, free)
        area[near] = shapely.area(pieces)
        ok = area[near] > 0
        idx = np.flatnonzero(near)[ok]
        cent[idx] = shapely.get_coordinates(shapely.centroid(pieces[ok]))
        # the distances are taken at a point of the piece that lies in F
        c[idx] = shapely.get_coordinates(shapely.point_on_surface(pieces[ok]))
    keep = area > 0
    return c[keep], area[keep], cent[keep]


def reference_cells(free: shapely.Geometry, p: np.ndarray, r: np.ndarray, w: np.ndarray,
                    h: float) -> tuple[np.ndarray, np.ndarray]:
    """Areas (n,) and centroids (n, 2) of the geodesic cells on the pixel grid of spacing h."""
    q, area, cent = grid(free, h)
    g = exact_distances(free, p, q)
    power = (g + r[:, None]) ** 2 - w[:, None]
    guard = np.maximum(g - r[:, None], 0.0) ** 2 - w[:, None]
    n = len(p)
    areas, cents = np.zeros(n), np.full((n, 2), np.nan)
    for i in range(n):
        member = np.isfinite(g[i])
        if n > 1:
            member &= power[i] <= np.delete(guard, i, axis=0).min(axis=0)
        areas[i] = area[member].sum()
        if areas[i] > 0:
            cents[i] = (cent[member] * area[member, None]).sum(axis=0) / areas[i]
    return areas, cents


def fmm_distances(free: shapely.Geometry, sources: np.ndarray, h: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Grid points (m, 2) at spacing h inside F and their fast-marching distances (n, m)."""
    xmin, ymin, xmax, ymax = free.bounds
    x = np.arange(xmin + h / 2, xmax, h)
    y = np.arange(ymin + h / 2, ymax, h)
    xx, yy = np.meshgrid(x, y)
    inside = shapely.contains_xy(free, xx, yy)
    out = []
    r0 = 3.0 * h
    for px, py in sources:
        phi = np.ma.MaskedArray(np.hypot(xx - px, yy - py) - r0, mask=~inside)
        d = skfmm.distance(phi, dx=h, order=2)
        out.append(np.ma.filled(d, np.inf)[inside] + r0)
    return np.column_stack([xx[inside], yy[inside]]), np.array(out)


def room_instance(seed: int, size: float = 3.0
                  ) -> tuple[shapely.Polygon, list[shapely.Polygon], np.ndarray, np.ndarray, np.ndarray]:
    """A square room (its polygon), 1-3 rectangular obstacles and 3-5 robots (sites, radii,
    weights) at random (m)."""
    rng = np.random.default_rng(seed)
    obstacles = []
    for _ in range(rng.integers(1, 4)):
        c = rng.uniform(0.17, 0.83, 2) * size
        half = rng.uniform(0.035, 0.15, 2) * size
        obstacles.append(shapely.box(*(c - half), *(c + half)))
    room = shapely.box(0, 0, size, size)
    inner = room.difference(shapely.union_all(obstacles)).buffer(-0.02 * size)
    n = int(rng.integers(3, 6))
    sites: list[np.ndarray] = []
    while len(sites) < n:
        q = rng.uniform(0.03, 0.97, 2) * size
        if inner.contains(shapely.Point(q)) and all(np.hypot(*(q - s)) > 0.1 * size for s in sites):
            sites.append(q)
    radii = rng.uniform(0, 0.05, n) * size
    return room, obstacles, np.array(sites), radii, rng.uniform(-0.02, 0.02, n) * size**2
