"""Compiled tracing of a cell boundary: pole, pruning, arcs, vertices and polar moments.

A non-empty cell is convex, so seen from a pole c inside it the boundary is the radial function
rho(phi) = min_k T_k(phi), T_k the exit distance of the ray c + t u(phi) from constraint k
(``constraints.exit_distance``). The boundary is a cyclic list of arcs, each on one constraint,
between vertices where the minimising constraint changes. ``build`` finds them: rays around the
pole, neighbour pruning with a rigorous reach bound, vertices by Illinois regula falsi between
rays, a check that no third constraint cuts a vertex or the inside of an arc, and Gauss-Kronrod
(7, 15) integration of the polar moments, subdivided until the error estimate meets the tolerance.
See docs/geometry.md.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .constraints import exit_distance, pair_value, site_interval
from .quadrature import NODES, WEIGHTS_G, WEIGHTS_K

TWO_PI = 2.0 * math.pi
_INF = math.inf

# Outcome codes of ``build``.
EMPTY = 0
OK = 1


@njit(cache=True)
def choose_pole(cons, n_pairs, site, scale, offset):
    """A point strictly inside the cell: p_i if it is, else a chord midpoint.

    Returns (found, x, y, from_site). Rays from p_i are cut by every constraint in closed form
    (``site_interval``); 64 then 1024 rays are tried. A cell that none of them meets (seen from
    p_i under less than 2 pi / 1024 rad) is reported empty.
    """
    x0, y0 = site[0], site[1]
    inside = True
    for k in range(n_pairs):
        if pair_value(x0, y0, x0, y0, site[2], site[3], cons[k, 0], cons[k, 1], cons[k, 2],
                      cons[k, 3]) >= -1e-9 * scale * scale:
            inside = False
            break
    if inside:
        for e in range(n_pairs, cons.shape[0]):
            if cons[e, 0] * x0 + cons[e, 1] * y0 - cons[e, 2] >= -1e-9 * scale:
                inside = False
                break
    if inside:
        return True, x0, y0, True
    for n_rays in (64, 1024):
        best, best_t, best_ux, best_uy = -_INF, 0.0, 0.0, 0.0
        for m in range(n_rays):
            phi = offset + m * TWO_PI / n_rays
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
            return True, x0 + best_t * best_ux, y0 + best_t * best_uy, False
    return False, 0.0, 0.0, False


@njit(cache=True)
def reach_bound(phi, rho):
    """Upper bound (m) of the distance from the pole to any point of a convex region.

    ``rho`` are exact boundary distances along the increasing angles ``phi``. The boundary
    between consecutive rays lies in the triangle on their chord whose other sides extend the
    neighbouring chords (convexity); the bound is the farthest triangle corner. inf when a
    triangle does not close.
    """
    m = len(phi)
    xs = rho * np.cos(phi)
    ys = rho * np.sin(phi)
    best = 0.0
    for k in range(m):
        k0, k1, k2, k3 = (k - 1) % m, k, (k + 1) % m, (k + 2) % m
        px, py = xs[k1] - xs[k0], ys[k1] - ys[k0]  # previous chord
        cx, cy = xs[k2] - xs[k1], ys[k2] - ys[k1]  # this chord
        nx, ny = xs[k3] - xs[k2], ys[k3] - ys[k2]  # next chord
        ta = max(math.atan2(px * cy - py * cx, px * cx + py * cy), 0.0)
        tb = max(math.atan2(cx * ny - cy * nx, cx * nx + cy * ny), 0.0)
        best = max(best, math.hypot(xs[k1], ys[k1]))
        if ta + tb >= math.pi - 1e-9:
            return _INF
        if ta > 0.0 and tb > 0.0:
            length = math.hypot(cx, cy)
            side = length * math.sin(tb) / math.sin(ta + tb)
            plen = math.hypot(px, py)
            if plen > 0.0:
                ax = xs[k1] + side * px / plen
                ay = ys[k1] + side * py / plen
                best = max(best, math.hypot(ax, ay))
    return best


@njit(cache=True)
def _column(cons, n_pairs, site, px, py, from_site, phi, t_cap):
    col = np.empty(cons.shape[0])
    ux, uy = math.cos(phi), math.sin(phi)
    for k in range(cons.shape[0]):
        col[k] = exit_distance(k, n_pairs, cons, site, px, py, from_site, ux, uy, t_cap)
    return col


@njit(cache=True)
def sample_rays(cons, n_pairs, site, px, py, from_site, phi, t_cap):
    """Exit distances (K, M) of every constraint along the rays at angles ``phi``."""
    t = np.empty((cons.shape[0], len(phi)))
    for m in range(len(phi)):
        t[:, m] = _column(cons, n_pairs, site, px, py, from_site, phi[m], t_cap)
    return t


@njit(cache=True)
def vertex_angle(a, b, lo, f_lo, hi, f_hi, cons, n_pairs, site, px, py, from_site, t_cap):
    """Angle in [lo, hi] where constraint a stops and b starts bounding the cell (rad).

    Illinois regula falsi on 1/T_b - 1/T_a (<= 0 at lo, >= 0 at hi): the reciprocal exit
    distance is smooth and bounded (a sinusoid for a straight edge), so it converges fast even
    where T itself is huge. Runs to full double precision.
    """
    side = 0
    x = lo
    x_prev = _INF
    for _ in range(100):
        if f_hi != f_lo:
            x = lo - f_lo * (hi - lo) / (f_hi - f_lo)
        if not (x >= lo and x <= hi):
            x = 0.5 * (lo + hi)
        if abs(x - x_prev) <= 4e-16 * (1.0 + abs(x)):
            break
        x_prev = x
        ux, uy = math.cos(x), math.sin(x)
        h = 1.0 / exit_distance(b, n_pairs, cons, site, px, py, from_site, ux, uy, t_cap) \
            - 1.0 / exit_distance(a, n_pairs, cons, site, px, py, from_site, ux, uy, t_cap)
        if h == 0.0:
            break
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
    return x


@njit(cache=True)
def _insert(phi, t, new_phi, new_t, offset):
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
def _arcs(cons, n_pairs, site, px, py, from_site, phi, t, t_cap, tol):
    """Arcs between the vertices found between consecutive rays.

    Returns (starts, ends, which, cut_phi): ``cut_phi`` lists vertex estimates where a third
    constraint cuts in; those rays must join the sample set before the arcs are final.
    """
    m = len(phi)
    act = np.empty(m, dtype=np.int64)
    for k in range(m):
        act[k] = np.argmin(t[:, k])
    sw = []
    for k in range(m):
        if act[k] != act[(k + 1) % m]:
            sw.append(k)
    cut = []
    if len(sw) == 0:
        starts = np.array([phi[0]])
        ends = np.array([phi[0] + TWO_PI])
        which = np.array([act[0]])
        return starts, ends, which, np.array(cut, dtype=np.float64)
    n_sw = len(sw)
    ends = np.empty(n_sw)
    which = np.empty(n_sw, dtype=np.int64)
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
    starts = np.empty(n_sw)
    starts[1:] = ends[:-1]
    starts[0] = ends[-1] - TWO_PI
    return starts, ends, which, np.array(cut, dtype=np.float64)


@njit(cache=True)
def _gk_arc(s, e, k, cons, n_pairs, site, px, py, from_site, t_cap, tol, ox, oy):
    """Gauss-Kronrod (7, 15) polar moments of one arc, or a cut angle if another constraint
    bounds the cell at a node. Returns (cut, area, area_error, m1x, m1y, second).

    The error estimate is QUADPACK's for QK15: |K15 - G7| scaled by (200 |K15 - G7| / resasc)^1.5
    (resasc measures the integrand's variation), which tracks the K15 error of smooth integrands.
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
        lim = rho - tol
        for q in range(cons.shape[0]):
            if q != k:
                if exit_distance(q, n_pairs, cons, site, px, py, from_site, ux, uy, t_cap) < lim:
                    return x, 0.0, 0.0, 0.0, 0.0, 0.0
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
    return _INF, half * ak, abs(half) * err, half * mx, half * my, half * sec


@njit(cache=True)
def _integrate(starts, ends, which, cons, n_pairs, site, px, py, from_site, t_cap, tol, rtol):
    """Polar moments over the arcs, halving arcs until the error estimate meets the tolerance.

    The tolerance is ``rtol`` times the area, shared among arcs in proportion to their angle.
    Returns (cut, area, m1x, m1y, second, err); ``cut`` is finite when a node showed a constraint
    cutting an arc between the first rays (that ray must join the samples first).
    """
    ox, oy = px - site[0], py - site[1]
    n = len(starts)
    res = np.empty((n, 5))
    total = 0.0
    for idx in range(n):
        cut, a_k, a_e, m_x, m_y, se = _gk_arc(starts[idx], ends[idx], which[idx], cons, n_pairs,
                                              site, px, py, from_site, t_cap, tol, ox, oy)
        if cut < _INF:
            return cut, 0.0, 0.0, 0.0, 0.0, 0.0
        res[idx, 0], res[idx, 1], res[idx, 2], res[idx, 3], res[idx, 4] = a_k, a_e, m_x, m_y, se
        total += a_k
    budget = rtol * max(total, 1e-300) / TWO_PI
    area = mx = my = sec = err = 0.0
    stack_s = [0.0]
    stack_e = [0.0]
    stack_k = [0]
    stack_s.pop()
    stack_e.pop()
    stack_k.pop()
    for idx in range(n):
        d = res[idx, 1]
        if d <= budget * (ends[idx] - starts[idx]):
            area += res[idx, 0]
            mx += res[idx, 2]
            my += res[idx, 3]
            sec += res[idx, 4]
            err += d
        else:
            stack_s.append(starts[idx])
            stack_e.append(ends[idx])
            stack_k.append(which[idx])
    while len(stack_s) > 0:
        s0, e0, k = stack_s.pop(), stack_e.pop(), stack_k.pop()
        m0 = 0.5 * (s0 + e0)
        for half in range(2):
            s = s0 if half == 0 else m0
            e = m0 if half == 0 else e0
            cut, a_k, d, m_x, m_y, se = _gk_arc(s, e, k, cons, n_pairs, site, px, py,
                                                from_site, t_cap, tol, ox, oy)
            if cut < _INF:
                return cut, 0.0, 0.0, 0.0, 0.0, 0.0
            if d <= budget * (e - s) or e - s <= 1e-12:
                area += a_k
                mx += m_x
                my += m_y
                sec += se
                err += d
            else:
                stack_s.append(s)
                stack_e.append(e)
                stack_k.append(k)
    return _INF, area, mx, my, sec, err


@njit(cache=True)
def trace(cons, n_pairs, site, px, py, from_site, phi, t, t_cap, tol, rtol, offset):
    """Arcs and polar moments of the cell from the first rays (see module docstring).

    Returns (starts, ends, which, area, m1x, m1y, second, err); m1 is the first moment about
    the pole (m^3), second the integral of |q - p_i|^2 (m^4), err the quadrature estimate (m^2).
    """
    for _ in range(200):
        starts, ends, which, cut = _arcs(cons, n_pairs, site, px, py, from_site, phi, t, t_cap,
                                         tol)
        if len(cut) == 0:
            c, area, mx, my, sec, err = _integrate(starts, ends, which, cons, n_pairs, site, px,
                                                   py, from_site, t_cap, tol, rtol)
            if c == _INF:
                return starts, ends, which, area, mx, my, sec, err
            cut = np.array([c])
        cols = np.empty((cons.shape[0], len(cut)))
        for q in range(len(cut)):
            cols[:, q] = _column(cons, n_pairs, site, px, py, from_site, cut[q], t_cap)
        phi, t = _insert(phi, t, cut, cols, offset)
    raise RuntimeError("cell boundary did not settle")


@njit(cache=True)
def assemble(i, chosen, others, p, r, w, edges):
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
def build(i, p, r, w, edges, scale, n_rays, n_nearest, offset, rtol):
    """Trace cell i of the configuration (positions p, radii r, weights w; workspace ``edges``).

    Neighbours are pruned: the nearest ``n_nearest`` first; any other j whose region might not
    contain the disk of radius ``reach`` (a rigorous bound of the cell's extent) around p_i is
    added and the cell traced again. Returns (status, js, cons, n_pairs, pole_x, pole_y,
    from_site, starts, ends, which, area, m1x, m1y, second, err).
    """
    n = p.shape[0]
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
    if n - 1 > n_nearest:
        order = np.argsort(dist - r[others])
        chosen[order[:n_nearest]] = True
    else:
        chosen[:] = True
    t_cap = 4.0 * scale
    tol = 1e-9 * scale
    phi = offset + np.arange(n_rays) * (TWO_PI / n_rays)
    while True:
        cons, js, n_pairs = assemble(i, chosen, others, p, r, w, edges)
        found, px, py, from_site = choose_pole(cons, n_pairs, site, scale, offset)
        if not found:
            e0 = np.empty(0)
            return (EMPTY, js, cons, n_pairs, px, py, from_site, e0, e0,
                    np.empty(0, dtype=np.int64), 0.0, 0.0, 0.0, 0.0, 0.0)
        t = sample_rays(cons, n_pairs, site, px, py, from_site, phi, t_cap)
        if chosen.all():
            break
        rho = np.empty(n_rays)
        for m in range(n_rays):
            rho[m] = t[:, m].min()
        reach = math.hypot(px - p[i, 0], py - p[i, 1]) + reach_bound(phi, rho)
        added = False
        for qq in range(n - 1):
            if not chosen[qq]:
                j = others[qq]
                lhs = (reach + r[i]) ** 2 - w[i] + w[j]
                gap = max(dist[qq] - reach - r[j], 0.0)
                if lhs > gap * gap:
                    chosen[qq] = True
                    added = True
        if not added:
            break
    starts, ends, which, area, mx, my, sec, err = trace(cons, n_pairs, site, px, py, from_site,
                                                        phi, t, t_cap, tol, rtol, offset)
    return (OK, js, cons, n_pairs, px, py, from_site, starts, ends, which, area, mx, my, sec,
            err)


@njit(cache=True)
def radii_on(cons, n_pairs, site, px, py, from_site, t_cap, phi, which):
    """rho (m) at the angles ``phi``, each on the arc of constraint ``which`` (same length)."""
    out = np.empty(len(phi))
    for m in range(len(phi)):
        out[m] = exit_distance(which[m], n_pairs, cons, site, px, py, from_site,
                               math.cos(phi[m]), math.sin(phi[m]), t_cap)
    return out


@njit(cache=True)
def refined_vertices(cons, n_pairs, site, px, py, from_site, t_cap, starts, ends, which):
    """Vertex angles (rad) recomputed to full precision from the arcs' end angles."""
    n = len(which)
    out = ends.copy()
    if n < 2:
        return out
    for s in range(n):
        a = which[s]
        s2 = (s + 1) % n
        b = which[s2]
        lo = ends[s] - 0.5 * (ends[s] - starts[s])
        nxt_s = starts[s2] + (TWO_PI if s2 == 0 else 0.0)
        nxt_e = ends[s2] + (TWO_PI if s2 == 0 else 0.0)
        hi = ends[s] + 0.5 * (nxt_e - nxt_s)
        ul, vl = math.cos(lo), math.sin(lo)
        uh, vh = math.cos(hi), math.sin(hi)
        f_lo = 1.0 / exit_distance(b, n_pairs, cons, site, px, py, from_site, ul, vl, t_cap) \
            - 1.0 / exit_distance(a, n_pairs, cons, site, px, py, from_site, ul, vl, t_cap)
        f_hi = 1.0 / exit_distance(b, n_pairs, cons, site, px, py, from_site, uh, vh, t_cap) \
            - 1.0 / exit_distance(a, n_pairs, cons, site, px, py, from_site, uh, vh, t_cap)
        if f_lo <= 0.0 and f_hi >= 0.0:
            out[s] = vertex_angle(a, b, lo, f_lo, hi, f_hi, cons, n_pairs, site, px, py,
                                  from_site, t_cap)
    return out
