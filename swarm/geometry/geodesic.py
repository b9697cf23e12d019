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

``geodesic_cell`` resolves one cell alone (what an agent needs each step): the same quadtree,
dropping every square proved to miss that cell, so that its leaves and sums are the diagram's.
What depends on the room only (the visibility graph, the clipped boundary leaves, the edges that
can block a line of sight) is kept in the ``FreeSpaceGraph``.

Pure computation (numpy, shapely, scipy, numba kernels), no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeAlias

import numpy as np
import shapely
from numpy.typing import ArrayLike
from scipy.sparse.csgraph import shortest_path

from ..arrays import BoolArray, FloatArray, FloatMatrix, FloatVector, IntArray, IntVector
from ..kernels import njit
from .workspace import Workspace

#: Leaf side (m) relative to the larger side of F's bounding box.
LEAF_FRACTION = 1.0 / 1024
#: Largest side (m), relative to the same, of a square whose moments are taken at its centre
#: (squares decided inside a cell are still split to this size for the second moment).
MOMENT_FRACTION = 1.0 / 64
#: Squares per side of the first level.
ROOT_SQUARES = 16
#: Clipped boundary squares a ``FreeSpaceGraph`` keeps (``pieces``; cleared when full).
PIECES_KEPT = 200_000
#: Quadtree levels (from the root squares) whose squares' place against F's boundary, and their
#: ``_anchor``, a ``FreeSpaceGraph`` keeps (``grid``): 16^2 + 32^2 + 64^2 + 128^2 squares.
GRID_LEVELS = 4


@njit(cache=True, export=True)
def _visible(qx: float, qy: float, tx: float, ty: float, ax: FloatVector, ay: FloatVector,
             bx: FloatVector, by: FloatVector) -> bool:
    """Whether the segment q-t crosses no edge (a, b) of F properly (touching is allowed): for
    no edge are both the edge's ends strictly on opposite sides of the segment's line and the
    segment's ends strictly on opposite sides of the edge's (``_opposite``). Every edge is
    tested, without branches (the compiler makes it vector code, 4 edges at a time): faster
    than stopping at the first blocking edge, and the same answer, as nothing else differs."""
    dx, dy = tx - qx, ty - qy
    blocked = False
    for e in range(ax.shape[0]):
        o1 = dx * (ay[e] - qy) - dy * (ax[e] - qx)
        o2 = dx * (by[e] - qy) - dy * (bx[e] - qx)
        ex, ey = bx[e] - ax[e], by[e] - ay[e]
        o3 = ex * (qy - ay[e]) - ey * (qx - ax[e])
        o4 = ex * (ty - ay[e]) - ey * (tx - ax[e])
        blocked |= _opposite(o1, o2) & _opposite(o3, o4)
    return not blocked


@njit(cache=True)
def _opposite(a: float, b: float) -> bool:
    """Whether a and b have strictly opposite signs (false where either is 0 or NaN), without
    branches. The same as a b < 0 where that product does not underflow, and by the signs where
    it does."""
    return ((a > 0.0) & (b < 0.0)) | ((a < 0.0) & (b > 0.0))


@njit(cache=True)
def _segment_gap(px: float, py: float, qx: float, qy: float, ux: float, uy: float, vx: float,
                 vy: float) -> float:
    """Euclidean distance (m) between the segments p-q and u-v (0 where they meet)."""
    d1x, d1y, d2x, d2y = qx - px, qy - py, vx - ux, vy - uy
    o1 = d1x * (uy - py) - d1y * (ux - px)
    o2 = d1x * (vy - py) - d1y * (vx - px)
    o3 = d2x * (py - uy) - d2y * (px - ux)
    o4 = d2x * (qy - uy) - d2y * (qx - ux)
    if ((o1 > 0.0) != (o2 > 0.0)) and ((o3 > 0.0) != (o4 > 0.0)) and o1 != 0.0 and o2 != 0.0 \
            and o3 != 0.0 and o4 != 0.0:
        return 0.0
    return min(_point_gap(px, py, ux, uy, vx, vy), _point_gap(qx, qy, ux, uy, vx, vy),
               _point_gap(ux, uy, px, py, qx, qy), _point_gap(vx, vy, px, py, qx, qy))


@njit(cache=True)
def _point_gap(qx: float, qy: float, x0: float, y0: float, x1: float, y1: float) -> float:
    """Distance (m) from the point q to the segment (x0, y0)-(x1, y1)."""
    ex, ey = x1 - x0, y1 - y0
    ll = ex * ex + ey * ey
    t = ((qx - x0) * ex + (qy - y0) * ey) / ll if ll > 0.0 else 0.0
    t = min(1.0, max(0.0, t))
    return math.hypot(qx - x0 - t * ex, qy - y0 - t * ey)


@njit(cache=True, export=True)
def _sight(s: FloatMatrix, t: FloatMatrix, ax: FloatVector, ay: FloatVector, bx: FloatVector,
           by: FloatVector, cx: FloatVector, cy: FloatVector, dx: FloatVector, dy: FloatVector,
           eps: float) -> FloatMatrix:
    """Whether each point s[a] (in F, at least ``eps`` from its boundary) sees each t[b] (a point
    of F or a vertex of F): 0.0 blocked (an edge crosses the segment properly), 1.0 seen, 0.5
    undecided here (the segment passes within ``eps`` m of an edge that does not end at t[b],
    or s[a] lies within eps of an edge), for the exact test of ``FreeSpaceGraph._sees``.
    (a, b): F's edges; (c, d): those that can block a line of sight.

    Seen is exact: were the segment to leave F, its first exit point would lie on an edge not
    ending at t (flagged), or on one of t's own edges, which then runs along the segment and
    either ends at a vertex inside it (whose other edge is flagged) or contains s (flagged)."""
    out = np.zeros((s.shape[0], t.shape[0]))
    for a in range(s.shape[0]):
        sx, sy = s[a, 0], s[a, 1]
        near = False
        for e in range(ax.shape[0]):
            if _point_gap(sx, sy, ax[e], ay[e], bx[e], by[e]) <= eps:
                near = True
                break
        for b in range(t.shape[0]):
            tx, ty = t[b, 0], t[b, 1]
            if not _visible(sx, sy, tx, ty, cx, cy, dx, dy):
                continue
            flag = near
            if not flag:
                lox, hix = min(sx, tx) - eps, max(sx, tx) + eps
                loy, hiy = min(sy, ty) - eps, max(sy, ty) + eps
                for e in range(ax.shape[0]):
                    if (ax[e] == tx and ay[e] == ty) or (bx[e] == tx and by[e] == ty):
                        continue
                    if max(ax[e], bx[e]) < lox or min(ax[e], bx[e]) > hix or \
                            max(ay[e], by[e]) < loy or min(ay[e], by[e]) > hiy:
                        continue
                    if _segment_gap(sx, sy, tx, ty, ax[e], ay[e], bx[e], by[e]) <= eps:
                        flag = True
                        break
            out[a, b] = 0.5 if flag else 1.0
    return out


@njit(cache=True)
def _anchor(x: float, y: float, half: float, ax: FloatVector, ay: FloatVector, bx: FloatVector,
            by: FloatVector, prev: IntVector, reflex: IntVector) -> tuple[float, float, float, int]:
    """For a square (centre (x, y), half side ``half``, m) that meets F's boundary: a point a of
    F that sees all of F within the square, so that every geodesic distance moves by at most the
    square's diagonal from its value at a. Returns a (m), a code (1.0: a found; 0.0: the square
    lies outside F; -1.0: no such point known) and the reflex vertex index of a (-1 when a is
    not a vertex). Known cases: the square meets no edge (a: its centre, if in F); one edge and
    no vertex (F in the square is convex; a: the corner farthest on F's side); one reflex vertex
    v and only v's two edges (F in the square is the square minus a convex wedge with apex v;
    a = v). ``prev[e]``: the edge ending where edge e starts; ``reflex[e]``: the index in
    ``FreeSpaceGraph.vertices`` of edge e's start, -1 if it is not reflex."""
    n_e = ax.shape[0]
    x0, y0, x1, y1 = x - half, y - half, x + half, y + half
    nv, ev, ne, e1, e2 = 0, -1, 0, -1, -1
    for e in range(n_e):
        if x0 <= ax[e] <= x1 and y0 <= ay[e] <= y1:
            nv += 1
            ev = e
        if _box_meets(x0, y0, x1, y1, ax[e], ay[e], bx[e], by[e]):
            ne += 1
            if e1 < 0:
                e1 = e
            else:
                e2 = e
    if nv == 0 and ne == 0:
        odd = False
        for e in range(n_e):
            if (ay[e] > y) != (by[e] > y):
                if ax[e] + (y - ay[e]) * (bx[e] - ax[e]) / (by[e] - ay[e]) > x:
                    odd = not odd
        return x, y, 1.0 if odd else 0.0, -1
    if nv == 0 and ne == 1:
        ex, ey = bx[e1] - ax[e1], by[e1] - ay[e1]
        best, px, py = 0.0, 0.0, 0.0
        for k in range(4):
            qx = x0 if k % 2 == 0 else x1
            qy = y0 if k < 2 else y1
            side = ex * (qy - ay[e1]) - ey * (qx - ax[e1])
            if side > best:
                best, px, py = side, qx, qy
        return px, py, 1.0 if best > 0.0 else -1.0, -1
    if nv == 1 and ne == 2 and reflex[ev] >= 0 and \
            ((e1 == ev and e2 == prev[ev]) or (e2 == ev and e1 == prev[ev])):
        return ax[ev], ay[ev], 1.0, reflex[ev]
    return 0.0, 0.0, -1.0, -1


@njit(cache=True)
def _box_meets(x0: float, y0: float, x1: float, y1: float, px: float, py: float, qx: float,
               qy: float) -> bool:
    """Whether the segment p-q meets the closed box [x0, x1] x [y0, y1] (Liang-Barsky)."""
    t0, t1 = 0.0, 1.0
    dx, dy = qx - px, qy - py
    for k in range(4):
        if k == 0:
            pk, qk = -dx, px - x0
        elif k == 1:
            pk, qk = dx, x1 - px
        elif k == 2:
            pk, qk = -dy, py - y0
        else:
            pk, qk = dy, y1 - py
        if pk == 0.0:
            if qk < 0.0:
                return False
        else:
            u = qk / pk
            if pk < 0.0:
                t0 = max(t0, u)
            else:
                t1 = min(t1, u)
            if t0 > t1:
                return False
    return True


@njit(cache=True)
def _via(qx: float, qy: float, row: FloatVector, n: int, targets: FloatMatrix, d: FloatVector,
         seen: FloatVector, ax: FloatVector, ay: FloatVector, bx: FloatVector, by: FloatVector
         ) -> tuple[float, int]:
    """min over the reflex vertices t visible from q of row[n + t] + |q - t| (m) and its t (the
    lowest index among ties; inf and -1 if none): vertices are tried in increasing order of
    that sum, so that usually one visibility test settles it. ``d``, ``seen``: from ``_ready``
    (updated, shared between sources): ``d[t]`` is |q - t| where ``seen[k + t]`` is 1.0, else
    its lower bound max(|dx|, |dy|), made exact when t may give the least sum (the least of the
    sums with the bounds, lowest index first, is exact when it is one of the sums); ``seen[t]``:
    1.0 visible, -1.0 hidden, 0.0 not tested yet."""
    k = d.shape[0]
    while True:
        best, tb = np.inf, -1
        for t in range(k):
            if seen[t] < 0.0:
                continue
            v = row[n + t] + d[t]
            if v < best:
                best, tb = v, t
        if tb < 0:
            return np.inf, -1
        if seen[k + tb] == 0.0:  # a bound: make it exact and look again
            d[tb] = math.hypot(targets[n + tb, 0] - qx, targets[n + tb, 1] - qy)
            seen[k + tb] = 1.0
            continue
        if seen[tb] == 0.0:
            seen[tb] = 1.0 if _visible(qx, qy, targets[n + tb, 0], targets[n + tb, 1], ax, ay,
                                       bx, by) else -1.0
        if seen[tb] > 0.0:
            return best, tb


@njit(cache=True)
def _ready(qx: float, qy: float, n: int, targets: FloatMatrix, d: FloatVector,
           seen: FloatVector) -> None:
    """Set ``_via``'s scratch for the point q: d[t] the lower bound max(|dx|, |dy|) <= |q - t|
    of every reflex vertex t (a hypot rounded to within one ulp, as libm's, is never
    below it: the bound is a float), nothing seen yet
    (``seen`` has twice d's length: visibility, then exactness)."""
    k = d.shape[0]
    for t in range(k):
        d[t] = max(abs(targets[n + t, 0] - qx), abs(targets[n + t, 1] - qy))
        seen[t] = 0.0
        seen[k + t] = 0.0


@njit(cache=True)
def _one(qx: float, qy: float, j: int, targets: FloatMatrix, roots: FloatMatrix, d: FloatVector,
         seen: FloatVector, ready: bool, ax: FloatVector, ay: FloatVector, bx: FloatVector,
         by: FloatVector) -> tuple[float, bool]:
    """g_j(q) (m): |q - p_j| if q sees p_j, else through the reflex vertices (``_via``); ``d``
    and ``seen`` are set on the first call that needs them (``ready`` then True)."""
    n = roots.shape[0]
    if _visible(qx, qy, targets[j, 0], targets[j, 1], ax, ay, bx, by):
        return math.hypot(targets[j, 0] - qx, targets[j, 1] - qy), ready
    if not ready:
        _ready(qx, qy, n, targets, d, seen)
    return _via(qx, qy, roots[j], n, targets, d, seen, ax, ay, bx, by)[0], True


@njit(cache=True, export=True)
def _geodesic(q: FloatMatrix, targets: FloatMatrix, roots: FloatMatrix, ax: FloatVector,
              ay: FloatVector, bx: FloatVector, by: FloatVector, active: FloatMatrix
              ) -> FloatMatrix:
    """g[m, j] = |q[m] - p_j| if q[m] sees p_j, else min over the reflex vertices t visible
    from q[m] of roots[j, t] + |q[m] - t| (inf if none): a shortest path bends only at reflex
    vertices. Only for the sources j with ``active[m, j]`` > 0 (the others are left at inf).

    ``targets``: the n sources, then the reflex vertices; ``roots[j, t]``: geodesic distance
    from source j to target t (inf when unreachable)."""
    m_count, t_count, n = q.shape[0], targets.shape[0], roots.shape[0]
    g = np.full((m_count, n), np.inf)
    d = np.empty(t_count - n)
    seen = np.zeros(2 * (t_count - n))
    for m in range(m_count):
        ready = False
        for j in range(n):
            if active[m, j] > 0.0:
                g[m, j], ready = _one(q[m, 0], q[m, 1], j, targets, roots, d, seen, ready, ax, ay,
                                      bx, by)
    return g


@njit(cache=True)
def _needed_row(qx: float, qy: float, targets: FloatMatrix, roots: FloatMatrix, ax: FloatVector,
                ay: FloatVector, bx: FloatVector, by: FloatVector, active: FloatVector,
                r: FloatVector, w: FloatVector, rho: float, only: int, g: FloatVector,
                d: FloatVector, seen: FloatVector, low: FloatVector, order: IntVector) -> bool:
    """g (m, written into ``g``): the geodesic distances from q of the sources that can matter
    in the square of half-diagonal rho about q, inf for the others. Sources are taken in
    increasing order of the lower bound max(|q - p_j| - r_j - rho, 0)^2 - w_j of their guard
    value (g_j >= |q - p_j|); once that bound exceeds the second least upper bound
    max(g_k - r_k + rho, 0)^2 - w_k of those computed, no further source is a possible owner or
    among the two least guard values (its power and guard exceed them), so ``_classify_row``
    decides the same with them at inf. Ties are taken lowest index first, and |q - p_j| is
    computed only for the sources that may come next (from the bound max(|dx|, |dy|) of it,
    which a hypot rounded to within one ulp never falls below). ``d``, ``seen``, ``low``,
    ``order``: scratch.

    With ``only`` = i >= 0 it returns False, possibly before the end, as soon as cell i is
    proved not to meet the square: ``_classify_row`` would find it impossible, its least power
    max(g_i + r_i - rho, 0)^2 - w_i being above the least upper guard value of another source
    (that least only falls as more sources are computed; before g_i is known, its Euclidean
    lower bound, shrunk by 1e-12 relative against rounding, stands in for it). Otherwise True."""
    n = roots.shape[0]
    g[:] = np.inf
    for j in range(n):  # the bound of each source's, from max(|dx|, |dy|) <= |q - p_j|
        low[j] = np.inf
        order[j] = 0  # 0: low[j] a bound of it, 1: exact, -1: source taken
        if active[j] > 0.0:
            e = max(abs(targets[j, 0] - qx), abs(targets[j, 1] - qy))
            low[j] = max(e - r[j] - rho, 0.0) ** 2 - w[j]
    least = np.inf  # with only >= 0: cell i's least power over the square, or a lower bound
    if only >= 0:
        e = math.hypot(targets[only, 0] - qx, targets[only, 1] - qy) * (1.0 - 1e-12)
        least = max(e + r[only] - rho, 0.0) ** 2 - w[only]
    rest = np.inf  # the least upper guard value of the sources other than only, so far
    hi1 = hi2 = np.inf
    ready = False
    reached = False
    while True:
        # the next source in increasing order of its lower bound (the lowest index first):
        # the least of the values, bounds or exact, is the next when it is exact
        j, best = -1, np.inf
        for t in range(n):
            if order[t] >= 0 and low[t] < best:
                j, best = t, low[t]
        if j < 0:
            break
        if order[j] == 0:
            e = math.hypot(targets[j, 0] - qx, targets[j, 1] - qy)
            low[j] = max(e - r[j] - rho, 0.0) ** 2 - w[j]
            order[j] = 1
            continue
        if not low[j] <= hi2:
            break
        order[j] = -1
        gj, ready = _one(qx, qy, j, targets, roots, d, seen, ready, ax, ay, bx, by)
        g[j] = gj
        if np.isfinite(gj):
            hi = max(gj - r[j] + rho, 0.0) ** 2 - w[j]
            if hi < hi1:
                hi1, hi2 = hi, hi1
            elif hi < hi2:
                hi2 = hi
            if j != only and hi < rest:
                rest = hi
        if only >= 0:
            if j == only:
                if not np.isfinite(gj):
                    return False
                reached = True
                least = max(gj + r[j] - rho, 0.0) ** 2 - w[j]
            if least > rest:
                return False
    return only < 0 or reached


#: F's edges as four coordinate arrays (ax, ay, bx, by), m: edge e runs from (ax, ay)[e] to
#: (bx, by)[e] with F on its left.
Edges: TypeAlias = tuple[FloatVector, FloatVector, FloatVector, FloatVector]
#: The sums of the leaves per cell, updated in place by ``_moments``: area (n,), first moment
#: (n, 2), mass (n,), first moment under the density (n, 2), second moment (n,) and gradient
#: moment (n, 2).
Sums: TypeAlias = tuple[FloatVector, FloatMatrix, FloatVector, FloatMatrix, FloatVector,
                        FloatMatrix]
#: Leaves to add: centres or centroids c (m, 2), areas a (m^2), owners (as floats), the
#: owner's distance g (m), half sides (m), points inside F (m, 2, where visibility is tested)
#: and non-decreasing batch labels.
Leaves: TypeAlias = tuple[FloatMatrix, FloatVector, FloatVector, FloatVector, FloatVector,
                          FloatMatrix, FloatVector]


@njit(cache=True, export=True)
def _moments(sums: Sums, leaves: Leaves, phi: FloatVector, targets: FloatMatrix,
             roots: FloatMatrix, hops: FloatMatrix, blocking: Edges) -> int:
    """Add the leaves to the sums, in order (as ``np.add.at`` would): area, first moment,
    mass m = phi a, its first moment, the second moment m (g^2 + 2 h^2 / 3) (exact for a square
    where g is Euclidean) and the gradient moment m g_i(q) e_i(q) (``_leg``), summed per cell
    over each batch before it is added. ``targets``, ``roots``: ``FreeSpaceGraph.roots``;
    ``hops``: ``roots_and_hops``'s hops (as floats); ``blocking``: the edges that can block a
    line of sight. Returns the number of leaves."""
    area, first, mass, mfirst, second, grad = sums
    c, a, owner, gi, half, probe, batch = leaves
    n, k = roots.shape[0], targets.shape[0] - roots.shape[0]
    partial = np.zeros((n, 2))
    started = np.zeros(n, dtype=np.bool_)
    d = np.empty(k)
    seen = np.zeros(2 * k)
    count = len(a)
    for m in range(count + 1):
        if m == count or (m > 0 and batch[m] != batch[m - 1]):
            for j in range(n):
                if started[j]:
                    grad[j, 0] += partial[j, 0]
                    grad[j, 1] += partial[j, 1]
                    started[j] = False
            if m == count:
                break
        j = int(owner[m])
        area[j] += a[m]
        first[j, 0] += c[m, 0] * a[m]
        first[j, 1] += c[m, 1] * a[m]
        mm = phi[m] * a[m]
        mass[j] += mm
        mfirst[j, 0] += c[m, 0] * mm
        mfirst[j, 1] += c[m, 1] * mm
        second[j] += mm * (gi[m] ** 2 + 2.0 * half[m] * half[m] / 3.0)
        lx, ly = _leg(probe[m, 0], probe[m, 1], c[m, 0], c[m, 1], j, targets, roots, hops, d,
                      seen, blocking)
        if started[j]:
            partial[j, 0] += mm * lx
            partial[j, 1] += mm * ly
        else:
            partial[j, 0], partial[j, 1] = mm * lx, mm * ly
            started[j] = True
    return count


@njit(cache=True)
def _leg(qx: float, qy: float, atx: float, aty: float, i: int, targets: FloatMatrix,
         roots: FloatMatrix, hops: FloatMatrix, d: FloatVector, seen: FloatVector,
         blocking: Edges) -> tuple[float, float]:
    """g_i(q) e_i(q) (m) at a point q of cell i (site p_i = targets[i]): e_i(q) is the unit
    vector in which a shortest path from p_i to q leaves p_i, so that -2 g_i e_i is the gradient
    of g_i(q)^2 in p_i. Where q sees p_i it is at - p_i (``at``: the point whose first moment is
    wanted, a clipped leaf's centroid); otherwise g_i(q) times the unit vector from p_i toward
    the first reflex vertex (``hops``) of its shortest path to the vertex t through which q is
    reached (0 where there is none)."""
    cx, cy, dx, dy = blocking
    n = roots.shape[0]
    px, py = targets[i, 0], targets[i, 1]
    if _visible(qx, qy, px, py, cx, cy, dx, dy):
        return atx - px, aty - py
    _ready(qx, qy, n, targets, d, seen)
    best, tbest = _via(qx, qy, roots[i], n, targets, d, seen, cx, cy, dx, dy)
    if tbest < 0 or hops[i, tbest] < 0.0:
        return 0.0, 0.0
    h = n + int(hops[i, tbest])
    lx, ly = targets[h, 0] - px, targets[h, 1] - py
    norm = math.sqrt(lx * lx + ly * ly)
    if not norm > 0.0:
        return 0.0, 0.0
    return best * (lx / norm), best * (ly / norm)


@njit(cache=True)
def _edge_gap(qx: float, qy: float, ax: FloatVector, ay: FloatVector, bx: FloatVector,
              by: FloatVector) -> tuple[float, bool]:
    """Distance (m) from q to the nearest edge of F, and whether q is inside F (even-odd
    crossings over every ring)."""
    best = np.inf
    odd = False
    for e in range(ax.shape[0]):
        x0, y0, x1, y1 = ax[e], ay[e], bx[e], by[e]
        d = _point_gap(qx, qy, x0, y0, x1, y1)
        if d < best:
            best = d
        if (y0 > qy) != (y1 > qy):
            xc = x0 + (qy - y0) * (x1 - x0) / (y1 - y0)
            if xc > qx:
                odd = not odd
    return best, odd


@njit(cache=True)
def _classify_row(g: FloatVector, r: FloatVector, w: FloatVector, rho: float,
                  possible: FloatVector, matter: FloatVector) -> tuple[float, bool]:
    """Owner at the centre of a square (-1.0: none) and whether the square is decided over its
    whole extent (|q - c| <= rho moves every g by at most rho), from the distances g (m) at its
    centre; writes the cells it may meet into ``possible`` and the sources that can matter
    anywhere in it into ``matter`` (1.0 or 0.0): a possible owner, or a guard value Q_j that is
    not above two others' everywhere (otherwise it never is the least of the others, whichever
    cell is asked about)."""
    n = g.shape[0]
    possible[:] = 0.0
    matter[:] = 0.0
    # the two smallest of each guard value, with the index of the smallest
    lo1 = lo2 = hi1 = hi2 = c1 = c2 = np.inf
    ilo = ihi = ic = -1
    best_power = np.inf
    ibest = -1
    for j in range(n):
        gj = g[j]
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
        gi = g[i]
        if not np.isfinite(gi):
            continue
        rest_lo = lo2 if i == ilo else lo1
        rest_hi = hi2 if i == ihi else hi1
        p_lo = max(gi + r[i] - rho, 0.0) ** 2 - w[i]
        p_hi = (gi + r[i] + rho) ** 2 - w[i]
        if p_lo <= rest_hi:
            possible[i] = 1.0
            count += 1
        if i == ibest and p_hi <= rest_lo:
            certain_best = True
    owner = -1.0
    if ibest >= 0:
        rest_c = c2 if ibest == ic else c1
        if best_power <= rest_c:
            owner = float(ibest)
    for j in range(n):
        gj = g[j]
        if not np.isfinite(gj):
            continue
        q_lo = max(gj - r[j] - rho, 0.0) ** 2 - w[j]
        if possible[j] > 0.0 or not q_lo > hi2:
            matter[j] = 1.0
    return owner, count == 0 or (count == 1 and certain_best and owner >= 0)


#: The columns of a leaf row: centre or centroid (m), half side (m), the owner's distance g (m),
#: owner, batch (the density is called once per batch), area (m^2), a point of it in F (m).
LEAF_COLUMNS = ("cx", "cy", "half", "g", "owner", "batch", "area", "px", "py")
#: ``_tree``'s result: the leaves (rows of ``LEAF_COLUMNS``; the level as batch), the
#: undecided final leaves' distances (u, n; m) and cells (u, n; 1.0 where the leaf may belong to
#: the cell), the undecided final leaves per cell (n,), the final squares across F's boundary
#: (centres (c, 2), m), the sources that can matter in each (c, n) and each one's row in
#: ``FreeSpaceGraph.grid`` (c,; -1.0 for a level not kept there), and the final half side (m;
#: -1.0 when the quadtree ended before the leaf level).
Tree: TypeAlias = tuple[FloatMatrix, FloatMatrix, FloatMatrix, FloatVector, FloatMatrix,
                        FloatMatrix, FloatVector, float]


@njit(cache=True)
def _row_scratch(n: int, k: int) -> tuple[FloatVector, FloatVector, FloatVector, FloatVector,
                                          FloatVector, FloatVector, IntVector]:
    """The work arrays of ``_needed_row`` and ``_classify_row`` for n robots and k visible
    vertices: g, possible, matter, d, seen (zeroed), low, order."""
    return (np.empty(n), np.empty(n), np.empty(n), np.empty(k), np.zeros(2 * k), np.empty(n),
            np.empty(n, dtype=np.int64))


@njit(cache=True)
def _room(a: FloatMatrix, rows: int) -> FloatMatrix:
    """``a`` if it has at least ``rows`` rows, else a copy with room for them (doubling)."""
    if rows <= a.shape[0]:
        return a
    out = np.empty((max(rows, 2 * a.shape[0]), a.shape[1]))
    out[:a.shape[0]] = a
    return out


@njit(cache=True)
def _children(c: FloatMatrix, active: FloatMatrix, within: BoolArray, at: int, x: float,
              y: float, h: float, matter: FloatVector, inside: bool) -> None:
    """Write the four halves (half side h, m) of the square centred at (x, y) into rows at..at+3,
    each with the sources ``matter`` and the flag ``inside`` (the square lies in F)."""
    for k in range(4):
        c[at + k, 0] = x - h if k % 2 == 0 else x + h
        c[at + k, 1] = y - h if k < 2 else y + h
        active[at + k, :] = matter
        within[at + k] = inside


@njit(cache=True, export=True)
def _tree(centres: FloatMatrix, half: float, sides: tuple[float, float], only: int,
          targets: FloatMatrix, roots: FloatMatrix, r: FloatVector, w: FloatVector, edges: Edges,
          blocking: Edges, links: tuple[IntVector, IntVector],
          grid: tuple[FloatMatrix, float, float]) -> Tree:
    """The quadtree of ``geodesic_cells`` in one pass, from the root squares (``centres``, half
    side ``half``, m) down to the leaf side ``sides[0]``, squares inside a cell split down to
    the moment side ``sides[1]`` (m). Per level, in order: squares in F (the Lipschitz bound
    over the half-diagonal decides them; decided ones are leaves), then squares across F's
    boundary (kept where ``_anchor``'s point may see cell ``only`` (any cell if only < 0), with
    the diagonal as the bound; clipped at the leaf level by the caller). With only >= 0, every
    square proved to miss cell ``only`` is dropped, and only its leaves are returned.
    ``targets``, ``roots``: ``FreeSpaceGraph.roots``; ``edges``: F's edges; ``blocking``: those
    that can block a line of sight; ``links``: ``FreeSpaceGraph.prev`` and ``reflex_of``;
    ``grid``: ``FreeSpaceGraph.grid``'s table (filled in here) and the root grid's origin (m)."""
    ax, ay, bx, by = edges
    table, x_min, y_min = grid
    base = 0  # the table's first row of the level
    cx, cy, dx, dy = blocking
    prev, reflex = links
    leaf_side, moment_side = sides
    n, k = roots.shape[0], targets.shape[0] - roots.shape[0]
    m_count = centres.shape[0]
    active = np.ones((m_count, n))
    within = np.zeros(m_count, dtype=np.bool_)
    leaves = np.empty((256, 9))
    und_g = np.empty((16, n))
    und_c = np.empty((16, n))
    counts = np.zeros(n)
    clip_c = np.empty((16, 2))
    clip_a = np.empty((16, n))
    clip_r = np.empty((16, 1))  # each one's row in the grid table (-1.0: a level not kept)
    n_leaves = n_und = n_clip = 0
    last = -1.0
    g, possible, matter, d, seen, low, order = _row_scratch(n, k)
    level = 0
    while m_count > 0:
        final = 2.0 * half <= leaf_side * (1.0 + 1e-9)
        big = 2.0 * half > moment_side * (1.0 + 1e-9)
        diag = half * math.sqrt(2.0)
        wide = 2.0 * math.sqrt(2.0) * half
        h = half / 2.0
        kind = np.zeros(m_count, dtype=np.int64)  # 1: in F, 2: across its boundary, 0: out
        rows = np.full(m_count, -1.0)  # each square's row in the grid table
        anchors = np.zeros((m_count, 4))  # _anchor's point, code and vertex for kind 2
        side = ROOT_SQUARES << level
        cached = base + side * side <= table.shape[0]
        for m in range(m_count):
            if within[m]:
                kind[m] = 1
                continue
            x, y = centres[m, 0], centres[m, 1]
            row = base + int((y - y_min) / (2.0 * half)) * side + int((x - x_min) / (2.0 * half)) \
                if cached else -1
            rows[m] = row
            if row >= 0 and table[row, 0] >= 0.0:
                kind[m] = int(table[row, 0])
                anchors[m, :] = table[row, 1:5]
                continue
            dist, inside = _edge_gap(x, y, ax, ay, bx, by)
            if inside and dist >= diag:
                kind[m] = 1
            elif dist < diag:
                kind[m] = 2
                px, py, code, vid = _anchor(x, y, half, ax, ay, bx, by, prev, reflex)
                anchors[m, 0], anchors[m, 1], anchors[m, 2], anchors[m, 3] = px, py, code, vid
            if row >= 0:
                table[row, 0] = kind[m]
                table[row, 1:5] = anchors[m, :]
        base += side * side
        nxt = np.empty((4 * m_count, 2))
        nxt_active = np.empty((4 * m_count, n))
        nxt_within = np.zeros(4 * m_count, dtype=np.bool_)
        n_next = 0
        # squares inside F: certified by the Lipschitz bound of the distances
        for m in range(m_count):
            if kind[m] != 1:
                continue
            x, y = centres[m, 0], centres[m, 1]
            if not _needed_row(x, y, targets, roots, cx, cy, dx, dy, active[m], r, w, diag, only,
                               g, d, seen, low, order):
                continue  # cell ``only`` cannot be here: the square adds nothing to it
            owner, decided = _classify_row(g, r, w, diag, possible, matter)
            if only >= 0 and possible[only] <= 0.0:
                continue
            o = int(owner)
            moment = decided and big and o >= 0
            if final or (decided and not moment):  # a leaf
                if o >= 0 and (only < 0 or o == only):
                    leaves = _room(leaves, n_leaves + 1)
                    leaves[n_leaves, 0], leaves[n_leaves, 1], leaves[n_leaves, 2] = x, y, half
                    leaves[n_leaves, 3], leaves[n_leaves, 4] = g[o], owner
                    leaves[n_leaves, 5], leaves[n_leaves, 6] = level, 4.0 * half * half
                    leaves[n_leaves, 7], leaves[n_leaves, 8] = x, y
                    n_leaves += 1
                if final and not decided:
                    # an undecided leaf may belong to any cell it could meet: it bounds each
                    mine = False
                    for j in range(n):
                        if possible[j] > 0.0:
                            counts[j] += 1.0
                            mine = mine or only < 0 or j == only
                    if mine:
                        und_g = _room(und_g, n_und + 1)
                        und_c = _room(und_c, n_und + 1)
                        und_g[n_und, :] = g
                        und_c[n_und, :] = possible
                        if only >= 0:
                            und_c[n_und, :] = 0.0
                            und_c[n_und, only] = possible[only]
                        n_und += 1
                continue
            if moment:
                # decided in one cell, split for its moments only: its owner alone matters in
                # it (its halves are decided in the same cell by the same bound)
                matter[:] = 0.0
                matter[o] = 1.0
            _children(nxt, nxt_active, nxt_within, n_next, x, y, h, matter, True)
            n_next += 4
        # squares across F's boundary: halved down to the leaves, then clipped to F
        for m in range(m_count):
            if kind[m] != 2:
                continue
            x, y = centres[m, 0], centres[m, 1]
            px, py, code, vid = anchors[m, 0], anchors[m, 1], anchors[m, 2], int(anchors[m, 3])
            if code == 0.0:
                continue  # outside F
            if code > 0.5:  # a sees all of F in the square: g moves by at most the diagonal
                if vid >= 0:  # a is a reflex vertex: its distances are the graph's, exact
                    for j in range(n):
                        g[j] = roots[j, n + vid] if active[m, j] > 0.0 else np.inf
                elif not _needed_row(px, py, targets, roots, cx, cy, dx, dy, active[m], r, w,
                                     wide, only, g, d, seen, low, order):
                    continue
                _classify_row(g, r, w, wide, possible, matter)
                keep = False
                for j in range(n):
                    keep = keep or (possible[j] > 0.0 and (only < 0 or j == only))
                if not keep:
                    continue
            else:
                matter[:] = active[m]
            if final:
                clip_c = _room(clip_c, n_clip + 1)
                clip_a = _room(clip_a, n_clip + 1)
                clip_r = _room(clip_r, n_clip + 1)
                clip_c[n_clip, 0], clip_c[n_clip, 1] = x, y
                clip_a[n_clip, :] = matter
                clip_r[n_clip, 0] = rows[m]
                n_clip += 1
            else:
                _children(nxt, nxt_active, nxt_within, n_next, x, y, h, matter, False)
                n_next += 4
        if final:
            last = half
            break
        centres, active, within = nxt[:n_next], nxt_active[:n_next], nxt_within[:n_next]
        m_count = n_next
        half = h
        level += 1
    return (leaves[:n_leaves].copy(), und_g[:n_und].copy(), und_c[:n_und].copy(), counts,
            clip_c[:n_clip].copy(), clip_a[:n_clip].copy(), clip_r[:n_clip, 0].copy(), last)


@njit(cache=True, export=True)
def _clipped(pieces: FloatMatrix, active: FloatMatrix, half: float, counts: FloatVector,
             only: int, batch: float, targets: FloatMatrix, roots: FloatMatrix, r: FloatVector,
             w: FloatVector, blocking: Edges) -> tuple[FloatVector, FloatMatrix, FloatMatrix,
                                                       FloatMatrix]:
    """The final squares across F's boundary (half side ``half``, m), clipped to F: ``pieces``
    rows (area (m^2), a point of the piece in F, its centroid; m), ``active`` the sources that
    can matter in each. Each piece goes to the owner at its point; with ``only`` >= 0, only those
    of cell ``only`` are kept. Returns the certified bounds per cell (n,: the area of the
    undecided leaves, ``counts`` of side 2 half, then each kept piece's), the kept pieces as
    leaf rows (``LEAF_COLUMNS``, batch ``batch``), and their distances and cells (one 1.0 per
    row, the owner) for the bounding cells."""
    cx, cy, dx, dy = blocking
    n, k = roots.shape[0], targets.shape[0] - roots.shape[0]
    a = 4.0 * half * half
    bound = a * counts
    m_count = pieces.shape[0]
    leaves = np.empty((m_count, 9))
    rows = np.empty((m_count, n))
    cells = np.zeros((m_count, n))
    g, possible, matter, d, seen, low, order = _row_scratch(n, k)
    kept = 0
    for m in range(m_count):
        area = pieces[m, 0]
        if not area > 0.0:
            continue
        px, py = pieces[m, 1], pieces[m, 2]
        _needed_row(px, py, targets, roots, cx, cy, dx, dy, active[m], r, w, 0.0, -1, g, d,
                    seen, low, order)
        o = int(_classify_row(g, r, w, 0.0, possible, matter)[0])
        if o < 0 or (only >= 0 and o != only):
            continue
        # these leaves straddle F's boundary: count them in the bound of their owner
        bound[o] += area
        leaves[kept, 0], leaves[kept, 1], leaves[kept, 2] = pieces[m, 3], pieces[m, 4], half
        leaves[kept, 3], leaves[kept, 4], leaves[kept, 5] = g[o], o, batch
        leaves[kept, 6], leaves[kept, 7], leaves[kept, 8] = area, px, py
        rows[kept, :] = g
        cells[kept, o] = 1.0
        kept += 1
    return bound, leaves[:kept].copy(), rows[:kept].copy(), cells[:kept].copy()


@njit(cache=True, export=True)
def _rooting(sources: FloatMatrix, vertices: FloatMatrix, between: FloatMatrix,
             sight: FloatMatrix, mutual: FloatMatrix) -> tuple[FloatMatrix, IntArray]:
    """Each source's geodesic distance (m) to every source and reflex vertex, (n, n + k), and the
    first reflex vertex on a shortest path from source j to vertex t (n, k; -1 where t is
    unreachable). ``between``: the vertices' shortest-path lengths; ``sight`` (n, k) and
    ``mutual`` (n, n): 1.0 where a source sees a vertex or another source. A path leaves a
    source straight to a vertex it sees, then follows ``between``; between two sources it is
    straight or passes through vertices (the least over the last one, t)."""
    n, k = sources.shape[0], vertices.shape[0]
    first = np.full((n, k), np.inf)
    for j in range(n):
        for a in range(k):
            if sight[j, a] > 0.5:
                first[j, a] = math.hypot(sources[j, 0] - vertices[a, 0],
                                         sources[j, 1] - vertices[a, 1])
    roots = np.zeros((n, n + k))
    hops = np.full((n, k), -1, dtype=np.int64)
    for j in range(n):
        for t in range(k):
            best, arg = np.inf, 0
            for a in range(k):
                v = first[j, a] + between[a, t]
                if v < best:
                    best, arg = v, a
            roots[j, n + t] = best
            if np.isfinite(best):
                hops[j, t] = arg
    for j in range(n):
        for m in range(j + 1, n):  # as seen from j, the lower index; symmetric
            v = math.hypot(sources[j, 0] - sources[m, 0], sources[j, 1] - sources[m, 1]) \
                if mutual[j, m] > 0.5 else np.inf
            for t in range(k):
                v = min(v, roots[j, n + t] + first[m, t])
            roots[j, m] = roots[m, j] = v
    return roots, hops


@njit(cache=True, export=True)
def _bounders(g: FloatMatrix, cells: FloatMatrix, r: FloatVector, w: FloatVector) -> IntArray:
    """For each leaf (distances g (m, n), m) and each cell i it may belong to (``cells`` > 0):
    the other cell j whose guard value max(g_j - r_j, 0)^2 - w_j is the least there, the lowest
    index first: rows (leaf, i, j), none where that value is infinite, each pair (i, j) once (at
    its first leaf). A leaf whose least, second or third guard values tie (finite) gives the row
    (leaf, -1, -1) instead, for the caller."""
    m_count, n = g.shape
    out = np.empty((m_count * n, 3), dtype=np.int64)
    q = np.empty(n)
    found = np.zeros((n, n), dtype=np.bool_)
    count = 0
    for m in range(m_count):
        if n < 2:
            break
        a = b = -1
        for j in range(n):
            q[j] = max(g[m, j] - r[j], 0.0) ** 2 - w[j] if np.isfinite(g[m, j]) else np.inf
            if a < 0 or q[j] < q[a]:
                a, b = j, a
            elif b < 0 or q[j] < q[b]:
                b = j
        tie = np.isfinite(q[b]) and q[a] == q[b]
        for j in range(n):
            if j != a and j != b and np.isfinite(q[j]) and q[j] == q[b]:
                tie = True
        if tie:
            for i in range(n):
                if cells[m, i] > 0.0:
                    out[count, 0], out[count, 1], out[count, 2] = m, -1, -1
                    count += 1
                    break
            continue
        for i in range(n):
            if cells[m, i] > 0.0:
                j = b if a == i else a
                if np.isfinite(q[j]) and not found[i, j]:
                    found[i, j] = True
                    out[count, 0], out[count, 1], out[count, 2] = m, i, j
                    count += 1
    return out[:count].copy()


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
        prev: list[IntArray] = []
        is_reflex: list[BoolArray] = []
        start = 0
        for r in rings:
            e_in = r - np.roll(r, 1, axis=0)
            e_out = np.roll(r, -1, axis=0) - r
            cross = e_in[:, 0] * e_out[:, 1] - e_in[:, 1] * e_out[:, 0]
            reflex.append(r[cross < 0.0])
            is_reflex.append(cross < 0.0)
            prev.append(start + np.roll(np.arange(len(r)), 1))
            start += len(r)
        flags = np.concatenate(is_reflex)
        # edges with all of F on their left (closed) cannot cross a segment between two points
        # of F properly: the crossing tests skip them (the outer walls of a convex room)
        ex, ey = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
        side = ex[:, None] * (a[None, :, 1] - a[:, None, 1]) - ey[:, None] * (a[None, :, 0] - a[:, None, 0])
        cut = side.min(axis=1) < 0.0
        #: The edges that can block a line of sight (m): those with part of F on their right.
        self.cx, self.cy = np.ascontiguousarray(a[cut, 0]), np.ascontiguousarray(a[cut, 1])
        self.dx, self.dy = np.ascontiguousarray(b[cut, 0]), np.ascontiguousarray(b[cut, 1])
        #: Per edge e (from (ax, ay)[e] to (bx, by)[e]): the edge ending where e starts, and the
        #: index in ``vertices`` of e's start (-1 if it is not a reflex vertex).
        self.prev: IntArray = np.ascontiguousarray(np.concatenate(prev), dtype=np.int64)
        self.reflex_of: IntArray = np.ascontiguousarray(
            np.where(flags, np.cumsum(flags) - 1, -1), dtype=np.int64)
        #: Reflex vertices of F (m), where shortest paths may bend.
        self.vertices: FloatArray = np.ascontiguousarray(np.concatenate(reflex)) if reflex else \
            np.empty((0, 2))
        self._closed = free.buffer(1e-9 * float(max(np.ptp(a, axis=0))))
        shapely.prepare(self._closed)
        #: ``_sees``'s answers by the two points' coordinates (a pure function of the room and
        #: the points: robots that stand still ask the same pairs again at every step).
        self._seen: dict[bytes, bool] = {}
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
        #: F's bounding box (xmin, ymin, xmax, ymax), m.
        xmin, ymin, xmax, ymax = (float(b) for b in free.bounds)
        self.bounds: tuple[float, float, float, float] = (xmin, ymin, xmax, ymax)
        half = max(xmax - xmin, ymax - ymin) / ROOT_SQUARES / 2
        steps = np.arange(ROOT_SQUARES) * 2 * half + half
        cx, cy = np.meshgrid(xmin + steps, ymin + steps)
        #: The quadtree's first squares: centres (ROOT_SQUARES^2, 2) row by row and half side, m.
        self.root_squares: tuple[FloatArray, float] = (
            np.column_stack([cx.ravel(), cy.ravel()]), half)
        self._pieces: dict[tuple[float, int, int], tuple[float, float, float, float, float]] = {}
        #: Per square of the first ``GRID_LEVELS`` quadtree levels (row by row, level by level):
        #: 0.0 outside F, 1.0 in F, 2.0 across its boundary (-1.0 not known yet), then
        #: ``_anchor``'s point, code and vertex for the latter; filled in by ``_tree``.
        #: Columns 5-9: the square clipped to F (``pieces``; -1.0 not known yet).
        self.grid: FloatArray = np.full(
            (sum((ROOT_SQUARES << k) ** 2 for k in range(GRID_LEVELS)), 10), -1.0)
        #: Half side (m) of each kept level: its first row in ``grid`` and squares per side.
        self._levels: dict[float, tuple[int, int]] = {
            self.root_squares[1] / 2 ** k: (sum((ROOT_SQUARES << j) ** 2 for j in range(k)),
                                            ROOT_SQUARES << k) for k in range(GRID_LEVELS)}

    def _sees(self, s: FloatArray, t: FloatArray) -> bool:
        """Two points of F see each other: the segment between them lies in F (closed).

        The crossing test alone is not enough between vertices: a segment can run along a
        boundary edge and on through an obstacle where two obstacles' edges merged (collinear
        vertices), touching edges only at their ends; shapely's ``covers`` settles it."""
        if not _visible(float(s[0]), float(s[1]), float(t[0]), float(t[1]), self.ax, self.ay,
                        self.bx, self.by):
            return False
        return bool(self._closed.covers(shapely.LineString([s, t])))

    def pieces(self, c: FloatArray, half: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The squares of centres c (m, 2) and half side ``half`` (m) of the quadtree's grid
        clipped to F: area (m^2), a point of each piece (shapely's point on surface) and its
        centroid (m). They depend on the room only: each square is clipped once (shapely) and
        kept, by its place in the grid (in ``grid`` for its first levels), for every later
        call."""
        out = self.piece_rows(c, half)
        return out[:, 0], out[:, 1:3], out[:, 3:5]

    def piece_rows(self, c: FloatArray, half: float) -> FloatArray:
        """``pieces`` as rows (m, 5): area (m^2), point on surface, centroid (m)."""
        xmin, ymin = self.bounds[:2]
        ix = np.floor((c[:, 0] - xmin) / (2.0 * half)).astype(np.int64)
        iy = np.floor((c[:, 1] - ymin) / (2.0 * half)).astype(np.int64)
        level = self._levels.get(half)
        if level is not None:  # kept in the grid table, columns 5-9
            base, side = level
            rows = base + iy * side + ix
            new = rows[self.grid[rows, 5] < 0.0]
            if len(new):
                new, first = np.unique(rows, return_index=True)
                first = first[self.grid[new, 5] < 0.0]
                self.grid[rows[first], 5:10] = self._by_shapely(c[first], half)
            rows_out: FloatArray = self.grid[rows, 5:10]
            return rows_out
        keys = [(half, a, b) for a, b in zip(ix.tolist(), iy.tolist())]
        fresh = [k for k, key in enumerate(keys) if key not in self._pieces]
        if fresh:
            if len(self._pieces) + len(fresh) > PIECES_KEPT:
                self._pieces.clear()
            for k, row in zip(fresh, self._by_shapely(c[fresh], half).tolist()):
                self._pieces[keys[k]] = (row[0], row[1], row[2], row[3], row[4])
        kept: FloatArray = np.array([self._pieces[key] for key in keys],
                                    dtype=np.float64).reshape(-1, 5)
        return kept

    def _by_shapely(self, c: FloatArray, half: float) -> FloatArray:
        """Squares (centres c, half side ``half``, m) clipped to F by shapely: rows of area
        (m^2), point on surface and centroid (m; NaN for an empty piece)."""
        boxes = shapely.box(c[:, 0] - half, c[:, 1] - half, c[:, 0] + half, c[:, 1] + half)
        clipped = shapely.intersection(boxes, self.free)
        out = np.full((len(c), 5), np.nan)
        out[:, 0] = shapely.area(clipped)
        ok = out[:, 0] > 0.0
        if ok.any():
            out[ok, 1:3] = shapely.get_coordinates(shapely.point_on_surface(clipped[ok]))
            out[ok, 3:5] = shapely.get_coordinates(shapely.centroid(clipped[ok]))
        return out

    def _sight(self, s: FloatArray, t: FloatArray) -> BoolArray:
        """``_sees`` for every pair of points s[a] (in F) and t[b] (in F or vertices of F), (a, b):
        the crossing kernel ``_sight`` decides all but the pairs that come within 1e-7 of F's
        size of an edge, which ``_sees`` settles."""
        s = np.ascontiguousarray(s, dtype=np.float64).reshape(-1, 2)
        t = np.ascontiguousarray(t, dtype=np.float64).reshape(-1, 2)
        out = _sight(s, t, self.ax, self.ay, self.bx, self.by, self.cx, self.cy, self.dx,
                     self.dy, 1e-7 * self.size)
        seen: BoolArray = out > 0.75
        undecided = (out > 0.25) & (out < 0.75)
        if undecided.any():
            for a, b in zip(*np.nonzero(undecided)):
                key = s[a].tobytes() + t[b].tobytes()
                known = self._seen.get(key)
                if known is None:
                    if len(self._seen) >= PIECES_KEPT:
                        self._seen.clear()
                    known = self._seen[key] = self._sees(s[a], t[b])
                seen[a, b] = known
        return seen

    def roots(self, sources: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Targets (the sources, then the reflex vertices) and each source's geodesic distance to
        every target (n, n + k), m."""
        targets, roots, _ = self.roots_and_hops(sources)
        return targets, roots

    def roots_and_hops(self, sources: FloatArray) -> tuple[FloatArray, FloatArray, IntArray]:
        """``roots``, and ``hops`` (n, k): the index of the first reflex vertex on a shortest
        path from source j to vertex t (the direction in which p_j leaves for t; -1 where t is
        unreachable)."""
        sources = np.ascontiguousarray(sources, dtype=np.float64).reshape(-1, 2)
        targets = np.concatenate([sources, self.vertices])
        seen = self._sight(sources, targets).astype(np.float64)  # each pair alone: the same
        n = len(sources)
        roots, hops = _rooting(sources, self.vertices, self.between,
                               np.ascontiguousarray(seen[:, n:]), np.ascontiguousarray(seen[:, :n]))
        return targets, roots, hops

    def distances(self, points: ArrayLike, rooted: tuple[FloatArray, FloatArray],
                  active: FloatArray | None = None) -> FloatArray:
        """Geodesic distance (m) from every source of ``rooted`` (``roots``'s result) to each of
        ``points`` (m, 2): shape (m, n), inf where unreachable. The points must lie in F.
        ``active`` (m, n), > 0 for the distances wanted (default all); the others are inf."""
        q = np.ascontiguousarray(np.asarray(points, dtype=float).reshape(-1, 2))
        targets, roots = rooted
        if active is None:
            active = np.ones((len(q), roots.shape[0]))
        out: FloatArray = _geodesic(q, targets, roots, self.cx, self.cy, self.dx, self.dy,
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
    acc = _resolve(positions, radii, weights, free, density, leaf, None)
    return [acc.cell(i) for i in range(acc.n)]


def geodesic_cell(i: int, positions: ArrayLike, radii: ArrayLike, weights: ArrayLike,
                  free: Workspace | shapely.Geometry | FreeSpaceGraph, *,
                  density: Callable[[FloatArray], ArrayLike] | None = None, leaf: float | None = None
                  ) -> GeodesicCell:
    """Cell i alone, as ``geodesic_cells(...)[i]`` gives it (the same leaves, the same sums):
    the quadtree drops every square proved to miss cell i, including squares across F's
    boundary where a point sees the whole of F in the square (``_anchor``)."""
    n = len(np.asarray(positions, dtype=float).reshape(-1, 2))
    if not (isinstance(i, (int, np.integer)) and 0 <= int(i) < n):
        raise ValueError(f"i: expected an index in [0, {n}), got {i!r}")
    return _resolve(positions, radii, weights, free, density, leaf, int(i)).cell(int(i))


def _resolve(positions: ArrayLike, radii: ArrayLike, weights: ArrayLike,
             free: Workspace | shapely.Geometry | FreeSpaceGraph,
             density: Callable[[FloatArray], ArrayLike] | None, leaf: float | None,
             only: int | None) -> _Accumulator:
    """The quadtree of ``geodesic_cells``; with ``only`` = i, the squares proved to miss cell i
    are dropped (their leaves would add nothing to cell i's sums)."""
    graph = free if isinstance(free, FreeSpaceGraph) else FreeSpaceGraph(
        free.free_polygon if isinstance(free, Workspace) else free)
    p = np.ascontiguousarray(np.asarray(positions, dtype=float).reshape(-1, 2))
    r = np.ascontiguousarray(np.asarray(radii, dtype=float).reshape(-1))
    w = np.ascontiguousarray(np.asarray(weights, dtype=float).reshape(-1))
    n = len(p)
    if n == 0 or r.shape != (n,) or w.shape != (n,):
        raise ValueError(f"positions, radii, weights: expected (n, 2), (n,), (n,) with n >= 1, "
                         f"got {p.shape}, {r.shape}, {w.shape}")
    if not (np.isfinite(p).all() and np.isfinite(w).all() and np.isfinite(r).all()
            and (r >= 0).all()):
        raise ValueError("positions, radii, weights: must be finite, radii >= 0")
    if not np.all(shapely.intersects_xy(graph.free, p[:, 0], p[:, 1])):
        raise ValueError("positions: every site must lie in the free space")
    targets, roots, hops = graph.roots_and_hops(p)
    xmin, ymin, xmax, ymax = graph.bounds
    size = max(xmax - xmin, ymax - ymin)
    leaf_side = size * LEAF_FRACTION if leaf is None else float(leaf)
    moment_side = size * MOMENT_FRACTION
    centres, half = graph.root_squares
    acc = _Accumulator(n, p, density, graph, targets, roots, hops, r, w, only)
    i = -1 if only is None else only
    blocking = (graph.cx, graph.cy, graph.dx, graph.dy)
    leaves, und_g, und_cells, counts, clip_c, clip_active, clip_rows, last = _tree(
        centres, half, (leaf_side, moment_side), i, targets, roots, r, w,
        (graph.ax, graph.ay, graph.bx, graph.by), blocking, (graph.prev, graph.reflex_of),
        (graph.grid, xmin, ymin))
    if last > 0.0:  # the leaf level was reached: the squares across F's boundary, clipped
        pieces = graph.grid[clip_rows.astype(np.int64), 5:10] if len(clip_rows) and \
            clip_rows[0] >= 0.0 else None
        if pieces is None or (pieces[:, 0] < 0.0).any():  # a level not kept, or not clipped yet
            pieces = graph.piece_rows(clip_c, last)
        acc.bound, edge, edge_g, edge_cells = _clipped(
            pieces, clip_active, last, counts, i,
            float(leaves[-1, 5] + 1.0) if len(leaves) else 0.0, targets, roots, r, w, blocking)
        leaves = np.concatenate([leaves, edge])
        und_g, und_cells = np.concatenate([und_g, edge_g]), np.concatenate([und_cells, edge_cells])
    acc.add(leaves)
    acc.bounding_leaves(und_g, und_cells)
    return acc


class _Accumulator:
    """Sums of the leaves per cell: mass, first moment, second moment of g_i, bound."""

    def __init__(self, n: int, p: FloatArray, density: Callable[[FloatArray], ArrayLike] | None,
                 graph: FreeSpaceGraph, targets: FloatArray, roots: FloatArray, hops: IntArray,
                 r: FloatArray, w: FloatArray, only: int | None = None) -> None:
        self.n, self.p, self.density, self.only = n, p, density, only
        self.graph, self.roots, self.r, self.w = graph, roots, r, w
        #: the sources (p), then F's reflex vertices (``FreeSpaceGraph.roots_and_hops``)
        self.targets = targets
        self.hops = np.ascontiguousarray(hops, dtype=np.float64)
        self.grad = np.zeros((n, 2))
        self.bounding: list[set[int]] = [set() for _ in range(n)]
        self.area = np.zeros(n)
        self.first = np.zeros((n, 2))
        self.mass = np.zeros(n)
        self.mfirst = np.zeros((n, 2))
        self.second = np.zeros(n)
        self.bound = np.zeros(n)
        #: the leaves added, per call: centres or centroids (m, 2), half sides, owners
        self.added: list[tuple[FloatArray, FloatArray, FloatArray]] = []

    def _phi(self, c: FloatArray) -> FloatArray:
        if self.density is None:
            return np.ones(len(c))
        phi: FloatArray = np.asarray(self.density(c), dtype=np.float64)
        return phi

    def add(self, leaves: FloatArray) -> None:
        """Add leaf rows (``LEAF_COLUMNS``) in their order, each batch as one (``_sum``)."""
        if len(leaves):
            cols = np.ascontiguousarray(leaves.T)  # one copy: each column contiguous
            self._sum(np.ascontiguousarray(leaves[:, :2]), cols[6], cols[4], cols[3], cols[2],
                      np.ascontiguousarray(leaves[:, 7:9]), cols[5])

    def bounding_leaves(self, g: FloatArray, cells: FloatArray) -> None:
        """Record, for each leaf and each cell i it may belong to (``cells`` (m, n), 1.0 where it
        may, else 0.0), the other
        cell whose guard value max(g_j - r_j, 0)^2 - w_j is the least there: i's bounding one
        (``_bounders``; rows with tied guard values are settled here, by numpy's argsort as
        before)."""
        if self.n < 2 or not cells.any():
            return
        pairs = _bounders(np.ascontiguousarray(g), np.ascontiguousarray(cells), self.r, self.w)
        tied = pairs[:, 1] < 0
        for i, j in pairs[~tied, 1:].tolist():  # each pair once
            self.bounding[i].add(j)
        if tied.any():
            rows = pairs[tied, 0]
            g, cells = g[rows], cells[rows]
            q = np.where(np.isfinite(g), np.maximum(g - self.r, 0.0) ** 2 - self.w, np.inf)
            order = np.argsort(q, axis=1)[:, :2]
            rows, cols = np.nonzero(cells)
            other = np.where(order[rows, 0] == cols, order[rows, 1], order[rows, 0])
            ok = np.isfinite(q[rows, other])
            for i, j in zip(cols[ok].tolist(), other[ok].tolist()):
                self.bounding[i].add(j)

    def _sum(self, c: FloatArray, a: FloatArray, o: FloatArray, gi: FloatArray, half: FloatArray,
             probe: FloatArray, batch: FloatArray) -> None:
        """Add leaves of centres (or centroids) c, areas a, owners o (as floats), owner
        distances gi, half
        sides ``half`` (m); ``probe``: points of the leaves inside F (visibility is tested
        there); ``batch``: non-decreasing labels of the batches in which the leaves were found
        (the density is called once per batch; each cell's gradient moment is summed per batch,
        then added): ``_moments``."""
        c = np.ascontiguousarray(c)
        if self.density is None:
            phi = np.ones(len(c))
        else:
            cuts = np.flatnonzero(batch[1:] != batch[:-1]) + 1
            phi = np.concatenate([self._phi(part) for part in np.split(c, cuts)])
        g = self.graph
        _moments((self.area, self.first, self.mass, self.mfirst, self.second, self.grad),
                 (c, np.ascontiguousarray(a), np.ascontiguousarray(o, dtype=np.float64),
                  np.ascontiguousarray(gi),
                  np.ascontiguousarray(half), np.ascontiguousarray(probe),
                  np.ascontiguousarray(batch, dtype=np.float64)),
                 np.ascontiguousarray(phi, dtype=np.float64), self.targets, self.roots,
                 self.hops, (g.cx, g.cy, g.dx, g.dy))
        self.added.append((c, half, o))

    def cell(self, i: int) -> GeodesicCell:
        """Cell i from the sums."""
        a, m = float(self.area[i]), float(self.mass[i])
        cen = self.first[i] / a if a > 0 else np.full(2, np.nan)
        mcen = self.mfirst[i] / m if m > 0 else np.full(2, np.nan)
        mine = [np.column_stack([c, h]) if self.only == i else
                np.column_stack([c[o == i], h[o == i]]) for c, h, o in self.added]
        sq = np.concatenate(mine) if mine else np.empty((0, 3))
        grad = self.grad[i] / m if m > 0 else np.full(2, np.nan)
        return GeodesicCell(i, self.p[i].copy(), float(self.w[i]), a, cen, float(self.second[i]),
                            m, mcen, float(self.bound[i]), sq, grad,
                            tuple(sorted(self.bounding[i])))


def geodesic_cost(cells: list[GeodesicCell]) -> float:
    """H of eq. 7 in the geodesic metric: sum_i int_{V_i} (g_i(q)^2 - w_i) phi(q) dq."""
    return float(sum(c.second - c.weight * c.mass for c in cells if not c.is_empty))


def _area2(v: FloatArray) -> float:
    w = np.roll(v, -1, axis=0)
    return float(np.sum(v[:, 0] * w[:, 1] - w[:, 0] * v[:, 1]))
