"""Guaranteed power Voronoi cells (eq. 1) in the geodesic metric of a polygonal free space.

In a room with obstacles the distance that matters is the length of the shortest path through
the free space F, not |q - p|. Cell i is then

    V_i = { q in F : (g_i(q) + r_i)^2 - w_i <= max(g_j(q) - r_j, 0)^2 - w_j  for all j != i }

with g_j(q) the geodesic distance from p_j to q. Distances are exact: a shortest path bends only
at reflex vertices of F, so g_j(q) = min over the vertices u visible from q (and p_j itself) of
G_j(u) + |q - u|, with G_j(u) from the visibility graph (``FreeSpaceGraph``; scipy's Dijkstra for
the graph part). The cell is resolved by an adaptive quadtree with a certificate: in a square
lying in F, every g_j moves by at most the half-diagonal rho from its value at the centre (a
segment in the square is a path in F), which bounds both sides of every pairwise inequality.
Squares proved inside one cell or outside all of them stop; the others are halved down to the
leaf size. Leaves that stay undecided are given by their centre, and their area is the certified
bound ``area_bound``: the true cell lies between the decided squares and the decided squares plus
those leaves. Leaves that straddle F's boundary are clipped to F exactly (shapely). See
docs/geometry.md ("Geodesic cells") for the method and the measured errors.

Pure computation (numpy, shapely, scipy, one numba kernel), no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import shapely
from numpy.typing import ArrayLike
from scipy.sparse.csgraph import shortest_path

from ..arrays import BoolArray, FloatArray, FloatMatrix, FloatVector, IntArray
from ..kernels import njit
from .workspace import Workspace

#: Leaf side (m) relative to the larger side of F's bounding box.
LEAF_FRACTION = 1.0 / 1024
#: Largest side (m), relative to the same, of a square whose moments are taken at its centre
#: (squares decided inside a cell are still split to this size for the second moment).
MOMENT_FRACTION = 1.0 / 64
#: Squares per side of the first level.
ROOT_SQUARES = 16


@njit(cache=True, export=True)
def _visible(qx: float, qy: float, tx: float, ty: float, ax: FloatVector, ay: FloatVector,
             bx: FloatVector, by: FloatVector) -> bool:
    """Whether the segment q-t crosses no edge (a, b) of F properly (touching is allowed)."""
    dx, dy = tx - qx, ty - qy
    for e in range(ax.shape[0]):
        ex, ey = bx[e] - ax[e], by[e] - ay[e]
        o1 = dx * (ay[e] - qy) - dy * (ax[e] - qx)
        o2 = dx * (by[e] - qy) - dy * (bx[e] - qx)
        if (o1 > 0.0 and o2 > 0.0) or (o1 < 0.0 and o2 < 0.0) or o1 == 0.0 or o2 == 0.0:
            continue
        o3 = ex * (qy - ay[e]) - ey * (qx - ax[e])
        o4 = ex * (ty - ay[e]) - ey * (tx - ax[e])
        if (o3 > 0.0 and o4 < 0.0) or (o3 < 0.0 and o4 > 0.0):
            return False
    return True


@njit(cache=True, export=True)
def _geodesic(q: FloatMatrix, targets: FloatMatrix, roots: FloatMatrix, ax: FloatVector,
              ay: FloatVector, bx: FloatVector, by: FloatVector, active: FloatMatrix
              ) -> FloatMatrix:
    """g[m, j] = min over targets t visible from q[m] of roots[j, t] + |q[m] - t| (inf if none),
    for the sources j with ``active[m, j]`` > 0 (the others are left at inf).

    ``roots[j, t]``: geodesic distance from source j to target t (inf when unreachable)."""
    m_count, t_count, n = q.shape[0], targets.shape[0], roots.shape[0]
    g = np.full((m_count, n), np.inf)
    for m in range(m_count):
        qx, qy = q[m, 0], q[m, 1]
        for t in range(t_count):
            tx, ty = targets[t, 0], targets[t, 1]
            d = math.hypot(tx - qx, ty - qy)
            useful = False
            for j in range(n):
                if active[m, j] > 0.0 and roots[j, t] + d < g[m, j]:
                    useful = True
                    break
            if not useful or not _visible(qx, qy, tx, ty, ax, ay, bx, by):
                continue
            for j in range(n):
                v = roots[j, t] + d
                if active[m, j] > 0.0 and v < g[m, j]:
                    g[m, j] = v
    return g


@njit(cache=True, export=True)
def _legs(q: FloatMatrix, at: FloatMatrix, site: FloatVector, n: int, targets: FloatMatrix,
          roots: FloatVector, lead: FloatMatrix, ax: FloatVector, ay: FloatVector,
          bx: FloatVector, by: FloatVector) -> FloatMatrix:
    """g_i(q) e_i(q) (m) at each point q[m] of cell i (site p_i): e_i(q) is the unit vector in
    which a shortest path from p_i to q leaves p_i, so that -2 g_i e_i is the gradient of
    g_i(q)^2 in p_i. Where q sees p_i it is at[m] - p_i (``at``: the point whose first moment is
    wanted, a clipped leaf's centroid); otherwise g_i(q) times ``lead[t]``, the unit vector from
    p_i toward the first reflex vertex of its shortest path to the vertex t through which q is
    reached. ``roots``: p_i's row of ``FreeSpaceGraph.roots``, its first ``n`` entries the
    sources (skipped: paths bend at vertices only)."""
    m_count = q.shape[0]
    px, py = site[0], site[1]
    out = np.zeros((m_count, 2))
    for m in range(m_count):
        qx, qy = q[m, 0], q[m, 1]
        if _visible(qx, qy, px, py, ax, ay, bx, by):
            out[m, 0], out[m, 1] = at[m, 0] - px, at[m, 1] - py
            continue
        best, tbest = np.inf, -1
        for t in range(n, targets.shape[0]):
            v = roots[t] + math.hypot(targets[t, 0] - qx, targets[t, 1] - qy)
            if v < best and _visible(qx, qy, targets[t, 0], targets[t, 1], ax, ay, bx, by):
                best, tbest = v, t
        if tbest >= 0:
            out[m, 0], out[m, 1] = best * lead[tbest - n, 0], best * lead[tbest - n, 1]
    return out


@njit(cache=True, export=True)
def _boundary_distance(c: FloatMatrix, ax: FloatVector, ay: FloatVector, bx: FloatVector,
                       by: FloatVector) -> tuple[FloatVector, FloatVector]:
    """Distance (m) from each point to the nearest edge of F, and 1.0 where the point is inside
    F (even-odd crossings over every ring), else 0.0."""
    m_count = c.shape[0]
    dist = np.empty(m_count)
    inside = np.zeros(m_count)
    for m in range(m_count):
        qx, qy = c[m, 0], c[m, 1]
        best = np.inf
        odd = False
        for e in range(ax.shape[0]):
            x0, y0, x1, y1 = ax[e], ay[e], bx[e], by[e]
            ex, ey = x1 - x0, y1 - y0
            ll = ex * ex + ey * ey
            t = ((qx - x0) * ex + (qy - y0) * ey) / ll if ll > 0.0 else 0.0
            t = min(1.0, max(0.0, t))
            d = math.hypot(qx - x0 - t * ex, qy - y0 - t * ey)
            if d < best:
                best = d
            if (y0 > qy) != (y1 > qy):
                xc = x0 + (qy - y0) * ex / ey
                if xc > qx:
                    odd = not odd
        dist[m] = best
        inside[m] = 1.0 if odd else 0.0
    return dist, inside


@njit(cache=True, export=True)
def _classify_kernel(g: FloatMatrix, r: FloatVector, w: FloatVector, rho: float
                     ) -> tuple[FloatVector, FloatVector, FloatMatrix, FloatMatrix]:
    """Owner at the centre (-1: none), decided (1.0) over the square, possible cells (m, n),
    and the sources that can matter anywhere in the square (m, n): a possible owner, or a guard
    value Q_j that is not above two others' everywhere (otherwise it never is the least of the
    others, whichever cell is asked about)."""
    m_count, n = g.shape
    owner = np.full(m_count, -1.0)
    decided = np.zeros(m_count)
    possible = np.zeros((m_count, n))
    matter = np.zeros((m_count, n))
    for m in range(m_count):
        # the two smallest of each guard value, with the index of the smallest
        lo1 = lo2 = hi1 = hi2 = c1 = c2 = np.inf
        ilo = ihi = ic = -1
        best_power = np.inf
        ibest = -1
        for j in range(n):
            gj = g[m, j]
            if not np.isfinite(gj):
                continue
            q_lo = max(gj - r[j] - rho, 0.0) ** 2 - w[j]
            q_hi = max(gj - r[j] + rho, 0.0) ** 2 - w[j]
            q_c = max(gj - r[j], 0.0) ** 2 - w[j]
            if q_lo < lo1:
                lo2, lo1, ilo = lo1, q_lo, j
            elif q_lo < lo2:
                lo2 = q_lo
            if q_hi < hi1:
                hi2, hi1, ihi = hi1, q_hi, j
            elif q_hi < hi2:
                hi2 = q_hi
            if q_c < c1:
                c2, c1, ic = c1, q_c, j
            elif q_c < c2:
                c2 = q_c
            power = (gj + r[j]) ** 2 - w[j]
            if power < best_power:
                best_power, ibest = power, j
        count = 0
        certain_best = False
        for i in range(n):
            gi = g[m, i]
            if not np.isfinite(gi):
                continue
            rest_lo = lo2 if i == ilo else lo1
            rest_hi = hi2 if i == ihi else hi1
            p_lo = max(gi + r[i] - rho, 0.0) ** 2 - w[i]
            p_hi = (gi + r[i] + rho) ** 2 - w[i]
            if p_lo <= rest_hi:
                possible[m, i] = 1.0
                count += 1
            if i == ibest and p_hi <= rest_lo:
                certain_best = True
        if ibest >= 0:
            rest_c = c2 if ibest == ic else c1
            if best_power <= rest_c:
                owner[m] = ibest
        if count == 0 or (count == 1 and certain_best and owner[m] >= 0):
            decided[m] = 1.0
        for j in range(n):
            gj = g[m, j]
            if not np.isfinite(gj):
                continue
            q_lo = max(gj - r[j] - rho, 0.0) ** 2 - w[j]
            if possible[m, j] > 0.0 or not q_lo > hi2:
                matter[m, j] = 1.0
    return owner, decided, possible, matter


class FreeSpaceGraph:
    """The visibility graph of a polygonal free space F (m): its reflex vertices, its edges, and
    the shortest-path distances between the vertices (the static part of every geodesic)."""

    def __init__(self, free: shapely.Geometry) -> None:
        if free.is_empty or free.area <= 0.0:
            raise ValueError("free: the free space is empty")
        self.free = free
        shapely.prepare(free)
        rings: list[FloatArray] = []
        for poly in shapely.get_parts(free):
            for k, ring in enumerate([poly.exterior, *poly.interiors]):
                xy = np.asarray(ring.coords)[:-1]
                if (_area2(xy) > 0) != (k == 0):  # exterior CCW, holes CW: F on the left
                    xy = xy[::-1]
                rings.append(xy)
        a = np.concatenate(rings)
        b = np.concatenate([np.roll(r, -1, axis=0) for r in rings])
        self.ax, self.ay = np.ascontiguousarray(a[:, 0]), np.ascontiguousarray(a[:, 1])
        self.bx, self.by = np.ascontiguousarray(b[:, 0]), np.ascontiguousarray(b[:, 1])
        reflex = []
        for r in rings:
            e_in = r - np.roll(r, 1, axis=0)
            e_out = np.roll(r, -1, axis=0) - r
            cross = e_in[:, 0] * e_out[:, 1] - e_in[:, 1] * e_out[:, 0]
            reflex.append(r[cross < 0.0])
        #: Reflex vertices of F (m), where shortest paths may bend.
        self.vertices: FloatArray = np.ascontiguousarray(np.concatenate(reflex)) if reflex else \
            np.empty((0, 2))
        self._closed = free.buffer(1e-9 * float(max(np.ptp(a, axis=0))))
        shapely.prepare(self._closed)
        v = self.vertices
        k = len(v)
        direct = np.full((k, k), np.inf)
        for s in range(k):
            for t in range(s + 1, k):
                if self._sees(v[s], v[t]):
                    direct[s, t] = direct[t, s] = float(np.hypot(*(v[s] - v[t])))
        np.fill_diagonal(direct, 0.0)
        #: Shortest-path lengths between reflex vertices (m; inf across components).
        self.between: FloatArray = shortest_path(np.where(np.isinf(direct), 0.0, direct),
                                                 method="D", directed=False) if k else direct
        self.size = float(max(np.ptp(a, axis=0)))

    def _sees(self, s: FloatArray, t: FloatArray) -> bool:
        """Two points of F see each other: the segment between them lies in F (closed).

        The crossing test alone is not enough between vertices: a segment can run along a
        boundary edge and on through an obstacle where two obstacles' edges merged (collinear
        vertices), touching edges only at their ends; shapely's ``covers`` settles it."""
        if not _visible(float(s[0]), float(s[1]), float(t[0]), float(t[1]), self.ax, self.ay,
                        self.bx, self.by):
            return False
        return bool(self._closed.covers(shapely.LineString([s, t])))

    def roots(self, sources: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Targets (the sources, then the reflex vertices) and each source's geodesic distance to
        every target (n, n + k), m."""
        targets, roots, _ = self.roots_and_hops(sources)
        return targets, roots

    def roots_and_hops(self, sources: FloatArray) -> tuple[FloatArray, FloatArray, IntArray]:
        """``roots``, and ``hops`` (n, k): the index of the first reflex vertex on a shortest
        path from source j to vertex t (the direction in which p_j leaves for t; -1 where t is
        unreachable)."""
        n, k = len(sources), len(self.vertices)
        first = np.full((n, k), np.inf)
        for j in range(n):
            for s in range(k):
                if self._sees(sources[j], self.vertices[s]):
                    first[j, s] = float(np.hypot(*(sources[j] - self.vertices[s])))
        via = first[:, :, None] + self.between[None, :, :]
        to_vertex = via.min(axis=1) if k else first
        hops = np.where(np.isfinite(to_vertex), via.argmin(axis=1), -1) if k else \
            np.zeros((n, 0), dtype=np.int64)
        targets = np.ascontiguousarray(np.concatenate([sources, self.vertices]))
        to_source = np.zeros((n, n))
        for j in range(n):
            for m in range(j + 1, n):
                d = float(np.hypot(*(sources[j] - sources[m]))) \
                    if self._sees(sources[j], sources[m]) else np.inf
                if k:
                    d = min(d, float((to_vertex[j] + first[m]).min()))
                to_source[j, m] = to_source[m, j] = d
        roots = np.ascontiguousarray(np.concatenate([to_source, to_vertex], axis=1))
        return targets, roots, np.ascontiguousarray(hops, dtype=np.int64)

    def distances(self, points: ArrayLike, rooted: tuple[FloatArray, FloatArray],
                  active: FloatArray | None = None) -> FloatArray:
        """Geodesic distance (m) from every source of ``rooted`` (``roots``'s result) to each of
        ``points`` (m, 2): shape (m, n), inf where unreachable. The points must lie in F.
        ``active`` (m, n), > 0 for the distances wanted (default all); the others are inf."""
        q = np.ascontiguousarray(np.asarray(points, dtype=float).reshape(-1, 2))
        targets, roots = rooted
        if active is None:
            active = np.ones((len(q), roots.shape[0]))
        out: FloatArray = _geodesic(q, targets, roots, self.ax, self.ay, self.bx, self.by,
                                    np.ascontiguousarray(active, dtype=np.float64))
        return out


@dataclass(frozen=True)
class GeodesicCell:
    """Cell of robot ``index`` in the geodesic metric: ``area`` (m^2), ``centroid`` (m, NaN when
    empty), ``second`` (integral of g_i(q)^2 over the cell, m^4); ``mass``, ``mass_centroid``
    under the density it was computed with (the area and centroid for uniform); ``area_bound``
    (m^2) bounds |true area - area| (undecided leaves). ``squares`` are the cell's leaves
    (cx, cy, half side), for drawing."""

    index: int
    site: FloatArray
    weight: float
    area: float
    centroid: FloatArray
    second: float
    mass: float
    mass_centroid: FloatArray
    area_bound: float
    squares: FloatArray
    #: G_i = (1 / mass) integral of g_i(q) e_i(q) phi(q) dq (m), e_i(q) the unit vector in which
    #: the shortest path from the site to q leaves it: the cost's gradient in the site is
    #: -2 mass G_i (eq. 7 in the geodesic metric). Without obstacles the centroid minus the site.
    gradient: FloatArray = field(default_factory=lambda: np.full(2, np.nan))
    #: Indices of the cells whose constraint is the tightest somewhere on this cell's boundary.
    neighbours: tuple[int, ...] = ()

    @property
    def is_empty(self) -> bool:
        return self.area <= 0.0


def geodesic_cells(positions: ArrayLike, radii: ArrayLike, weights: ArrayLike,
                   free: Workspace | shapely.Geometry | FreeSpaceGraph, *,
                   density: Callable[[FloatArray], ArrayLike] | None = None, leaf: float | None = None
                   ) -> list[GeodesicCell]:
    """All n guaranteed power cells (eq. 1 with geodesic distances) of a configuration.

    positions (n, 2) m (in F), radii (n,) m >= 0, weights (n,) m^2; ``free``: a Workspace (its
    ``free_polygon``), a polygonal free space, or a ``FreeSpaceGraph`` built once for many calls.
    ``density``: a callable phi(points) (``swarm.geometry`` densities), midpoint rule on leaves
    of at most ``MOMENT_FRACTION`` of F's size; None for phi = 1. ``leaf``: leaf side (m),
    default ``LEAF_FRACTION`` of F's size.
    """
    graph = free if isinstance(free, FreeSpaceGraph) else FreeSpaceGraph(
        free.free_polygon if isinstance(free, Workspace) else free)
    p = np.ascontiguousarray(np.asarray(positions, dtype=float).reshape(-1, 2))
    r = np.ascontiguousarray(np.asarray(radii, dtype=float).reshape(-1))
    w = np.ascontiguousarray(np.asarray(weights, dtype=float).reshape(-1))
    n = len(p)
    if n == 0 or r.shape != (n,) or w.shape != (n,):
        raise ValueError(f"positions, radii, weights: expected (n, 2), (n,), (n,) with n >= 1, "
                         f"got {p.shape}, {r.shape}, {w.shape}")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(w)) and np.all(np.isfinite(r))
            and np.all(r >= 0)):
        raise ValueError("positions, radii, weights: must be finite, radii >= 0")
    if not np.all(shapely.intersects_xy(graph.free, p[:, 0], p[:, 1])):
        raise ValueError("positions: every site must lie in the free space")
    targets, roots, hops = graph.roots_and_hops(p)
    rooted = (targets, roots)
    xmin, ymin, xmax, ymax = graph.free.bounds
    size = max(xmax - xmin, ymax - ymin)
    leaf_side = size * LEAF_FRACTION if leaf is None else float(leaf)
    moment_side = size * MOMENT_FRACTION
    half = size / ROOT_SQUARES / 2
    k = np.arange(ROOT_SQUARES) * 2 * half + half
    cx, cy = np.meshgrid(xmin + k, ymin + k)
    centres = np.column_stack([cx.ravel(), cy.ravel()])
    active = np.ones((len(centres), n))  # the sources that can matter in each square
    acc = _Accumulator(n, p, density, graph, roots, hops, r, w)
    while len(centres):
        final = 2 * half <= leaf_side * (1 + 1e-9)
        diag = half * math.sqrt(2.0)
        dist, inside_f = _boundary_distance(np.ascontiguousarray(centres), graph.ax, graph.ay,
                                            graph.bx, graph.by)
        whole = (inside_f > 0.5) & (dist >= diag)
        mixed = dist < diag
        split: list[FloatArray] = []
        split_active: list[FloatArray] = []
        # squares inside F: certified by the Lipschitz bound of the distances
        if np.any(whole):
            c = centres[whole]
            g = graph.distances(c, rooted, active[whole])
            owner, decided, possible, matter = _classify(g, r, w, diag)
            big = 2 * half > moment_side * (1 + 1e-9)
            done = decided & ~(big & (owner >= 0))
            if final:
                acc.add(c, half, owner, g, possible & ~decided[:, None])
            else:
                acc.add(c[done], half, owner[done], g[done], None)
                split.append(c[~done])
                split_active.append(matter[~done])
        # squares across F's boundary: halved down to the leaves, then clipped to F
        if np.any(mixed):
            c = centres[mixed]
            if final:
                acc.add_clipped(graph, c, half, rooted, r, w)
            else:
                split.append(c)
                split_active.append(np.ones((len(c), n)))
        if final:
            break
        todo = np.concatenate(split) if split else np.empty((0, 2))
        half /= 2
        offsets = np.array([[-half, -half], [half, -half], [-half, half], [half, half]])
        centres = (todo[:, None, :] + offsets[None, :, :]).reshape(-1, 2)
        active = np.repeat(np.concatenate(split_active), 4, axis=0) if split else np.ones((0, n))
    return acc.cells(w)


def _classify(g: FloatArray, r: FloatArray, w: FloatArray, rho: float
              ) -> tuple[IntArray, BoolArray, BoolArray, FloatArray]:
    """Owner (-1: none) at the centres, whether the square is decided over its whole extent
    (|q - c| <= rho moves every g by at most rho), which cells it may meet (m, n), and which
    sources can matter in it (m, n; 1.0 or 0.0)."""
    owner, decided, possible, matter = _classify_kernel(np.ascontiguousarray(g), r, w, float(rho))
    return owner.astype(np.int64), decided > 0.5, possible > 0.5, matter


class _Accumulator:
    """Sums of the leaves per cell: mass, first moment, second moment of g_i, bound."""

    def __init__(self, n: int, p: FloatArray, density: Callable[[FloatArray], ArrayLike] | None,
                 graph: FreeSpaceGraph, roots: FloatArray, hops: IntArray, r: FloatArray,
                 w: FloatArray) -> None:
        self.n, self.p, self.density = n, p, density
        self.graph, self.roots, self.r, self.w = graph, roots, r, w
        self.targets = np.ascontiguousarray(np.concatenate([p, graph.vertices]))
        # unit vectors from each site toward the first vertex of its path to each vertex
        lead = graph.vertices[np.maximum(hops, 0)] - p[:, None, :] if hops.size else \
            np.zeros((n, 0, 2))
        norm = np.linalg.norm(lead, axis=-1, keepdims=True)
        self.lead = np.where((hops[..., None] >= 0) & (norm > 0), lead / np.where(norm > 0, norm, 1.0),
                             0.0)
        self.grad = np.zeros((n, 2))
        self.bounding: list[set[int]] = [set() for _ in range(n)]
        self.area = np.zeros(n)
        self.first = np.zeros((n, 2))
        self.mass = np.zeros(n)
        self.mfirst = np.zeros((n, 2))
        self.second = np.zeros(n)
        self.bound = np.zeros(n)
        self.squares: list[list[FloatArray]] = [[] for _ in range(n)]

    def _phi(self, c: FloatArray) -> FloatArray:
        if self.density is None:
            return np.ones(len(c))
        phi: FloatArray = np.asarray(self.density(c), dtype=np.float64)
        return phi

    def add(self, c: FloatArray, half: float, owner: IntArray, g: FloatArray,
            undecided: BoolArray | None) -> None:
        a = 4.0 * half * half
        if undecided is not None:
            # an undecided leaf may belong to any cell it could meet: it bounds each of them
            self.bound += a * undecided.sum(axis=0)
            self._bounding(g, undecided)
        keep = owner >= 0
        if not np.any(keep):
            return
        c, o = c[keep], owner[keep]
        gi = g[keep][np.arange(len(o)), o]
        self._sum(c, np.full(len(o), a), o, gi, half, c)

    def add_clipped(self, graph: FreeSpaceGraph, c: FloatArray, half: float,
                    rooted: tuple[FloatArray, FloatArray], r: FloatArray, w: FloatArray) -> None:
        boxes = shapely.box(c[:, 0] - half, c[:, 1] - half, c[:, 0] + half, c[:, 1] + half)
        pieces = shapely.intersection(boxes, graph.free)
        area = shapely.area(pieces)
        ok = area > 0.0
        if not np.any(ok):
            return
        pieces, area = pieces[ok], area[ok]
        at = shapely.get_coordinates(shapely.point_on_surface(pieces))
        cen = shapely.get_coordinates(shapely.centroid(pieces))
        g = graph.distances(at, rooted)
        owner = _classify(g, r, w, 0.0)[0]
        keep = owner >= 0
        # these leaves straddle F's boundary: count them in the bound of their owner
        np.add.at(self.bound, owner[keep], area[keep])
        if np.any(keep):
            o = owner[keep]
            mine = np.zeros((len(o), self.n), dtype=bool)
            mine[np.arange(len(o)), o] = True
            self._bounding(g[keep], mine)
            self._sum(cen[keep], area[keep], o, g[keep][np.arange(len(o)), o], half, at[keep])

    def _bounding(self, g: FloatArray, cells: BoolArray) -> None:
        """Record, for each leaf and each cell i it may belong to (``cells`` (m, n)), the other
        cell whose guard value max(g_j - r_j, 0)^2 - w_j is the least there: i's bounding one."""
        if self.n < 2 or not np.any(cells):
            return
        q = np.where(np.isfinite(g), np.maximum(g - self.r, 0.0) ** 2 - self.w, np.inf)
        order = np.argsort(q, axis=1)[:, :2]
        rows, cols = np.nonzero(cells)
        other = np.where(order[rows, 0] == cols, order[rows, 1], order[rows, 0])
        ok = np.isfinite(q[rows, other])
        for i, j in zip(cols[ok].tolist(), other[ok].tolist()):
            self.bounding[i].add(j)

    def _sum(self, c: FloatArray, a: FloatArray, o: IntArray, gi: FloatArray, half: float,
             probe: FloatArray) -> None:
        """Add leaves of centres (or centroids) c, areas a, owners o, owner distances gi, half
        side ``half``; ``probe``: points of the leaves inside F (visibility is tested there)."""
        phi = self._phi(c)
        np.add.at(self.area, o, a)
        np.add.at(self.first, o, c * a[:, None])
        m = phi * a
        np.add.at(self.mass, o, m)
        np.add.at(self.mfirst, o, c * m[:, None])
        # g_i(q)^2 over a square about its centre: g^2 + 2 h^2 / 3 (exact where g is Euclidean)
        np.add.at(self.second, o, m * (gi ** 2 + 2.0 * half * half / 3.0))
        g = self.graph
        for k in np.unique(o):
            sel = o == k
            self.squares[k].append(np.column_stack([c[sel], np.full(int(sel.sum()), half)]))
            legs = _legs(np.ascontiguousarray(probe[sel]), np.ascontiguousarray(c[sel]),
                         self.p[k], self.n, self.targets, np.ascontiguousarray(self.roots[k]),
                         np.ascontiguousarray(self.lead[k]), g.ax, g.ay, g.bx, g.by)
            self.grad[k] += (m[sel, None] * legs).sum(axis=0)

    def cells(self, w: FloatArray) -> list[GeodesicCell]:
        out = []
        for i in range(self.n):
            a, m = float(self.area[i]), float(self.mass[i])
            cen = self.first[i] / a if a > 0 else np.full(2, np.nan)
            mcen = self.mfirst[i] / m if m > 0 else np.full(2, np.nan)
            sq = np.concatenate(self.squares[i]) if self.squares[i] else np.empty((0, 3))
            grad = self.grad[i] / m if m > 0 else np.full(2, np.nan)
            out.append(GeodesicCell(i, self.p[i].copy(), float(w[i]), a, cen, float(self.second[i]),
                                    m, mcen, float(self.bound[i]), sq, grad,
                                    tuple(sorted(self.bounding[i]))))
        return out


def geodesic_cost(cells: list[GeodesicCell]) -> float:
    """H of eq. 7 in the geodesic metric: sum_i int_{V_i} (g_i(q)^2 - w_i) phi(q) dq."""
    return float(sum(c.second - c.weight * c.mass for c in cells if not c.is_empty))


def _area2(v: FloatArray) -> float:
    w = np.roll(v, -1, axis=0)
    return float(np.sum(v[:, 0] * w[:, 1] - w[:, 0] * v[:, 1]))
