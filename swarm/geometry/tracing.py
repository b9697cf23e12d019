"""Compiled tracing of a cell boundary: pole, pruning, arcs, vertices and polar moments.

A non-empty cell is convex, so seen from a pole c inside it the boundary is the radial function
rho(phi) = min_k T_k(phi), T_k the exit distance of the ray c + t u(phi) from constraint k
(``constraints.exit_distance``). The boundary is a cyclic list of arcs, each on one constraint,
between vertices where the minimising constraint changes. ``build`` finds them: rays around the
pole, neighbour pruning with a rigorous reach bound, vertices by Illinois regula falsi between
rays, a check that no third constraint cuts a vertex or the inside of an arc, and Gauss-Kronrod
(7, 15) integration of the polar moments, subdivided until the error estimate meets the tolerance.
See docs/geometry.md. ``build`` returns a ``Trace``; ``pack`` flattens it for Python.
"""

from __future__ import annotations

import math
from typing import NamedTuple, TypeAlias

import numpy as np
from numpy.typing import NDArray

from ..arrays import FloatMatrix, FloatVector, IntVector
from ..kernels import njit
from .constraints import exit_distance, pair_value, site_interval
from .quadrature import NODES, WEIGHTS_G, WEIGHTS_K

TWO_PI = 2.0 * math.pi
#: Widest piece of a curved arc integrated by one Gauss-Kronrod rule (rad).
PIECE_MAX = math.pi / 4.0
#: Widest first piece of a curved arc in a boundary polygon, before bisection (rad).
POLYGON_PIECE = math.pi / 24.0
#: Adaptive quadrature stops halving below this width (rad) or after this many pieces.
MIN_PIECE = 1e-7
MAX_PIECES = 4096
#: Most points of a boundary polygon (a cap against pathological tolerances).
MAX_POLYGON_POINTS = 200000
_INF = math.inf

# Outcome codes of ``build``.
EMPTY = 0
OK = 1
BAD_POSITIONS = 2  # NaN or infinite positions
BAD_RADII = 3  # NaN, infinite or negative radii
BAD_WEIGHTS = 4  # NaN or infinite weights

#: What ``build`` takes after (i, p, r, w) and before the hint, as ``cell.build_settings`` gives
#: it: (workspace edge rows, workspace vertices (m), scale = workspace diameter (m), rays of the
#: first pass, neighbours kept before pruning, angle offset of the rays (rad), quadrature rtol).
TraceSettings: TypeAlias = tuple[FloatMatrix, FloatMatrix, float, int, int, float, float]
#: ``pack``'s flat result: (floats, ints).
PackedCell: TypeAlias = tuple[FloatVector, IntVector]


class Trace(NamedTuple):
    """What ``build`` returns (inside the compiled kernels; ``pack`` flattens it for Python).

    status: ``OK``, ``EMPTY`` or a ``BAD_*`` code; js: the agents of the pairwise constraint
    rows; cons (K, 4), n_pairs: the constraint rows (``constraints``); site: (x_i, y_i, r_i, w_i);
    pole (2,) m and from_site: the pole of the rays and whether it is p_i; starts, ends (rad) and
    which: the arcs of the boundary and their constraints; area (m^2), centroid (2,) m (uniform
    density, NaN when empty), second (m^4, about p_i), err: the quadrature error estimate (m^2);
    neighbors: the sorted agents whose constraints bound the cell.
    """

    status: int
    js: IntVector
    cons: FloatMatrix
    n_pairs: int
    site: FloatVector
    pole: FloatVector
    from_site: bool
    starts: FloatVector
    ends: FloatVector
    which: IntVector
    area: float
    centroid: FloatVector
    second: float
    err: float
    neighbors: IntVector


@njit(cache=True)
def check_config(p: FloatMatrix, r: FloatVector, w: FloatVector) -> int:
    """Status code of a configuration: OK, or which argument holds a bad number."""
    for j in range(p.shape[0]):
        if not (math.isfinite(p[j, 0]) and math.isfinite(p[j, 1])):
            return BAD_POSITIONS
        if not (math.isfinite(r[j]) and r[j] >= 0.0):
            return BAD_RADII
        if not math.isfinite(w[j]):
            return BAD_WEIGHTS
    return OK


@njit(cache=True)
def relaxation(cons: FloatMatrix, n_pairs: int, site: FloatVector,
               ws_vertices: FloatMatrix) -> tuple[FloatVector, FloatVector]:
    """Convex polygon (m, CCW) containing the cell: S cut by one half-plane per neighbour.

    Outside disk j, g_ij = L(q) + 2 r_i d_i + 2 r_j d_j with L affine, and inside it g_ij is
    larger; since d_i + d_j >= D, R_ij lies in the half-plane L(q) <= -2 min(r_i, r_j) D
    (the power bisector, shifted). An empty polygon proves the cell empty.
    """
    xs = ws_vertices[:, 0].copy()
    ys = ws_vertices[:, 1].copy()
    xi, yi, ri, wi = site[0], site[1], site[2], site[3]
    for k in range(n_pairs):
        xj, yj, rj, wj = cons[k, 0], cons[k, 1], cons[k, 2], cons[k, 3]
        ax, ay = 2.0 * (xj - xi), 2.0 * (yj - yi)
        dd = math.sqrt((xj - xi) ** 2 + (yj - yi) ** 2)
        bound = (xj * xj + yj * yj - xi * xi - yi * yi - ri * ri + rj * rj + wi - wj
                 - 2.0 * min(ri, rj) * dd)
        xs, ys = _clip(xs, ys, ax, ay, bound)
        if len(xs) == 0:
            break
    return xs, ys


@njit(cache=True)
def _clip(xs: FloatVector, ys: FloatVector, ax: float, ay: float,
          bound: float) -> tuple[FloatVector, FloatVector]:
    """Sutherland-Hodgman: the convex polygon (xs, ys) cut to a x + a y <= bound."""
    n = len(xs)
    ox = []
    oy = []
    for k in range(n):
        k2 = (k + 1) % n
        f1 = ax * xs[k] + ay * ys[k] - bound
        f2 = ax * xs[k2] + ay * ys[k2] - bound
        if f1 <= 0.0:
            ox.append(xs[k])
            oy.append(ys[k])
        if (f1 < 0.0 < f2) or (f2 < 0.0 < f1):
            t = f1 / (f1 - f2)
            ox.append(xs[k] + t * (xs[k2] - xs[k]))
            oy.append(ys[k] + t * (ys[k2] - ys[k]))
    out_x = np.empty(len(ox))
    out_y = np.empty(len(oy))
    for k in range(len(ox)):
        out_x[k] = ox[k]
        out_y[k] = oy[k]
    return out_x, out_y


#: A pole closer than this fraction of the workspace diameter to a constraint boundary is
#: moved inward: rays grazing a nearby edge would lose precision in the polar angle.
POLE_MARGIN = 1e-4


@njit(cache=True)
def _strictly_inside(x: float, y: float, cons: FloatMatrix, n_pairs: int, site: FloatVector,
                     scale: float) -> bool:
    """Whether (x, y) lies inside every constraint by at least POLE_MARGIN * scale (m).

    For a pairwise constraint the margin is tested on g_ij against a bound of its gradient at
    (x, y), so it is a distance too."""
    margin = POLE_MARGIN * scale
    xi, yi, ri, wi = site[0], site[1], site[2], site[3]
    di = math.sqrt((x - xi) ** 2 + (y - yi) ** 2)
    for k in range(n_pairs):
        xj, yj, rj = cons[k, 0], cons[k, 1], cons[k, 2]
        dj = math.sqrt((x - xj) ** 2 + (y - yj) ** 2)
        grad = 2.0 * (di + ri) + 2.0 * max(dj - rj, 0.0)
        if pair_value(x, y, xi, yi, ri, wi, xj, yj, rj, cons[k, 3]) >= -margin * grad:
            return False
    for e in range(n_pairs, cons.shape[0]):
        if cons[e, 0] * x + cons[e, 1] * y - cons[e, 2] >= -margin:
            return False
    return True


@njit(cache=True)
def _centre(x: float, y: float, cons: FloatMatrix, n_pairs: int, site: FloatVector,
            t_cap: float) -> tuple[float, float]:
    """Move an inside point toward the middle of the cell: midpoints of the chords through it,
    alternately along x and y (two rounds), so that no boundary is close to the pole."""
    for rnd in range(4):
        ux, uy = (1.0, 0.0) if rnd % 2 == 0 else (0.0, 1.0)
        fwd, bwd = t_cap, t_cap
        for k in range(cons.shape[0]):
            fwd = min(fwd, exit_distance(k, n_pairs, cons, site, x, y, False, ux, uy, t_cap))
            bwd = min(bwd, exit_distance(k, n_pairs, cons, site, x, y, False, -ux, -uy, t_cap))
        shift = 0.5 * (fwd - bwd)
        x, y = x + shift * ux, y + shift * uy
    return x, y


@njit(cache=True)
def choose_pole(cons: FloatMatrix, n_pairs: int, site: FloatVector, scale: float, offset: float,
                ws_vertices: FloatMatrix) -> tuple[bool, float, float, bool]:
    """A point strictly inside the cell: p_i if it is, else another; not found if empty.

    Returns (found, x, y, from_site). In order: p_i itself (if at least POLE_MARGIN inside);
    emptiness of the half-plane
    ``relaxation`` (a proof); the relaxation's centroid; chord midpoints of rays from p_i, cut
    by every constraint in closed form (``site_interval``), 64 then 1024 rays spread over the
    angle under which p_i sees the relaxation. A point found other than p_i is centred
    (``_centre``). A cell that none of the rays meets (seen from p_i under less than 1/1024 of
    that angle) is reported empty.
    """
    x0, y0 = site[0], site[1]
    if _strictly_inside(x0, y0, cons, n_pairs, site, scale):
        return True, x0, y0, True
    rx, ry = relaxation(cons, n_pairs, site, ws_vertices)
    nv = len(rx)
    if nv < 3:
        return False, 0.0, 0.0, False
    area2 = 0.0
    cx = cy = 0.0
    for k in range(nv):
        k2 = (k + 1) % nv
        cr = rx[k] * ry[k2] - rx[k2] * ry[k]
        area2 += cr
        cx += (rx[k] + rx[k2]) * cr
        cy += (ry[k] + ry[k2]) * cr
    if not area2 > 1e-18 * scale * scale:
        return False, 0.0, 0.0, False
    cx /= 3.0 * area2
    cy /= 3.0 * area2
    t_cap = 4.0 * scale
    if _strictly_inside(cx, cy, cons, n_pairs, site, scale):
        cx, cy = _centre(cx, cy, cons, n_pairs, site, t_cap)
        return True, cx, cy, False
    # The angular range of the relaxation seen from p_i (the whole circle if p_i is inside).
    lo, span = offset, TWO_PI
    inside = True
    for k in range(nv):
        k2 = (k + 1) % nv
        if (rx[k2] - rx[k]) * (y0 - ry[k]) - (ry[k2] - ry[k]) * (x0 - rx[k]) < 0.0:
            inside = False
            break
    if not inside:
        base = math.atan2(cy - y0, cx - x0)
        amin, amax = 0.0, 0.0
        for k in range(nv):
            d = math.atan2(ry[k] - y0, rx[k] - x0) - base
            d = (d + math.pi) % TWO_PI - math.pi
            amin = min(amin, d)
            amax = max(amax, d)
        lo, span = base + amin, amax - amin
    for n_rays in (64, 1024):
        best, best_t, best_ux, best_uy = -_INF, 0.0, 0.0, 0.0
        for m in range(n_rays):
            phi = lo + (m + 0.5) * span / n_rays
            ux, uy = math.cos(phi), math.sin(phi)
            a, b = 0.0, _INF
            for e in range(n_pairs, cons.shape[0]):
                nu = cons[e, 0] * ux + cons[e, 1] * uy
                slack = cons[e, 2] - cons[e, 0] * x0 - cons[e, 1] * y0
                if nu > 0.0:
                    b = min(b, slack / nu)
                elif nu < 0.0:
                    a = max(a, slack / nu)
                elif slack < 0.0:
                    b = -_INF
            for k in range(n_pairs):
                if b <= a:
                    break
                aj, bj = site_interval(x0, y0, site[2], site[3], cons[k, 0], cons[k, 1],
                                       cons[k, 2], cons[k, 3], ux, uy)
                a = max(a, aj)
                b = min(b, bj)
            if b - a > best:
                best, best_t, best_ux, best_uy = b - a, 0.5 * (a + b), ux, uy
        if best > 1e-9 * scale:
            qx, qy = _centre(x0 + best_t * best_ux, y0 + best_t * best_uy, cons, n_pairs, site,
                             t_cap)
            return True, qx, qy, False
    return False, 0.0, 0.0, False


@njit(cache=True)
def apex(x0: float, y0: float, x1: float, y1: float, x2: float, y2: float, x3: float,
         y3: float) -> tuple[bool, float, float, float]:
    """Apex of the triangle on chord P1 P2 whose other sides extend the chords P0 P1 and P2 P3.

    For a convex curve through P0, P1, P2, P3 in this order, its part between P1 and P2 lies in
    that triangle. Returns (ok, x, y, height): ``height`` is the apex's distance from the chord
    (m); ok is False when the triangle does not close or a neighbouring chord has no length.
    """
    ax, ay = x1 - x0, y1 - y0
    cx, cy = x2 - x1, y2 - y1
    bx, by = x3 - x2, y3 - y2
    la, lc, lb = math.hypot(ax, ay), math.hypot(cx, cy), math.hypot(bx, by)
    if lc == 0.0:
        return True, x1, y1, 0.0
    if la == 0.0 or lb == 0.0:
        return False, x1, y1, _INF
    sa = max((ax * cy - ay * cx) / (la * lc), 0.0)
    ca = (ax * cx + ay * cy) / (la * lc)
    sb = max((cx * by - cy * bx) / (lc * lb), 0.0)
    cb = (cx * bx + cy * by) / (lc * lb)
    sab = sa * cb + ca * sb
    if sab <= 1e-12:
        if sa > 0.0 and sb > 0.0:
            return False, x1, y1, _INF
        return True, x1, y1, 0.0
    side = lc * sb / sab
    return True, x1 + side * ax / la, y1 + side * ay / la, lc * sa * sb / sab


@njit(cache=True)
def reach_and_hull(phi: FloatVector, rho: FloatVector, px: float,
                   py: float) -> tuple[float, FloatMatrix]:
    """Two bounds of a convex region from exact boundary distances ``rho`` along the increasing
    angles ``phi`` around the pole (px, py) (m).

    The boundary between consecutive rays lies in the triangle on their chord whose other sides
    extend the neighbouring chords (convexity). Returns (reach, hull): the farthest triangle
    corner from the pole (m), an upper bound of the distance to any point of the region, and
    the points (m) whose convex hull contains the region (the boundary points and the apexes).
    (inf, empty) when a triangle does not close.
    """
    m = len(phi)
    hull = np.empty((2 * m, 2))
    xs = rho * np.cos(phi)
    ys = rho * np.sin(phi)
    best = 0.0
    for k in range(m):
        k0, k2, k3 = (k - 1) % m, (k + 1) % m, (k + 2) % m
        ok, qx, qy, _ = apex(xs[k0], ys[k0], xs[k], ys[k], xs[k2], ys[k2], xs[k3], ys[k3])
        if not ok:
            return _INF, np.empty((0, 2))
        best = max(best, math.hypot(xs[k], ys[k]), math.hypot(qx, qy))
        hull[2 * k, 0], hull[2 * k, 1] = px + xs[k], py + ys[k]
        hull[2 * k + 1, 0], hull[2 * k + 1, 1] = px + qx, py + qy
    return best, hull


@njit(cache=True)
def _contains_all(points: FloatMatrix, site: FloatVector, xj: float, yj: float, rj: float,
                  wj: float) -> bool:
    """Whether pairwise region R_ij contains every point (so, being convex, their hull)."""
    if len(points) == 0:
        return False
    for k in range(len(points)):
        if pair_value(points[k, 0], points[k, 1], site[0], site[1], site[2], site[3], xj, yj,
                      rj, wj) > 0.0:
            return False
    return True


@njit(cache=True)
def sample_rays(cons: FloatMatrix, n_pairs: int, site: FloatVector, px: float, py: float,
                from_site: bool, phi: FloatVector, t_cap: float) -> FloatMatrix:
    """Exit distances (K, M) of every constraint along the rays at angles ``phi``."""
    t = np.empty((cons.shape[0], len(phi)))
    for m in range(len(phi)):
        ux, uy = math.cos(phi[m]), math.sin(phi[m])
        for k in range(cons.shape[0]):
            t[k, m] = exit_distance(k, n_pairs, cons, site, px, py, from_site, ux, uy, t_cap)
    return t


@njit(cache=True)
def vertex_angle(a: int, b: int, lo: float, f_lo: float, hi: float, f_hi: float,
                 cons: FloatMatrix, n_pairs: int, site: FloatVector, px: float, py: float,
                 from_site: bool, t_cap: float) -> float:
    """Angle in [lo, hi] where constraint a stops and b starts bounding the cell (rad).

    Illinois regula falsi on 1/T_b - 1/T_a (<= 0 at lo, >= 0 at hi): the reciprocal exit
    distance is smooth and bounded (a sinusoid for a straight edge), so it converges fast even
    where T itself is huge; a bisection step whenever the bracket fails to halve over two
    steps keeps the worst case linear. Runs until the bracket is one rounding unit wide.
    """
    side = 0
    x = lo
    width_1 = width_2 = _INF  # bracket widths one and two steps ago
    for _ in range(200):
        width = hi - lo
        if width <= 4e-16 * (1.0 + abs(lo)):
            break
        if f_hi != f_lo:
            x = lo - f_lo * (hi - lo) / (f_hi - f_lo)
        # Bisect when the regula falsi point is unusable or the bracket has not halved over two
        # steps (a very steep or flat gap function, e.g. a pole almost on a workspace edge).
        if not (x > lo and x < hi) or width > 0.5 * width_2:
            x = 0.5 * (lo + hi)
        width_2, width_1 = width_1, width
        ux, uy = math.cos(x), math.sin(x)
        h = 1.0 / exit_distance(b, n_pairs, cons, site, px, py, from_site, ux, uy, t_cap) \
            - 1.0 / exit_distance(a, n_pairs, cons, site, px, py, from_site, ux, uy, t_cap)
        if h == 0.0:
            return x
        if h < 0.0:
            lo, f_lo = x, h
            if side == -1:
                f_hi *= 0.5
            side = -1
        else:
            hi, f_hi = x, h
            if side == 1:
                f_lo *= 0.5
            side = 1
    return 0.5 * (lo + hi)


@njit(cache=True)
def _insert(phi: FloatVector, t: FloatMatrix, new_phi: FloatVector, new_t: FloatMatrix,
            offset: float) -> tuple[FloatVector, FloatMatrix]:
    """Add rays (angles normalised to [offset, offset + 2 pi)) to the sample set, sorted."""
    m, n = len(phi), len(new_phi)
    allphi = np.empty(m + n)
    allphi[:m] = phi
    for k in range(n):
        allphi[m + k] = offset + (new_phi[k] - offset) % TWO_PI
    allt = np.empty((t.shape[0], m + n))
    allt[:, :m] = t
    allt[:, m:] = new_t
    order = np.argsort(allphi)
    out_phi = allphi[order]
    out_t = np.empty_like(allt)
    for k in range(m + n):
        out_t[:, k] = allt[:, order[k]]
    return out_phi, out_t


@njit(cache=True)
def _arcs(cons: FloatMatrix, n_pairs: int, site: FloatVector, px: float, py: float,
          from_site: bool, phi: FloatVector, t: FloatMatrix, t_cap: float,
          tol: float) -> tuple[FloatVector, FloatVector, IntVector, IntVector, IntVector,
                               FloatVector, FloatVector]:
    """Arcs between the vertices found between consecutive rays.

    Returns (starts, ends, which, act, sw, rv, cut): ``act`` the bounding constraint on each
    ray, ``sw`` the rays after which a vertex lies, ``rv`` the vertices' distances from the
    pole, and ``cut`` the vertex angles where a third constraint cuts in (those rays must join
    the sample set before the arcs are final).
    """
    m = len(phi)
    act = np.empty(m, dtype=np.int64)
    for k in range(m):
        act[k] = np.argmin(t[:, k])
    n_sw = 0
    for k in range(m):
        if act[k] != act[(k + 1) % m]:
            n_sw += 1
    sw = np.empty(n_sw, dtype=np.int64)
    q = 0
    for k in range(m):
        if act[k] != act[(k + 1) % m]:
            sw[q] = k
            q += 1
    cut: list[float] = []
    if n_sw == 0:
        starts = np.array([phi[0]])
        ends = np.array([phi[0] + TWO_PI])
        which = np.array([act[0]])
        return starts, ends, which, act, sw, np.empty(0), np.array(cut, dtype=np.float64)
    ends = np.empty(n_sw)
    which = np.empty(n_sw, dtype=np.int64)
    rv = np.empty(n_sw)
    for s in range(n_sw):
        k = sw[s]
        k2 = (k + 1) % m
        a, b = act[k], act[k2]
        lo = phi[k]
        hi = phi[k2] + (TWO_PI if k2 == 0 else 0.0)
        f_lo = 1.0 / t[b, k] - 1.0 / t[a, k]
        f_hi = 1.0 / t[b, k2] - 1.0 / t[a, k2]
        x = vertex_angle(a, b, lo, f_lo, hi, f_hi, cons, n_pairs, site, px, py, from_site,
                         t_cap)
        ux, uy = math.cos(x), math.sin(x)
        ta = exit_distance(a, n_pairs, cons, site, px, py, from_site, ux, uy, t_cap)
        tb = exit_distance(b, n_pairs, cons, site, px, py, from_site, ux, uy, t_cap)
        lim = min(ta, tb) - tol
        for q in range(cons.shape[0]):
            if q != a and q != b:
                if exit_distance(q, n_pairs, cons, site, px, py, from_site, ux, uy, t_cap) < lim:
                    cut.append(x)
                    break
        ends[s] = x
        which[s] = a
        rv[s] = min(ta, tb)
    starts = np.empty(n_sw)
    starts[1:] = ends[:-1]
    starts[0] = ends[-1] - TWO_PI
    return starts, ends, which, act, sw, rv, np.array(cut, dtype=np.float64)


@njit(cache=True)
def is_straight(k: int, n_pairs: int, cons: FloatMatrix, site: FloatVector) -> bool:
    """Whether constraint k's boundary is a line: a workspace edge, or a pair with r_i = r_j = 0
    (the power-diagram bisector)."""
    return k >= n_pairs or (site[2] == 0.0 and cons[k, 2] == 0.0)


@njit(cache=True)
def _merge(phi: FloatVector, t: FloatMatrix, act: IntVector, sw: IntVector, xv: FloatVector,
           rv: FloatVector, bk: IntVector) -> tuple[FloatVector, FloatVector, IntVector]:
    """Boundary points in angular order: every ray's exit point and the vertices between rays.

    Returns (ang, rho, seg): ``seg[k]`` is the constraint bounding the cell from point k to
    point k+1 (cyclic).
    """
    m_rays, n_sw = len(phi), len(sw)
    n = m_rays + n_sw
    ang = np.empty(n)
    rho = np.empty(n)
    seg = np.empty(n, dtype=np.int64)
    k = 0
    s = 0
    for m in range(m_rays):
        ang[k], rho[k], seg[k] = phi[m], t[act[m], m], act[m]
        k += 1
        if s < n_sw and sw[s] == m:
            ang[k], rho[k], seg[k] = xv[s], rv[s], bk[s]
            k += 1
            s += 1
    return ang, rho, seg


@njit(cache=True)
def _uncertified(ang: FloatVector, rho: FloatVector, seg: IntVector, cons: FloatMatrix,
                 n_pairs: int, site: FloatVector, px: float, py: float, from_site: bool,
                 t_cap: float, tol_g: float) -> FloatVector:
    """Midpoint angles of the curved segments that no constraint provably leaves alone.

    The boundary of convex R_A between two of its points lies in the triangle on their chord
    whose other sides extend the chords to R_A's boundary points one segment-width before and
    after. If every other region contains the triangle's apex (it contains the other two
    corners already, and regions are convex), no constraint can cut the segment. Otherwise the
    segment is split (its midpoint returned), as it is when the triangle does not close or a
    neighbouring ray misses R_A's boundary.
    """
    n = len(ang)
    out = []
    for k in range(n):
        a = seg[k]
        if is_straight(a, n_pairs, cons, site):
            continue
        k1 = (k + 1) % n
        a0 = ang[k]
        a1 = ang[k1] + (TWO_PI if k1 == 0 else 0.0)
        width = a1 - a0
        mid = 0.5 * (a0 + a1)
        if width <= 1e-12:
            continue
        p_prev, p_next = a0 - width, a1 + width
        t_prev = exit_distance(a, n_pairs, cons, site, px, py, from_site, math.cos(p_prev),
                               math.sin(p_prev), t_cap)
        t_next = exit_distance(a, n_pairs, cons, site, px, py, from_site, math.cos(p_next),
                               math.sin(p_next), t_cap)
        if t_prev >= t_cap or t_next >= t_cap:
            out.append(mid)
            continue
        ok, qx, qy, _ = apex(t_prev * math.cos(p_prev), t_prev * math.sin(p_prev),
                             rho[k] * math.cos(a0), rho[k] * math.sin(a0),
                             rho[k1] * math.cos(a1), rho[k1] * math.sin(a1),
                             t_next * math.cos(p_next), t_next * math.sin(p_next))
        if not ok:
            out.append(mid)
            continue
        qx += px
        qy += py
        before, after = seg[k - 1], seg[k1]
        for q in range(cons.shape[0]):
            # The constraints meeting A at the segment's end vertices cross A there; the test
            # would fail for them whenever they cross at a shallow angle, so they are left out
            # (a third crossing within one segment would need nearly coincident curves).
            if q == a or q == before or q == after:
                continue
            if q >= n_pairs:
                ok = cons[q, 0] * qx + cons[q, 1] * qy - cons[q, 2] <= tol_g
            else:
                same = (cons[q, 0] == cons[a, 0] and cons[q, 1] == cons[a, 1]
                        and cons[q, 2] == cons[a, 2] and cons[q, 3] == cons[a, 3])
                ok = same or pair_value(qx, qy, site[0], site[1], site[2], site[3], cons[q, 0],
                                        cons[q, 1], cons[q, 2], cons[q, 3]) <= tol_g
            if not ok:
                out.append(mid)
                break
    return np.array(out, dtype=np.float64)


@njit(cache=True)
def _gk_segment(s: float, e: float, k: int, cons: FloatMatrix, n_pairs: int, site: FloatVector,
                px: float, py: float, from_site: bool, t_cap: float, ox: float,
                oy: float) -> tuple[float, float, float, float, float]:
    """Gauss-Kronrod (7, 15) polar moments of the cell between angles s and e, on constraint k.

    Returns (area, area_error, m1x, m1y, second). The error estimate is QUADPACK's for QK15:
    |K15 - G7| scaled by (200 |K15 - G7| / resasc)^1.5, resasc measuring the integrand's
    variation, which tracks the K15 error of smooth integrands.
    """
    half = 0.5 * (e - s)
    mid = 0.5 * (e + s)
    o2 = ox * ox + oy * oy
    f = np.empty(15)
    ak = ag = mx = my = sec = 0.0
    for j in range(15):
        x = mid + half * NODES[j]
        ux, uy = math.cos(x), math.sin(x)
        rho = exit_distance(k, n_pairs, cons, site, px, py, from_site, ux, uy, t_cap)
        r2 = rho * rho
        r3 = r2 * rho / 3.0
        f_area = 0.5 * r2
        f[j] = f_area
        wk = WEIGHTS_K[j]
        ak += wk * f_area
        ag += WEIGHTS_G[j] * f_area
        mx += wk * r3 * ux
        my += wk * r3 * uy
        sec += wk * (o2 * f_area + 2.0 * (ux * ox + uy * oy) * r3 + 0.25 * r2 * r2)
    mean = 0.5 * ak
    resasc = 0.0
    for j in range(15):
        resasc += WEIGHTS_K[j] * abs(f[j] - mean)
    err = abs(ak - ag)
    if resasc > 0.0 and err > 0.0:
        err = resasc * min(1.0, (200.0 * err / resasc) ** 1.5)
    err = max(err, 50.0 * 2.2e-16 * abs(ak))
    return half * ak, abs(half) * err, half * mx, half * my, half * sec


@njit(cache=True)
def _triangle(x1: float, y1: float, x2: float, y2: float, ox: float,
              oy: float) -> tuple[float, float, float, float]:
    """Area, first moment about the pole and second moment about p_i of the triangle
    (pole, pole + P1, pole + P2), P relative to the pole; ``o`` = pole - p_i. Signed (CCW > 0)."""
    area = 0.5 * (x1 * y2 - x2 * y1)
    gx, gy = (x1 + x2) / 3.0, (y1 + y2) / 3.0
    # Second moment about the centroid: area * (sum of squared corner distances) / 12.
    s2 = (gx * gx + gy * gy) + (x1 - gx) ** 2 + (y1 - gy) ** 2 + (x2 - gx) ** 2 + (y2 - gy) ** 2
    cx, cy = gx + ox, gy + oy
    return area, area * gx, area * gy, area * (s2 / 12.0 + cx * cx + cy * cy)


@njit(cache=True)
def _integrate(ang: FloatVector, rho: FloatVector, seg: IntVector, cons: FloatMatrix,
               n_pairs: int, site: FloatVector, px: float, py: float, from_site: bool,
               t_cap: float, rtol: float) -> tuple[float, float, float, float, float]:
    """Polar moments of the cell, segment by segment between consecutive boundary points.

    Straight segments are exact triangles; curved ones use Gauss-Kronrod, halved until the
    error estimate meets ``rtol`` times the area (shared in proportion to angle).
    Returns (area, m1x, m1y, second, err).
    """
    ox, oy = px - site[0], py - site[1]
    n = len(ang)
    # Pieces: straight segments one by one (exact triangles); consecutive curved segments on
    # the same constraint merged up to PIECE_MAX rad, so that quadrature nodes are not wasted.
    res = np.empty((n, 5))
    p_s = np.empty(n)
    p_e = np.empty(n)
    p_k = np.empty(n, dtype=np.int64)
    n_p = 0
    total = 0.0
    k = 0
    while k < n:
        a = seg[k]
        k1 = (k + 1) % n
        a0 = ang[k]
        a1 = ang[k1] + (TWO_PI if k1 == 0 else 0.0)
        if is_straight(a, n_pairs, cons, site):
            x1, y1 = rho[k] * math.cos(a0), rho[k] * math.sin(a0)
            x2, y2 = rho[k1] * math.cos(a1), rho[k1] * math.sin(a1)
            ar, m_x, m_y, se = _triangle(x1, y1, x2, y2, ox, oy)
            res[n_p, 0], res[n_p, 1], res[n_p, 2], res[n_p, 3], res[n_p, 4] = ar, -1.0, m_x, \
                m_y, se
            k += 1
        else:
            while k + 1 < n and seg[k + 1] == a:
                k2 = (k + 2) % n
                nxt = ang[k2] + (TWO_PI if k2 == 0 else 0.0)
                if nxt - a0 > PIECE_MAX:
                    break
                k += 1
                a1 = nxt
            k += 1
            ar, er, m_x, m_y, se = _gk_segment(a0, a1, a, cons, n_pairs, site, px, py,
                                               from_site, t_cap, ox, oy)
            res[n_p, 0], res[n_p, 1], res[n_p, 2], res[n_p, 3], res[n_p, 4] = ar, er, m_x, m_y, se
        p_s[n_p], p_e[n_p], p_k[n_p] = a0, a1, a
        n_p += 1
        total += ar
    budget = rtol * max(total, 1e-300) / TWO_PI
    area = mx = my = sec = err = 0.0
    stack_s = [0.0]
    stack_e = [0.0]
    stack_k = [0]
    stack_s.pop()
    stack_e.pop()
    stack_k.pop()
    for k in range(n_p):
        d = res[k, 1]
        if d <= budget * (p_e[k] - p_s[k]):
            area += res[k, 0]
            mx += res[k, 2]
            my += res[k, 3]
            sec += res[k, 4]
            err += max(d, 0.0)
        else:
            stack_s.append(p_s[k])
            stack_e.append(p_e[k])
            stack_k.append(p_k[k])
    pieces = 0
    while len(stack_s) > 0:
        s0, e0, a = stack_s.pop(), stack_e.pop(), stack_k.pop()
        pieces += 1
        m0 = 0.5 * (s0 + e0)
        for half in range(2):
            s = s0 if half == 0 else m0
            e = m0 if half == 0 else e0
            ar, d, m_x, m_y, se = _gk_segment(s, e, a, cons, n_pairs, site, px, py, from_site,
                                              t_cap, ox, oy)
            # Pieces narrower than MIN_PIECE or beyond MAX_PIECES are accepted as they are; their
            # estimates still add up in ``err``.
            if d <= budget * (e - s) or e - s <= MIN_PIECE or pieces > MAX_PIECES:
                area += ar
                mx += m_x
                my += m_y
                sec += se
                err += d
            else:
                stack_s.append(s)
                stack_e.append(e)
                stack_k.append(a)
    return area, mx, my, sec, err


@njit(cache=True)
def trace(cons: FloatMatrix, n_pairs: int, site: FloatVector, px: float, py: float,
          from_site: bool, phi: FloatVector, t: FloatMatrix, t_cap: float, tol: float, rtol: float,
          offset: float) -> tuple[FloatVector, FloatVector, IntVector, float, float, float, float,
                                  float]:
    """Arcs and polar moments of the cell from the first rays (see module docstring).

    Rays are added wherever a vertex or a segment is not certified, until none is left.
    Returns (starts, ends, which, area, m1x, m1y, second, err); m1 is the first moment about
    the pole (m^3), second the integral of |q - p_i|^2 (m^4), err the quadrature estimate (m^2).
    """
    tol_g = tol * (t_cap + 1.0)
    for _ in range(400):
        starts, ends, which, act, sw, rv, cut = _arcs(cons, n_pairs, site, px, py, from_site,
                                                      phi, t, t_cap, tol)
        if len(cut) == 0:
            bk = np.empty(len(sw), dtype=np.int64)
            for s in range(len(sw)):
                bk[s] = act[(sw[s] + 1) % len(phi)]
            ang, rho, seg = _merge(phi, t, act, sw, ends, rv, bk)
            cut = _uncertified(ang, rho, seg, cons, n_pairs, site, px, py, from_site, t_cap,
                               tol_g)
            if len(cut) == 0:
                area, mx, my, sec, err = _integrate(ang, rho, seg, cons, n_pairs, site, px, py,
                                                    from_site, t_cap, rtol)
                return starts, ends, which, area, mx, my, sec, err
        phi, t = _insert(phi, t, cut, sample_rays(cons, n_pairs, site, px, py, from_site, cut,
                                                   t_cap), offset)
    raise RuntimeError("cell boundary did not settle")


@njit(cache=True)
def assemble(i: int, chosen: NDArray[np.bool_], others: IntVector, p: FloatMatrix, r: FloatVector,
             w: FloatVector, edges: FloatMatrix) -> tuple[FloatMatrix, IntVector, int]:
    """Constraint rows (see ``constraints``) of the chosen neighbours plus the workspace edges."""
    n_pairs = 0
    for q in range(len(chosen)):
        if chosen[q]:
            n_pairs += 1
    cons = np.empty((n_pairs + edges.shape[0], 4))
    js = np.empty(n_pairs, dtype=np.int64)
    row = 0
    for q in range(len(chosen)):
        if chosen[q]:
            j = others[q]
            js[row] = j
            cons[row, 0], cons[row, 1], cons[row, 2], cons[row, 3] = p[j, 0], p[j, 1], r[j], w[j]
            row += 1
    cons[n_pairs:, :] = edges
    return cons, js, n_pairs


@njit(cache=True)
def build(i: int, p: FloatMatrix, r: FloatVector, w: FloatVector, edges: FloatMatrix,
          ws_vertices: FloatMatrix, scale: float, n_rays: int, n_nearest: int, offset: float,
          rtol: float, hint: IntVector) -> Trace:
    """Trace cell i of the configuration (positions p, radii r, weights w; workspace ``edges``).

    Neighbours are pruned: the nearest ``n_nearest`` first (or the indices in ``hint`` when it is
    not empty). Any other j is added, and the cell traced again, unless its region provably
    contains the cell traced so far: it contains the disk of radius ``reach`` (a rigorous bound
    of the cell's extent) around p_i, or the circumscribed hull of the cell
    (``reach_and_hull``). Input numbers are checked first (``check_config``). Returns the
    ``Trace`` of the cell.
    """
    n = p.shape[0]
    e0 = np.empty(0)
    i0 = np.empty(0, dtype=np.int64)
    status = check_config(p, r, w)
    if status != OK:
        return Trace(status, i0, np.empty((0, 4)), 0, np.zeros(4), np.zeros(2), False, e0, e0,
                     i0, 0.0, np.full(2, np.nan), 0.0, 0.0, i0)
    site = np.array([p[i, 0], p[i, 1], r[i], w[i]])
    others = np.empty(n - 1, dtype=np.int64)
    dist = np.empty(n - 1)
    q = 0
    for j in range(n):
        if j != i:
            others[q] = j
            dist[q] = math.hypot(p[j, 0] - p[i, 0], p[j, 1] - p[i, 1])
            q += 1
    chosen = np.zeros(n - 1, dtype=np.bool_)
    if len(hint) > 0:
        # Start from the given neighbours (e.g. the cell's neighbours one control step ago);
        # the reach test below adds whatever else might touch the cell.
        for j in hint:
            if 0 <= j < n and j != i:
                chosen[j if j < i else j - 1] = True
        if not chosen.any():
            chosen[np.argmin(dist)] = True
    elif n - 1 > n_nearest:
        order = np.argsort(dist - r[others])
        chosen[order[:n_nearest]] = True
    else:
        chosen[:] = True
    t_cap = 4.0 * scale
    tol = 1e-9 * scale
    phi = offset + np.arange(n_rays, dtype=np.float64) * (TWO_PI / n_rays)
    t = np.empty((0, n_rays))
    js = i0
    n_pairs = 0
    px = py = 0.0
    from_site = False
    while True:
        prev_t, prev_js, prev_pairs = t, js, n_pairs
        cons, js, n_pairs = assemble(i, chosen, others, p, r, w, edges)
        if prev_t.shape[0] > 0 and _strictly_inside(px, py, cons, n_pairs, site, scale):
            # The pole still lies inside the larger set of constraints: keep the exits already
            # known and compute only the rows of the added neighbours (js stay sorted).
            t = np.empty((cons.shape[0], n_rays))
            q = 0
            for row in range(n_pairs):
                while q < len(prev_js) and prev_js[q] < js[row]:
                    q += 1
                if q < len(prev_js) and prev_js[q] == js[row]:
                    t[row] = prev_t[q]
                else:
                    for m in range(n_rays):
                        t[row, m] = exit_distance(row, n_pairs, cons, site, px, py, from_site,
                                                  math.cos(phi[m]), math.sin(phi[m]), t_cap)
            t[n_pairs:] = prev_t[prev_pairs:]
        else:
            found, px, py, from_site = choose_pole(cons, n_pairs, site, scale, offset,
                                                   ws_vertices)
            if not found:
                return Trace(EMPTY, js, cons, n_pairs, site, np.zeros(2), from_site, e0, e0, i0,
                             0.0, np.full(2, np.nan), 0.0, 0.0, i0)
            t = sample_rays(cons, n_pairs, site, px, py, from_site, phi, t_cap)
        if chosen.all():
            break
        rho = np.empty(n_rays)
        for m in range(n_rays):
            rho[m] = t[:, m].min()
        bound, hull = reach_and_hull(phi, rho, px, py)
        reach = math.hypot(px - p[i, 0], py - p[i, 1]) + bound
        added = False
        for qq in range(n - 1):
            if not chosen[qq]:
                j = others[qq]
                lhs = (reach + r[i]) ** 2 - w[i] + w[j]
                gap = max(dist[qq] - reach - r[j], 0.0)
                if lhs > gap * gap and not _contains_all(hull, site, p[j, 0], p[j, 1], r[j],
                                                           w[j]):
                    chosen[qq] = True
                    added = True
        if not added:
            break
    starts, ends, which, area, mx, my, sec, err = trace(cons, n_pairs, site, px, py, from_site,
                                                        phi, t, t_cap, tol, rtol, offset)
    if not area > 0.0:
        return Trace(EMPTY, js, cons, n_pairs, site, np.zeros(2), from_site, e0, e0, i0, 0.0,
                     np.full(2, np.nan), 0.0, 0.0, i0)
    bounding = np.zeros(len(js), dtype=np.bool_)
    for a in range(len(which)):
        if which[a] < n_pairs:
            bounding[which[a]] = True
    neighbors = np.sort(js[bounding])
    return Trace(OK, js, cons, n_pairs, site, np.array([px, py]), from_site, starts, ends, which,
                 area, np.array([px + mx / area, py + my / area]), sec, err, neighbors)


@njit(cache=True, export=True)
def radii_on(cons: FloatMatrix, n_pairs: int, site: FloatVector, px: float, py: float,
             from_site: bool, t_cap: float, phi: FloatVector, which: IntVector) -> FloatVector:
    """rho (m) at the angles ``phi``, each on the arc of constraint ``which`` (same length)."""
    out = np.empty(len(phi))
    for m in range(len(phi)):
        out[m] = exit_distance(which[m], n_pairs, cons, site, px, py, from_site,
                               math.cos(phi[m]), math.sin(phi[m]), t_cap)
    return out


@njit(cache=True)
def _apex_height(a: int, phi0: float, phi1: float, r0: float, r1: float, cons: FloatMatrix,
                 n_pairs: int, site: FloatVector, px: float, py: float, from_site: bool,
                 t_cap: float) -> float:
    """Height over the chord of the triangle that holds constraint a's boundary between the
    points at phi0, phi1 (distances r0, r1 from the pole); inf when it cannot be bounded."""
    w = phi1 - phi0
    pa, pb = phi0 - w, phi1 + w
    ta = exit_distance(a, n_pairs, cons, site, px, py, from_site, math.cos(pa), math.sin(pa),
                       t_cap)
    tb = exit_distance(a, n_pairs, cons, site, px, py, from_site, math.cos(pb), math.sin(pb),
                       t_cap)
    if ta >= t_cap or tb >= t_cap:
        return _INF
    ok, _, _, height = apex(ta * math.cos(pa), ta * math.sin(pa), r0 * math.cos(phi0),
                            r0 * math.sin(phi0), r1 * math.cos(phi1), r1 * math.sin(phi1),
                            tb * math.cos(pb), tb * math.sin(pb))
    return height if ok else _INF


@njit(cache=True, export=True)
def polygon_points(cons: FloatMatrix, n_pairs: int, site: FloatVector, px: float, py: float,
                   from_site: bool, t_cap: float, starts: FloatVector, ends: FloatVector,
                   which: IntVector, tol: float) -> FloatMatrix:
    """Points (m, CCW) on the exact boundary whose polygon is within ``tol`` of the cell.

    Each curved arc is bisected until the apex-triangle height of every chord, a rigorous bound
    of the distance between the chord and the convex boundary it spans, is at most ``tol``;
    straight arcs need only their end vertices.
    """
    xs = [0.0]
    ys = [0.0]
    xs.pop()
    ys.pop()
    for arc in range(len(which)):
        a = which[arc]
        s0, e0 = starts[arc], ends[arc]
        r_s = exit_distance(a, n_pairs, cons, site, px, py, from_site, math.cos(s0),
                            math.sin(s0), t_cap)
        xs.append(px + r_s * math.cos(s0))
        ys.append(py + r_s * math.sin(s0))
        if is_straight(a, n_pairs, cons, site):
            continue
        # Initial pieces of at most POLYGON_PIECE, then depth-first bisection in angle order.
        n0 = max(2, int(math.ceil((e0 - s0) / POLYGON_PIECE)))
        st_a = [0.0]
        st_b = [0.0]
        st_ra = [0.0]
        st_rb = [0.0]
        for lst in (st_a, st_b, st_ra, st_rb):
            lst.pop()
        h = (e0 - s0) / n0
        for q in range(n0 - 1, -1, -1):
            pa, pb = s0 + q * h, s0 + (q + 1) * h
            st_a.append(pa)
            st_b.append(pb)
            st_ra.append(exit_distance(a, n_pairs, cons, site, px, py, from_site, math.cos(pa),
                                       math.sin(pa), t_cap))
            st_rb.append(exit_distance(a, n_pairs, cons, site, px, py, from_site, math.cos(pb),
                                       math.sin(pb), t_cap))
        while len(st_a) > 0:
            pa, pb, ra, rb = st_a.pop(), st_b.pop(), st_ra.pop(), st_rb.pop()
            if pb - pa > 1e-9 and len(xs) < MAX_POLYGON_POINTS and _apex_height(
                    a, pa, pb, ra, rb, cons, n_pairs, site, px, py, from_site, t_cap) > tol:
                pm = 0.5 * (pa + pb)
                rm = exit_distance(a, n_pairs, cons, site, px, py, from_site, math.cos(pm),
                                   math.sin(pm), t_cap)
                st_a.append(pm)
                st_b.append(pb)
                st_ra.append(rm)
                st_rb.append(rb)
                st_a.append(pa)
                st_b.append(pm)
                st_ra.append(ra)
                st_rb.append(rm)
            elif pb < e0 - 1e-15:
                xs.append(px + rb * math.cos(pb))
                ys.append(py + rb * math.sin(pb))
    out = np.empty((len(xs), 2))
    for k in range(len(xs)):
        out[k, 0] = xs[k]
        out[k, 1] = ys[k]
    return out


@njit(cache=True)
def pack(res: Trace) -> PackedCell:
    """A ``Trace`` as two flat arrays, which cost less to hand to Python than its nine arrays
    (``cell.unpack`` reads them back as views).

    floats: area, second, err, pole (2), centroid (2), site (4), starts (A), ends (A), cons (4K);
    ints: status, n_pairs, from_site, K, A, len(js), len(neighbors), js, which, neighbors.
    """
    (status, js, cons, n_pairs, site, pole, from_site, starts, ends, which, area, centroid, sec,
     err, neighbors) = res  # in the order of the Trace fields
    n_k, n_a, n_j, n_n = cons.shape[0], len(starts), len(js), len(neighbors)
    fl = np.empty(11 + 2 * n_a + 4 * n_k)
    fl[0], fl[1], fl[2] = area, sec, err
    fl[3:5] = pole
    fl[5:7] = centroid
    fl[7:11] = site
    fl[11:11 + n_a] = starts
    fl[11 + n_a:11 + 2 * n_a] = ends
    fl[11 + 2 * n_a:] = cons.ravel()
    it = np.empty(7 + n_j + len(which) + n_n, dtype=np.int64)
    it[0], it[1], it[2], it[3], it[4], it[5], it[6] = status, n_pairs, from_site, n_k, n_a, n_j, n_n
    it[7:7 + n_j] = js
    it[7 + n_j:7 + n_j + len(which)] = which
    it[7 + n_j + len(which):] = neighbors
    return fl, it


@njit(cache=True, export=True)
def build_packed(i: int, p: FloatMatrix, r: FloatVector, w: FloatVector, edges: FloatMatrix,
                 ws_vertices: FloatMatrix, scale: float, n_rays: int, n_nearest: int,
                 offset: float, rtol: float, hint: IntVector) -> PackedCell:
    """``build`` with its result ``pack``-ed."""
    return pack(build(i, p, r, w, edges, ws_vertices, scale, n_rays, n_nearest, offset, rtol,
                      hint))
