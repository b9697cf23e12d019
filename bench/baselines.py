"""Two baselines for one guaranteed power Voronoi cell, written as a user would without
swarm.geometry. Both use only numpy and shapely and the eq. 1 predicate.

(a) ``raster_cell``: a fixed n_px x n_px raster of the whole workspace; area and centroid from
    the pixel centres that satisfy the predicate.
(b) ``sampled_cell``: each pairwise region {q : (|q-p_i|+r_i)^2 - w_i <= max(|q-p_j|-r_j,0)^2 - w_j}
    sampled as a polygon (``m`` boundary points, as the Guaranteed-Voronoi reference codes sample
    each hyperbola branch with 101-201 points) and intersected with the workspace in shapely.
    The boundary points are found by bisection of the predicate (the curve is a quartic when the
    weights differ, so there is no hyperbola to sample), vectorised over all neighbours at once.
"""

from __future__ import annotations

import math

import numpy as np
import shapely


def raster_cell(i, P, R, W, vertices, n_px=400):
    """Baseline (a): returns (area, centroid)."""
    v = np.asarray(vertices, float)
    xmin, ymin = v.min(axis=0)
    xmax, ymax = v.max(axis=0)
    dx = (xmax - xmin) / n_px
    dy = (ymax - ymin) / n_px
    x = xmin + dx * (np.arange(n_px) + 0.5)
    y = ymin + dy * (np.arange(n_px) + 0.5)
    X, Y = np.meshgrid(x, y)
    # workspace half-planes (convex, counter-clockwise)
    e = np.roll(v, -1, axis=0) - v
    if np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]) < 0:
        e = -e
    mask = np.ones_like(X, dtype=bool)
    for (ex, ey), (vx, vy) in zip(e, v):
        mask &= ex * (Y - vy) - ey * (X - vx) >= 0
    lhs = (np.hypot(X - P[i, 0], Y - P[i, 1]) + R[i]) ** 2 - W[i]
    for j in range(len(P)):
        if j == i:
            continue
        dj = np.hypot(X - P[j, 0], Y - P[j, 1])
        mask &= lhs <= np.maximum(dj - R[j], 0.0) ** 2 - W[j]
    cnt = int(mask.sum())
    if cnt == 0:
        return 0.0, np.array([np.nan, np.nan])
    return cnt * dx * dy, np.array([X[mask].mean(), Y[mask].mean()])


def _f(x, y, pi, pj, ri, rj, wi, wj):
    di = np.hypot(x - pi[..., 0], y - pi[..., 1])
    dj = np.hypot(x - pj[..., 0], y - pj[..., 1])
    return (di + ri) ** 2 - wi - np.maximum(dj - rj, 0.0) ** 2 + wj


def sampled_cell(i, P, R, W, vertices, m=150, iters=52):
    """Baseline (b): returns (area, centroid)."""
    v = np.asarray(vertices, float)
    S = shapely.Polygon(v)
    pi = P[i]
    Y = 1.01 * np.max(np.hypot(*(v - pi).T)) + 1e-9   # every point of S is within Y of p_i
    js = np.array([j for j in range(len(P)) if j != i], dtype=int)
    if len(js) == 0:
        c = S.centroid
        return S.area, np.array([c.x, c.y])
    d = P[js] - pi
    D = np.hypot(d[:, 0], d[:, 1])
    regions = []
    unb = D > R[i] + R[js]
    # --- unbounded pairwise regions: boundary x = g(y) in the frame (u along p_j - p_i, v normal)
    if np.any(unb):
        ju = js[unb]
        u = d[unb] / D[unb, None]
        nv = np.column_stack([-u[:, 1], u[:, 0]])
        c = np.maximum(D[unb] / 2, 1e-3)[:, None]
        tmax = np.arcsinh(Y / c)
        ys = c * np.sinh(np.linspace(-1.0, 1.0, m)[None, :] * tmax)       # (k, m), hyperbola-like
        lo = np.full_like(ys, -Y)
        hi = np.full_like(ys, Y)
        pjl = np.stack([D[unb], np.zeros_like(D[unb])], axis=1)[:, None, :]
        pil = np.zeros((1, 1, 2))
        args = (pil, pjl, R[i], R[ju][:, None], W[i], W[ju][:, None])
        f_lo = _f(lo, ys, *args)
        f_hi = _f(hi, ys, *args)
        for _ in range(iters):
            mid = 0.5 * (lo + hi)
            ok = _f(mid, ys, *args) <= 0
            lo = np.where(ok, mid, lo)
            hi = np.where(ok, hi, mid)
        xs = np.where(f_lo > 0, -Y, np.where(f_hi <= 0, Y, lo))
        for k in range(len(ju)):
            loc = np.column_stack([np.concatenate([xs[k], [-2 * Y, -2 * Y]]),
                                   np.concatenate([ys[k], [ys[k, -1], ys[k, 0]]])])
            world = pi + loc[:, :1] * u[k] + loc[:, 1:] * nv[k]
            regions.append(shapely.Polygon(world))
    # --- bounded pairwise regions (overlapping disks): polar sampling around an interior point
    for j in js[~unb]:
        dj = P[j] - pi
        Dj = math.hypot(*dj)
        u = dj / Dj if Dj > 0 else np.array([1.0, 0.0])
        reach = Y + Dj + R[i] + R[j]
        ts = np.linspace(-reach, reach, 401)
        axis = pi + ts[:, None] * u
        fa = _f(axis[:, 0], axis[:, 1], pi, P[j], R[i], R[j], W[i], W[j])
        if fa.min() > 0:
            return 0.0, np.array([np.nan, np.nan])
        ctr = axis[np.argmin(fa)]
        ang = np.linspace(0, 2 * np.pi, m, endpoint=False)
        dirs = np.column_stack([np.cos(ang), np.sin(ang)])
        lo = np.zeros(m)
        hi = np.full(m, 2 * reach)
        for _ in range(iters):
            mid = 0.5 * (lo + hi)
            q = ctr + mid[:, None] * dirs
            ok = _f(q[:, 0], q[:, 1], pi, P[j], R[i], R[j], W[i], W[j]) <= 0
            lo = np.where(ok, mid, lo)
            hi = np.where(ok, hi, mid)
        regions.append(shapely.Polygon(ctr + lo[:, None] * dirs))
    cell = S
    for reg in regions:
        cell = cell.intersection(reg)
        if cell.is_empty:
            return 0.0, np.array([np.nan, np.nan])
    a = cell.area
    if a == 0:
        return 0.0, np.array([np.nan, np.nan])
    cc = cell.centroid
    return a, np.array([cc.x, cc.y])
