"""The constraints that bound a GPVD cell, and where a ray leaves each of them.

Cell i is the intersection of the workspace half-planes with the pairwise regions (paper eq. 1,
guaranteed form, see docs/geometry.md)

    R_ij = { q : g_ij(q) <= 0 },
    g_ij(q) = (|q - p_i| + r_i)^2 - w_i - max(|q - p_j| - r_j, 0)^2 + w_j.

Every sublevel set of g_ij is convex, so a ray from a point inside the cell leaves each region at
most once. For rays from the site p_i itself the exit distance has a closed form (the quadratic
of the algorithm notes); from any other pole it is found by a bracketed Newton iteration on g_ij.

Data layout shared by the compiled kernels: ``site = (x_i, y_i, r_i, w_i)``; ``cons`` is (K, 4)
with the P pairwise constraints first, rows (x_j, y_j, r_j, w_j), then the workspace edges, rows
(n_x, n_y, offset, 0) for the half-plane n . q <= offset. Lengths in m, weights in m^2.
"""

from __future__ import annotations

import math

from ..arrays import FloatArray
from ..kernels import njit

_INF = math.inf


@njit(cache=True)
def pair_value(qx: float, qy: float, xi: float, yi: float, ri: float, wi: float, xj: float, yj: float,
               rj: float, wj: float) -> float:
    """g_ij(q) of eq. 1 (guaranteed form): <= 0 where q is in the pairwise region (m^2)."""
    ax, ay, bx, by = qx - xi, qy - yi, qx - xj, qy - yj
    di = math.sqrt(ax * ax + ay * ay)
    dj = math.sqrt(bx * bx + by * by)
    out = max(dj - rj, 0.0)
    return (di + ri) ** 2 - wi - out * out + wj


@njit(cache=True)
def _site_zeros(xi: float, yi: float, ri: float, wi: float, xj: float, yj: float, rj: float, wj: float,
                ux: float, uy: float) -> tuple[float, float, float]:
    """Zeros of g_ij along the ray p_i + t u (t >= 0): up to three, NaN where absent.

    Outside disk j the zeros solve 2 r_j d_j = K - 2 s t (notes: "ray closed form"); the squared
    quadratic's roots are kept only where they satisfy it unsquared and lie outside the disk.
    Inside disk j, g_ij = (t + r_i)^2 - (w_i - w_j), whose zero is kept if it lies inside.
    """
    dx = xj - xi
    dy = yj - yi
    rj2 = rj * rj
    d2 = dx * dx + dy * dy
    kk = d2 + rj2 - ri * ri + wi - wj
    b = dx * ux + dy * uy
    s = ri + b
    tol = 1e-10 * (d2 + rj2 + ri * ri) + 1e-300
    z1 = z2 = z3 = math.nan
    # The discriminant qb^2 - 4 qa qc carries the factor r_j^2; dividing it out analytically
    # keeps r_j = 0 (the power-diagram line, a double root) exact.
    disc = kk * kk - 4.0 * kk * s * b + 4.0 * s * s * d2 + 4.0 * rj2 * (b * b - d2)
    if disc >= 0.0:
        qa = rj2 - s * s
        qb = kk * s - 2.0 * rj2 * b
        qq = -0.5 * (qb + math.copysign(rj * math.sqrt(disc), qb))
        if qa != 0.0:
            z1 = _outside_zero(qq / qa, kk, s, b, d2, rj2, tol)
        if qq != 0.0:
            z2 = _outside_zero((rj2 * d2 - 0.25 * kk * kk) / qq, kk, s, b, d2, rj2, tol)
    dw = wi - wj
    if dw - ri * ri >= 0.0:
        t = math.sqrt(dw) - ri
        if t * t - 2.0 * b * t + d2 <= rj2 + tol:
            z3 = t
    return z1, z2, z3


@njit(cache=True)
def _outside_zero(t: float, kk: float, s: float, b: float, d2: float, rj2: float, tol: float) -> float:
    """t if it solves 2 r_j d_j = K - 2 s t unsquared, outside disk j, with t >= 0; else NaN."""
    if not (t >= 0.0 and t < _INF):
        return math.nan
    if kk - 2.0 * s * t < -tol:
        return math.nan
    if t * t - 2.0 * b * t + d2 < rj2 - tol:
        return math.nan
    return t


@njit(cache=True)
def site_exit(xi: float, yi: float, ri: float, wi: float, xj: float, yj: float, rj: float, wj: float,
              ux: float, uy: float) -> float:
    """Distance (m) at which the ray p_i + t u leaves pairwise region R_ij; inf if never.

    Requires p_i inside R_ij: then g_ij <= 0 exactly on [0, T] along the ray, every zero lies in
    [0, T], and T is the largest zero.
    """
    z1, z2, z3 = _site_zeros(xi, yi, ri, wi, xj, yj, rj, wj, ux, uy)
    best = -1.0
    if z1 >= 0.0:
        best = z1
    if z2 > best:
        best = z2
    if z3 > best:
        best = z3
    return best if best >= 0.0 else _INF


@njit(cache=True)
def site_interval(xi: float, yi: float, ri: float, wi: float, xj: float, yj: float, rj: float, wj: float,
                  ux: float, uy: float) -> tuple[float, float]:
    """The segment [a, b] of the ray p_i + t u (t >= 0) inside R_ij (a > b when empty).

    Convexity makes it one segment; the closed-form zeros cut the ray into pieces and the sign
    of g_ij in the middle of each piece says which are inside.
    """
    z1, z2, z3 = _site_zeros(xi, yi, ri, wi, xj, yj, rj, wj, ux, uy)
    # Sort the (up to three) zeros, NaN meaning absent, without allocating.
    z1 = _INF if z1 != z1 else z1
    z2 = _INF if z2 != z2 else z2
    z3 = _INF if z3 != z3 else z3
    if z1 > z2:
        z1, z2 = z2, z1
    if z2 > z3:
        z2, z3 = z3, z2
    if z1 > z2:
        z1, z2 = z2, z1
    a, b = _INF, -_INF
    start = 0.0
    for m in range(4):
        end = z1 if m == 0 else (z2 if m == 1 else (z3 if m == 2 else _INF))
        if start == _INF:
            break
        probe = 0.5 * (start + end) if end < _INF else 2.0 * start + 1.0
        if pair_value(xi + probe * ux, yi + probe * uy, xi, yi, ri, wi, xj, yj, rj, wj) <= 0.0:
            a = min(a, start)
            b = max(b, end)
        start = end
    return a, b


@njit(cache=True)
def edge_exit(nx: float, ny: float, off: float, px: float, py: float, ux: float, uy: float) -> float:
    """Distance (m) at which the ray (px, py) + t u crosses the edge line; inf if never."""
    nu = nx * ux + ny * uy
    if nu <= 0.0:
        return _INF
    return max((off - nx * px - ny * py) / nu, 0.0)


@njit(cache=True)
def general_exit(xi: float, yi: float, ri: float, wi: float, xj: float, yj: float, rj: float, wj: float,
                 px: float, py: float, ux: float, uy: float, t_max: float) -> float:
    """Exit distance (m) from R_ij along (px, py) + t u for a pole inside R_ij; inf if >= t_max.

    Bracketed Newton iteration on g_ij (C^1 along the ray) that falls back to bisection whenever
    a step leaves the bracket; stops at 1e-14 of the bracket scale.
    """
    g_hi = pair_value(px + t_max * ux, py + t_max * uy, xi, yi, ri, wi, xj, yj, rj, wj)
    if g_hi <= 0.0:
        return _INF
    lo, hi = 0.0, t_max
    g_lo = pair_value(px, py, xi, yi, ri, wi, xj, yj, rj, wj)
    t = lo + (hi - lo) * (-g_lo) / (g_hi - g_lo)
    if not (t > lo and t < hi):
        t = 0.5 * (lo + hi)
    eps = 1e-14 * (t_max + 1.0)
    for _ in range(100):
        qx, qy = px + t * ux, py + t * uy
        ax, ay = qx - xi, qy - yi
        bx, by = qx - xj, qy - yj
        di = math.sqrt(ax * ax + ay * ay)
        dj = math.sqrt(bx * bx + by * by)
        out = max(dj - rj, 0.0)
        g = (di + ri) ** 2 - wi - out * out + wj
        if g <= 0.0:
            lo = t
        else:
            hi = t
        ddi = (ax * ux + ay * uy) / di if di > 0.0 else 1.0
        ddj = (bx * ux + by * uy) / dj if dj > 0.0 else 1.0
        slope = 2.0 * (di + ri) * ddi - 2.0 * out * ddj
        tn = t - g / slope if slope != 0.0 else 0.5 * (lo + hi)
        if not (tn > lo and tn < hi):
            tn = 0.5 * (lo + hi)
        if abs(tn - t) <= eps or hi - lo <= eps:
            return tn
        t = tn
    return t


@njit(cache=True)
def exit_distance(k: int, n_pairs: int, cons: FloatArray, site: FloatArray, px: float, py: float,
                  from_site: bool, ux: float, uy: float, t_cap: float) -> float:
    """Exit distance (m) of the ray (px, py) + t u from constraint k, capped at ``t_cap``."""
    if k >= n_pairs:
        return min(edge_exit(cons[k, 0], cons[k, 1], cons[k, 2], px, py, ux, uy), t_cap)
    xi, yi, ri, wi = site[0], site[1], site[2], site[3]
    xj, yj, rj, wj = cons[k, 0], cons[k, 1], cons[k, 2], cons[k, 3]
    if from_site:
        return min(site_exit(xi, yi, ri, wi, xj, yj, rj, wj, ux, uy), t_cap)
    # Searching up to t_cap (not just to the workspace edge) keeps T continuous, which the
    # certification of arcs near the workspace boundary relies on.
    return min(general_exit(xi, yi, ri, wi, xj, yj, rj, wj, px, py, ux, uy, t_cap), t_cap)
