"""Independent brute-force references for guaranteed power Voronoi cells (paper eq. 1).

Nothing here imports swarm.geometry: the tests and the benchmark use these functions to check
that package from the outside. Everything is derived directly from the cell definition

    V_i = { q in S : (|q-p_i| + r_i)^2 - w_i <= max(|q-p_j| - r_j, 0)^2 - w_j  for all j != i }

with S a convex polygon given by its counter-clockwise vertices.

Main pieces
-----------
- ``predicate``: the exact membership test for arrays of points.
- ``classify_disks``: a rigorous interval test (inside / outside / undecided) for every point of
  a disk of given radius, used both by the quadtree and to pick points at a clear margin from a
  cell boundary. Each pairwise value f_j is bounded three ways and the tightest bound kept:
  monotonicity in d_i and d_j, the Lipschitz constant 2 (D_ij + r_i + r_j), and a second-order
  Taylor bound (needed for close sites and degenerate boundaries with D_ij = r_i + r_j).
- ``cell_moments``: an adaptive quadtree integral of mass, first moment and second moment of a
  cell. Squares that the interval test proves inside are integrated in closed form for the
  uniform density, a Gaussian mixture or a piecewise-constant raster. Boundary leaves (side tied
  to the cell's size) are clipped by the tangent lines of the constraints that may cross them
  when the curvature bound allows it (exact for straight edges), otherwise split further and
  supersampled with the exact predicate. Its error is about 1e-11 relative on straight-edged
  cells and 1e-8 on curved ones at the default leaf (checked by halving the leaf and against
  exact power-diagram polygons), far below the benchmark targets.
- ``power_cells`` / ``voronoi_cells_scipy``: exact polygons for r = 0 (half-plane clipping with
  shapely) and for r = 0, w = 0 (scipy.spatial.Voronoi with far frame points, clipped to S).
- ``boundary_points``: points of the exact cell boundary by bisection along rays from an
  interior point (no closed form used).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from scipy.special import ndtr

SQRT2 = math.sqrt(2.0)


# --------------------------------------------------------------------------------------------
# Workspace as half-planes (computed here, independently of swarm.geometry.Workspace)
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class HalfPlanes:
    vertices: np.ndarray  # (m, 2), counter-clockwise
    normals: np.ndarray   # (m, 2) outward unit normals
    offsets: np.ndarray   # (m,)   normals . q <= offsets inside

    @property
    def bounds(self):
        lo, hi = self.vertices.min(axis=0), self.vertices.max(axis=0)
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])

    @property
    def area(self) -> float:
        v, w = self.vertices, np.roll(self.vertices, -1, axis=0)
        return 0.5 * float(np.sum(v[:, 0] * w[:, 1] - w[:, 0] * v[:, 1]))

    @property
    def polygon(self):
        return shapely.Polygon(self.vertices)


def half_planes(vertices) -> HalfPlanes:
    v = np.asarray(vertices, dtype=float)
    if len(v) > 1 and np.allclose(v[0], v[-1]):
        v = v[:-1]
    v, w = v, np.roll(v, -1, axis=0)
    if np.sum(v[:, 0] * w[:, 1] - w[:, 0] * v[:, 1]) < 0:
        v = v[::-1].copy()
    e = np.roll(v, -1, axis=0) - v
    n = np.column_stack([e[:, 1], -e[:, 0]])
    n /= np.linalg.norm(n, axis=1)[:, None]
    return HalfPlanes(v, n, np.einsum("ij,ij->i", n, v))


def rectangle(xmin, ymin, xmax, ymax) -> HalfPlanes:
    return half_planes([(xmin, ymin), (xmax, ymin), (xmax, ymax), (xmin, ymax)])


# --------------------------------------------------------------------------------------------
# Exact predicate and rigorous interval classification
# --------------------------------------------------------------------------------------------

def pairwise_values(q, i, P, R, W):
    """f_j(q) = (d_i + r_i)^2 - w_i - max(d_j - r_j, 0)^2 + w_j for every j (column j = i is -inf).

    q (N, 2) -> (N, n). The cell is {q in S : f_j(q) <= 0 for all j}.
    """
    q = np.asarray(q, float)
    di = np.hypot(q[:, 0] - P[i, 0], q[:, 1] - P[i, 1])
    dj = np.hypot(q[:, None, 0] - P[None, :, 0], q[:, None, 1] - P[None, :, 1])
    f = (di[:, None] + R[i]) ** 2 - W[i] - np.maximum(dj - R[None, :], 0.0) ** 2 + W[None, :]
    f[:, i] = -np.inf
    return f


def predicate(q, i, P, R, W, hp: HalfPlanes, ws_tol=0.0):
    """Exact membership of points q (..., 2) in cell i (boundary included)."""
    q = np.asarray(q, float)
    shp = q.shape[:-1]
    q2 = q.reshape(-1, 2)
    P, R, W = _arr(P, R, W)
    inside = (q2 @ hp.normals.T - hp.offsets <= ws_tol).all(axis=1)
    if len(P) > 1:
        inside &= (pairwise_values(q2, i, P, R, W) <= 0.0).all(axis=1)
    return inside.reshape(shp)


def owner(q, P, R, W, hp: HalfPlanes):
    """Per point, the number of cells that contain it and the index of one of them (-1 if none)."""
    q = np.asarray(q, float).reshape(-1, 2)
    P, R, W = _arr(P, R, W)
    n = len(P)
    ins = np.stack([predicate(q, i, P, R, W, hp) for i in range(n)], axis=1)
    count = ins.sum(axis=1)
    idx = np.where(count > 0, ins.argmax(axis=1), -1)
    return count, idx


def _interval_f(c, hd, i, P, R, W, js):
    """Bounds of f_j over the disk of radius hd around each c: (fmin, fmax), shape (N, len(js))."""
    di = np.hypot(c[:, 0] - P[i, 0], c[:, 1] - P[i, 1])[:, None]
    dj = np.hypot(c[:, None, 0] - P[None, js, 0], c[:, None, 1] - P[None, js, 1])
    hd = np.asarray(hd, float).reshape(-1, 1) if np.ndim(hd) else hd
    rj, wj = R[js][None, :], W[js][None, :]
    di_lo = np.maximum(di - hd, 0.0)
    di_hi = di + hd
    dj_lo = np.maximum(dj - hd, 0.0)
    dj_hi = dj + hd
    base = -W[i] + wj
    fmax = (di_hi + R[i]) ** 2 - np.maximum(dj_lo - rj, 0.0) ** 2 + base
    fmin = (di_lo + R[i]) ** 2 - np.maximum(dj_hi - rj, 0.0) ** 2 + base
    # f_j is Lipschitz with constant 2 (D_ij + r_i + r_j): its gradient is
    # 2 (p_j - p_i) + 2 r_i u_i + 2 r_j u_j outside disk j and 2 (d_i + r_i) u_i inside it. This
    # bound is the tight one for close sites (the interval bound above treats d_i and d_j as
    # independent and cannot separate two sites closer than the square).
    D = np.hypot(P[js, 0] - P[i, 0], P[js, 1] - P[i, 1])[None, :]
    lip = 2.0 * (D + R[i] + rj) * hd
    fc = (di + R[i]) ** 2 - np.maximum(dj - rj, 0.0) ** 2 + base
    fmax = np.minimum(fmax, fc + lip)
    fmin = np.maximum(fmin, fc - lip)
    # Second-order (Taylor) bound, tight where the gradient nearly vanishes (degenerate
    # boundaries such as D_ij = r_i + r_j): f is C^1 and piecewise C^2 away from p_i, with
    # |Hess f| <= 2 r_i / d_i + (2 r_j / d_j outside disk j, 2 inside it).
    with np.errstate(divide="ignore", invalid="ignore"):
        vi = c[:, None, :] - P[i][None, None, :]          # (N, 1, 2)
        vj = c[:, None, :] - P[js][None, :, :]            # (N, m, 2)
        ri_term = np.where(di > 0, R[i] / di, 0.0)[..., None]
        mj = np.maximum(dj - rj, 0.0)
        rj_term = np.where(dj > 0, mj / dj, 0.0)[..., None]
        grad = 2 * (vi + ri_term * vi) - 2 * rj_term * vj
        gn = np.hypot(grad[..., 0], grad[..., 1])
        if R[i] > 0:
            hi_ = np.where(di > hd, 2 * R[i] / (di - hd), np.inf)
        else:
            hi_ = np.zeros_like(di)
        meets = dj - hd <= rj
        hj = np.where(meets, 2.0, 2 * rj / np.where(meets, 1.0, dj - hd))
        H = hi_ + hj
        wid = gn * hd + 0.5 * H * hd * hd
        okt = np.isfinite(wid)
        fmax = np.where(okt, np.minimum(fmax, fc + wid), fmax)
        fmin = np.where(okt, np.maximum(fmin, fc - wid), fmin)
    return fmin, fmax


def classify_disks(c, radius, i, P, R, W, hp: HalfPlanes):
    """For each centre c (N, 2): +1 if the whole disk of ``radius`` is in cell i, -1 if the whole
    disk is outside it, 0 if undecided (the disk may meet the boundary)."""
    c = np.asarray(c, float).reshape(-1, 2)
    P, R, W = _arr(P, R, W)
    g = c @ hp.normals.T - hp.offsets
    ins = (g + radius <= 0).all(axis=1)
    out = (g - radius > 0).any(axis=1)
    js = np.array([j for j in range(len(P)) if j != i], dtype=int)
    if len(js):
        fmin, fmax = _interval_f(c, radius, i, P, R, W, js)
        ins &= (fmax <= 0).all(axis=1)
        out |= (fmin > 0).any(axis=1)
    res = np.zeros(len(c), dtype=int)
    res[ins] = 1
    res[out & ~ins] = -1
    return res


def _arr(P, R, W):
    return (np.asarray(P, float).reshape(-1, 2), np.asarray(R, float).reshape(-1),
            np.asarray(W, float).reshape(-1))


# --------------------------------------------------------------------------------------------
# Exact integrals over axis-aligned squares
# --------------------------------------------------------------------------------------------

class UniformIntegrator:
    """phi = 1."""

    max_side = math.inf

    def __call__(self, x0, x1, y0, y1, p):
        a = x1 - x0
        b = y1 - y0
        m = a * b
        mx = b * (x1**2 - x0**2) / 2
        my = a * (y1**2 - y0**2) / 2
        sx = ((x1 - p[0]) ** 3 - (x0 - p[0]) ** 3) / 3
        sy = ((y1 - p[1]) ** 3 - (y0 - p[1]) ** 3) / 3
        return m, mx, my, sx * b + sy * a


def _gauss_1d(x0, x1, mu, s, p):
    """For N(mu, s^2) on [x0, x1]: integrals of 1, x and (x - p)^2."""
    z0 = (x0 - mu) / s
    z1 = (x1 - mu) / s
    # probability with the tail-safe difference
    hi = z0 > 0
    i0 = np.where(hi, ndtr(-z0) - ndtr(-z1), ndtr(z1) - ndtr(z0))
    n0 = np.exp(-0.5 * z0**2) / math.sqrt(2 * math.pi)
    n1 = np.exp(-0.5 * z1**2) / math.sqrt(2 * math.pi)
    c1 = -s * (n1 - n0)                      # int (x - mu) N dx
    c2 = s**2 * i0 - s**2 * (z1 * n1 - z0 * n0)  # int (x - mu)^2 N dx
    m1 = mu * i0 + c1
    dm = mu - p
    s2 = c2 + 2 * dm * c1 + dm**2 * i0
    return i0, m1, s2


class GaussianIntegrator:
    """phi(q) = baseline + sum_k weights_k N(q; means_k, sigmas_k^2 I)."""

    max_side = math.inf

    def __init__(self, means, sigmas, weights, baseline=0.0):
        self.means = np.asarray(means, float).reshape(-1, 2)
        self.sigmas = np.asarray(sigmas, float).reshape(-1)
        self.weights = np.asarray(weights, float).reshape(-1)
        self.baseline = float(baseline)
        self._uni = UniformIntegrator()

    def density(self, q):
        q = np.asarray(q, float)
        out = np.full(q.shape[:-1], self.baseline)
        for mu, s, w in zip(self.means, self.sigmas, self.weights):
            d2 = ((q - mu) ** 2).sum(axis=-1)
            out = out + w * np.exp(-0.5 * d2 / s**2) / (2 * math.pi * s**2)
        return out

    def __call__(self, x0, x1, y0, y1, p):
        m, mx, my, s = (t * self.baseline for t in self._uni(x0, x1, y0, y1, p))
        for mu, sg, w in zip(self.means, self.sigmas, self.weights):
            ix, mxx, sxx = _gauss_1d(x0, x1, mu[0], sg, p[0])
            iy, myy, syy = _gauss_1d(y0, y1, mu[1], sg, p[1])
            m = m + w * ix * iy
            mx = mx + w * mxx * iy
            my = my + w * ix * myy
            s = s + w * (sxx * iy + ix * syy)
        return m, mx, my, s


class RasterIntegrator:
    """Piecewise-constant raster: values (ny, nx) over bounds, row 0 at ymin, zero outside."""

    def __init__(self, values, bounds):
        self.values = np.asarray(values, float)
        self.xmin, self.ymin, self.xmax, self.ymax = map(float, bounds)
        ny, nx = self.values.shape
        self.dx = (self.xmax - self.xmin) / nx
        self.dy = (self.ymax - self.ymin) / ny
        self.max_side = min(self.dx, self.dy)
        # padded so that indices -1 and n map to zero
        self.pad = np.zeros((ny + 2, nx + 2))
        self.pad[1:-1, 1:-1] = self.values

    def density(self, q):
        q = np.asarray(q, float)
        ny, nx = self.values.shape
        a = np.floor((q[..., 0] - self.xmin) / self.dx).astype(int)
        b = np.floor((q[..., 1] - self.ymin) / self.dy).astype(int)
        ok = (a >= 0) & (a < nx) & (b >= 0) & (b < ny)
        return np.where(ok, self.values[np.clip(b, 0, ny - 1), np.clip(a, 0, nx - 1)], 0.0)

    def __call__(self, x0, x1, y0, y1, p):
        # squares are no larger than a pixel: at most two columns and two rows each
        ny, nx = self.values.shape
        a0 = np.floor((x0 - self.xmin) / self.dx).astype(int)
        b0 = np.floor((y0 - self.ymin) / self.dy).astype(int)
        m = mx = my = s = 0.0
        for da in (0, 1):
            a = a0 + da
            xa = np.maximum(x0, self.xmin + a * self.dx)
            xb = np.minimum(x1, self.xmin + (a + 1) * self.dx)
            lx = np.maximum(xb - xa, 0.0)
            xb = xa + lx
            for db in (0, 1):
                b = b0 + db
                ya = np.maximum(y0, self.ymin + b * self.dy)
                yb = np.minimum(y1, self.ymin + (b + 1) * self.dy)
                ly = np.maximum(yb - ya, 0.0)
                yb = ya + ly
                v = self.pad[np.clip(b + 1, 0, ny + 1), np.clip(a + 1, 0, nx + 1)]
                v = np.where(lx * ly > 0, v, 0.0)
                m = m + v * lx * ly
                mx = mx + v * ly * (xb**2 - xa**2) / 2
                my = my + v * lx * (yb**2 - ya**2) / 2
                sx = ((xb - p[0]) ** 3 - (xa - p[0]) ** 3) / 3
                sy = ((yb - p[1]) ** 3 - (ya - p[1]) ** 3) / 3
                s = s + v * (sx * ly + sy * lx)
        return m, mx, my, s


# --------------------------------------------------------------------------------------------
# Adaptive quadtree integral over one cell
# --------------------------------------------------------------------------------------------

@dataclass
class Moments:
    mass: float
    first: np.ndarray
    second: float        # integral of |q - p_i|^2 phi over the cell
    leaf: float          # leaf side used (m)
    boundary_area: float  # total area of the supersampled boundary leaves (m^2)

    @property
    def centroid(self):
        if self.mass <= 0:
            return np.array([np.nan, np.nan])
        return self.first / self.mass


def cell_moments(i, P, R, W, hp: HalfPlanes, integrator=None, *, leaf_abs=1e-3, leaf_rel=1e-4,
                 sub=4, chunk=20000, max_levels=80, vertex_levels=6) -> Moments:
    """Mass, first moment and second moment (about p_i) of cell i by an adaptive quadtree.

    Squares proven inside (interval bounds of every constraint) are integrated in closed form.
    Squares that may meet the boundary are split until their side is at most
    min(leaf_abs, leaf_rel * extent), extent being the diagonal of the bounding box of the
    squares still in play. A leaf crossed by a single constraint (a workspace edge or one pair)
    is clipped exactly by the tangent line of that constraint at the leaf centre (error of the
    order of curvature * side^3 per leaf); leaves where two or more constraints may be active
    (near cell vertices) or that hold p_i are split ``vertex_levels`` more times and then
    supersampled ``sub x sub`` with the exact predicate.
    """
    P, R, W = _arr(P, R, W)
    integ = integrator or UniformIntegrator()
    dens = getattr(integ, "density", None)
    pi = P[i]
    xmin, ymin, xmax, ymax = hp.bounds
    side = max(xmax - xmin, ymax - ymin) / 8.0
    # The root grid is shifted by irrational fractions of a square so that squares and sample
    # points do not line up with straight boundaries through "round" coordinates.
    x0 = xmin - side * 0.3819660112501051
    y0 = ymin - side * 0.2360679774997897
    nx = max(1, int(math.ceil((xmax - x0) / side)))
    ny = max(1, int(math.ceil((ymax - y0) / side)))
    gx = x0 + side * (np.arange(nx) + 0.5)
    gy = y0 + side * (np.arange(ny) + 0.5)
    C = np.stack(np.meshgrid(gx, gy), axis=-1).reshape(-1, 2)
    js = np.array([j for j in range(len(P)) if j != i], dtype=int)
    ks = np.arange(len(hp.offsets))
    acc = np.zeros(4)
    leaf = None
    boundary_area = 0.0

    def add(parts):
        nonlocal acc
        acc += [np.sum(parts[0]), np.sum(parts[1]), np.sum(parts[2]), np.sum(parts[3])]

    def add_squares(cs, s):
        if len(cs) == 0:
            return
        # split inside squares that are larger than the integrator allows
        while s > integ.max_side * (1 + 1e-12):
            off = s / 4
            cs = np.concatenate([cs + [dx, dy] for dx in (-off, off) for dy in (-off, off)])
            s /= 2
        h = s / 2
        add(integ(cs[:, 0] - h, cs[:, 0] + h, cs[:, 1] - h, cs[:, 1] + h, pi))

    def supersample(U, s):
        t = (np.arange(sub) + 0.5) / sub - 0.5
        offs = np.stack(np.meshgrid(t, t), axis=-1).reshape(-1, 2) * s
        hs = s / sub / 2
        step = max(1, chunk // (sub * sub))
        for a in range(0, len(U), step):
            q = (U[a:a + step, None, :] + offs[None]).reshape(-1, 2)
            ok = (q @ hp.normals[ks].T - hp.offsets[ks] <= 0).all(axis=1)
            if len(js):
                ok &= (pairwise_values_sub(q, i, P, R, W, js) <= 0).all(axis=1)
            qq = q[ok]
            add(integ(qq[:, 0] - hs, qq[:, 0] + hs, qq[:, 1] - hs, qq[:, 1] + hs, pi))

    def clip_leaves(U, s):
        """Integrate the leaves whose constraints are all well linearised; return the others.

        Each leaf square is clipped (Sutherland-Hodgman) by the tangent line, at the leaf centre,
        of every constraint that may cross it: exact for workspace edges, and for a pair j
        accurate when |grad f_j| >= 20 H hd, H bounding the Hessian of f_j on the leaf (then the
        tangent line is within hd / 40 of the true curve). Leaves near a site or with a nearly
        vanishing gradient (degenerate boundaries) are returned for refinement.
        """
        h = s / 2
        hd = h * SQRT2
        N = len(U)
        g = U @ hp.normals[ks].T - hp.offsets[ks]
        gs = h * (np.abs(hp.normals[ks, 0]) + np.abs(hp.normals[ks, 1]))
        und_k = (g + gs > 0) & (g - gs <= 0)
        ok = np.ones(N, bool)
        lines = []  # (mask over leaves, value at centre, gradient)
        for c_k in range(len(ks)):
            if und_k[:, c_k].any():
                lines.append((und_k[:, c_k], g[:, c_k],
                              np.broadcast_to(hp.normals[ks[c_k]], (N, 2))))
        if len(js):
            fmin, fmax = _interval_f(U, hd, i, P, R, W, js)
            und_j = (fmax > 0) & (fmin <= 0)
            ui = U - pi
            dci = np.hypot(ui[:, 0], ui[:, 1])
            ok &= dci > 2 * hd
            for c_j, j in enumerate(js):
                m = und_j[:, c_j]
                if not m.any():
                    continue
                uj = U - P[j]
                dcj = np.hypot(uj[:, 0], uj[:, 1])
                mj = np.maximum(dcj - R[j], 0.0)
                val = (dci + R[i]) ** 2 - W[i] - mj**2 + W[j]
                with np.errstate(divide="ignore", invalid="ignore"):
                    grad = (2 * (dci + R[i]) / dci)[:, None] * ui - (2 * mj / dcj)[:, None] * uj
                    # Hessian of f_j: 2 r_i (I - u_i u_i^T) / d_i + 2 r_j (I - u_j u_j^T) / d_j
                    # outside disk j, 2 I + 2 r_i (I - u_i u_i^T) / d_i inside it
                    hess = 2 * R[i] / np.maximum(dci - hd, 1e-300) \
                        + 2 * R[j] / np.maximum(dcj - hd, 1e-300) \
                        + np.where(dcj - hd > R[j], 0.0, 2.0)
                gn = np.hypot(grad[:, 0], grad[:, 1])
                good = (dcj > 2 * hd) & np.isfinite(gn) & (gn >= 20 * hess * hd)
                ok &= ~m | good
                lines.append((m, val, np.nan_to_num(grad)))
        rows = np.flatnonzero(ok)
        if len(rows) and lines:
            Lm = np.stack([m[rows] for m, _, _ in lines], axis=1)
            Lv = np.stack([v[rows] for _, v, _ in lines], axis=1)
            Lg = np.stack([gr[rows] for _, _, gr in lines], axis=1)
            # move each leaf's own lines to the front slots
            order = np.argsort(~Lm, axis=1, kind="stable")
            kmax = int(Lm.sum(axis=1).max())
            Lm = np.take_along_axis(Lm, order, axis=1)[:, :kmax]
            Lv = np.take_along_axis(Lv, order, axis=1)[:, :kmax]
            Lg = np.take_along_axis(Lg, order[:, :, None], axis=1)[:, :kmax]
            for a in range(0, len(rows), chunk):
                sl = slice(a, a + chunk)
                clip_integrate(U[rows[sl]], s, Lm[sl], Lv[sl], Lg[sl])
        return U[~ok]

    def clip_integrate(c, s, Lm, Lv, Lg):
        n = len(c)
        h = s / 2
        V = np.zeros((n, 4, 2))
        V[:] = np.array([[-h, -h], [h, -h], [h, h], [-h, h]])
        cnt = np.full(n, 4)
        for k in range(Lm.shape[1]):
            V, cnt = clip_polygons(V, cnt, Lm[:, k], Lv[:, k], Lg[:, k])
        k = np.arange(V.shape[1])
        nxt = np.where(k[None, :] < cnt[:, None] - 1, k[None, :] + 1, 0)
        Vn = np.take_along_axis(V, nxt[:, :, None], axis=1)
        use = (k[None, :] < cnt[:, None]) & (cnt[:, None] >= 3)
        x0, y0, x1, y1 = V[:, :, 0], V[:, :, 1], Vn[:, :, 0], Vn[:, :, 1]
        cr = np.where(use, x0 * y1 - x1 * y0, 0.0)
        A = cr.sum(1) / 2
        Mx = ((x0 + x1) * cr).sum(1) / 6
        My = ((y0 + y1) * cr).sum(1) / 6
        Sxx = ((x0 * x0 + x0 * x1 + x1 * x1) * cr).sum(1) / 12
        Syy = ((y0 * y0 + y0 * y1 + y1 * y1) * cr).sum(1) / 12
        pos = A > 0
        cen = np.where(pos[:, None], np.column_stack([Mx, My]) / np.where(pos, A, 1.0)[:, None], 0.0)
        phi = dens(c + cen) if dens is not None else np.ones(n)
        dx, dy = c[:, 0] - pi[0], c[:, 1] - pi[1]
        second = Sxx + Syy + 2 * dx * Mx + 2 * dy * My + (dx * dx + dy * dy) * A
        add((phi * A, phi * (c[:, 0] * A + Mx), phi * (c[:, 1] * A + My), phi * second))

    extra = 0
    for _level in range(max_levels):
        if len(C) == 0:
            break
        h = side / 2
        hd = h * SQRT2
        inside_all = np.zeros(len(C), bool)
        out_all = np.zeros(len(C), bool)
        keep_j = np.zeros(len(js), bool)
        keep_k = np.zeros(len(ks), bool)
        for a in range(0, len(C), chunk):
            c = C[a:a + chunk]
            g = c @ hp.normals[ks].T - hp.offsets[ks]
            # exact support of a square for a half-plane
            gs = h * (np.abs(hp.normals[ks, 0]) + np.abs(hp.normals[ks, 1]))
            ins = (g + gs <= 0).all(axis=1)
            out = (g - gs > 0).any(axis=1)
            k_tight = g + gs > 0
            if len(js):
                fmin, fmax = _interval_f(c, hd, i, P, R, W, js)
                ins &= (fmax <= 0).all(axis=1)
                out |= (fmin > 0).any(axis=1)
                und = ~ins & ~out
                keep_j |= (fmax[und] > 0).any(axis=0)
            else:
                und = ~ins & ~out
            keep_k |= k_tight[und].any(axis=0)
            inside_all[a:a + chunk] = ins
            out_all[a:a + chunk] = out & ~ins
        add_squares(C[inside_all], side)
        U = C[~inside_all & ~out_all]
        js = js[keep_j]
        ks = ks[keep_k]
        if len(U) == 0:
            break
        if leaf is None:
            ext = np.hypot(*(U.max(axis=0) - U.min(axis=0) + side))
            # (floored at 1e-9 of the workspace: a cell reduced to a point, e.g. a site with
            # r = 0 inside another robot's disk, stays undecided at every scale)
            floor = 1e-9 * max(xmax - xmin, ymax - ymin)
            if side <= max(min(leaf_abs, leaf_rel * ext), floor):
                leaf = side
        if leaf is not None:
            boundary_area += len(U) * side**2 if extra == 0 else 0.0
            if extra >= vertex_levels:
                supersample(U, side)
                break
            U = clip_leaves(U, side)
            extra += 1
            if len(U) == 0:
                break
        off = side / 4
        C = np.concatenate([U + [dx, dy] for dx in (-off, off) for dy in (-off, off)])
        side /= 2
    return Moments(float(acc[0]), acc[1:3].copy(), float(acc[3]), leaf or side, boundary_area)


def clip_polygons(V, cnt, mask, val, grad):
    """Sutherland-Hodgman step for many convex polygons (local coordinates, padded arrays).

    Keeps {q : val + grad . q <= 0} in the rows where ``mask`` holds; other rows unchanged.
    V (n, M, 2) vertices, cnt (n,) vertex counts. Returns (V', cnt') with M' = M + 1 slots.
    """
    n, M, _ = V.shape
    k = np.arange(M)
    valid = k[None, :] < cnt[:, None]
    nxt = np.where(k[None, :] < cnt[:, None] - 1, k[None, :] + 1, 0)
    Vn = np.take_along_axis(V, nxt[:, :, None], axis=1)
    s0 = val[:, None] + V[:, :, 0] * grad[:, None, 0] + V[:, :, 1] * grad[:, None, 1]
    s1 = val[:, None] + Vn[:, :, 0] * grad[:, None, 0] + Vn[:, :, 1] * grad[:, None, 1]
    in0, in1 = s0 <= 0, s1 <= 0
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.clip(s0 / (s0 - s1), 0.0, 1.0)
    t = np.where(np.isfinite(t), t, 0.0)
    X = V + t[:, :, None] * (Vn - V)
    out = np.zeros((n, 2 * M, 2))
    keep = np.zeros((n, 2 * M), bool)
    out[:, 0::2] = V
    out[:, 1::2] = X
    keep[:, 0::2] = valid & in0
    keep[:, 1::2] = valid & (in0 != in1)
    order = np.argsort(~keep, axis=1, kind="stable")
    out = np.take_along_axis(out, order[:, :, None], axis=1)[:, :M + 1]
    new_cnt = keep.sum(axis=1)
    assert np.all(new_cnt <= M + 1)
    res = np.zeros((n, M + 1, 2))
    res[:, :M] = V
    res[mask] = out[mask]
    cnt2 = np.where(mask, new_cnt, cnt)
    return res, cnt2


def pairwise_values_sub(q, i, P, R, W, js):
    di = np.hypot(q[:, 0] - P[i, 0], q[:, 1] - P[i, 1])
    dj = np.hypot(q[:, None, 0] - P[None, js, 0], q[:, None, 1] - P[None, js, 1])
    return ((di[:, None] + R[i]) ** 2 - W[i]
            - np.maximum(dj - R[None, js], 0.0) ** 2 + W[None, js])


def all_cell_moments(P, R, W, hp, integrator=None, **kw):
    P, R, W = _arr(P, R, W)
    return [cell_moments(i, P, R, W, hp, integrator, **kw) for i in range(len(P))]


def coverage_cost(P, R, W, hp, integrator=None, **kw):
    """eq. 7 with l(d) = d^2: sum_i int_{V_i} (|q - p_i|^2 - w_i) phi dq."""
    P, R, W = _arr(P, R, W)
    total = 0.0
    for i in range(len(P)):
        m = cell_moments(i, P, R, W, hp, integrator, **kw)
        total += m.second - W[i] * m.mass
    return total


# --------------------------------------------------------------------------------------------
# Exact polygons for r = 0
# --------------------------------------------------------------------------------------------

def _halfplane_poly(a, b, big):
    """The half-plane a . q <= b as a large shapely polygon (|a| > 0)."""
    a = np.asarray(a, float)
    na = np.linalg.norm(a)
    a, b = a / na, b / na
    t = np.array([-a[1], a[0]])
    q0 = a * b
    return shapely.Polygon([q0 + big * t, q0 - big * t, q0 - big * t - 2 * big * a,
                            q0 + big * t - 2 * big * a])


def power_cells(P, W, hp: HalfPlanes):
    """Power diagram cells {|q-p_i|^2 - w_i <= |q-p_j|^2 - w_j} clipped to S, by half-planes.

    The bisector is the line 2 q.(p_j - p_i) <= |p_j|^2 - |p_i|^2 + w_i - w_j. Coincident sites
    with equal weights do not restrict each other; coincident sites with w_i < w_j make cell i
    empty.
    """
    P = np.asarray(P, float)
    W = np.asarray(W, float)
    S = hp.polygon
    big = 1e3 * (1 + np.ptp(hp.vertices, axis=0).max() + np.abs(P).max())
    cells = []
    for i in range(len(P)):
        cell = S
        for j in range(len(P)):
            if j == i:
                continue
            a = 2 * (P[j] - P[i])
            b = P[j] @ P[j] - P[i] @ P[i] + W[i] - W[j]
            if np.linalg.norm(a) == 0:
                if b < 0:
                    cell = shapely.Polygon()
                    break
                continue
            cell = cell.intersection(_halfplane_poly(a, b, big))
            if cell.is_empty:
                break
        cells.append(cell)
    return cells


def voronoi_cells_scipy(P, hp: HalfPlanes):
    """Ordinary Voronoi cells clipped to the convex S, from scipy.spatial.Voronoi.

    Sixteen frame points on a circle far outside S bound every region of the sites (a frame
    point is never the nearest generator of a point of S), and the regions are then clipped to
    S. Sites may lie on the boundary of S.
    """
    from scipy.spatial import Voronoi

    P = np.asarray(P, float)
    xmin, ymin, xmax, ymax = hp.bounds
    c = np.array([(xmin + xmax) / 2, (ymin + ymax) / 2])
    big = 1e3 * (1.0 + max(xmax - xmin, ymax - ymin))
    ang = np.linspace(0, 2 * np.pi, 16, endpoint=False) + 0.1
    frame = c + big * np.column_stack([np.cos(ang), np.sin(ang)])
    vor = Voronoi(np.concatenate([P, frame]))
    S = hp.polygon
    cells = []
    for k in range(len(P)):
        reg = vor.regions[vor.point_region[k]]
        assert -1 not in reg and len(reg) >= 3
        poly = shapely.MultiPoint(vor.vertices[reg]).convex_hull
        cells.append(poly.intersection(S))
    return cells


def corner_vertices(poly, tol=1e-9):
    """Vertices of a convex polygon without repeated or collinear ones (true corners only)."""
    v = np.asarray(poly.exterior.coords)[:-1]
    while len(v) > 3:
        a, b = np.roll(v, 1, axis=0), np.roll(v, -1, axis=0)
        e = b - a
        cross = np.abs(e[:, 0] * (v[:, 1] - a[:, 1]) - e[:, 1] * (v[:, 0] - a[:, 0]))
        h = cross / np.maximum(np.hypot(e[:, 0], e[:, 1]), 1e-300)
        k = int(np.argmin(h))
        if h[k] > tol:
            break
        v = np.delete(v, k, axis=0)
    return v


# --------------------------------------------------------------------------------------------
# Boundary points by bisection along rays (no closed form)
# --------------------------------------------------------------------------------------------

def boundary_points(i, P, R, W, hp: HalfPlanes, interior, n_rays=720, iters=60):
    """Points of the exact boundary of the convex cell i, one per ray from ``interior``."""
    P, R, W = _arr(P, R, W)
    ang = np.linspace(0, 2 * np.pi, n_rays, endpoint=False)
    u = np.column_stack([np.cos(ang), np.sin(ang)])
    xmin, ymin, xmax, ymax = hp.bounds
    tmax = 2 * math.hypot(xmax - xmin, ymax - ymin)
    lo = np.zeros(n_rays)
    hi = np.full(n_rays, tmax)
    c = np.asarray(interior, float)
    assert predicate(c[None], i, P, R, W, hp)[0], "interior point is not in the cell"
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        ok = predicate(c + mid[:, None] * u, i, P, R, W, hp)
        lo = np.where(ok, mid, lo)
        hi = np.where(ok, hi, mid)
    return c + lo[:, None] * u


def active_constraint(q, i, P, R, W, hp: HalfPlanes):
    """For boundary points q: index j of the tightest pairwise constraint (by first-order
    distance), or -1 - k for workspace edge k when an edge is tighter."""
    P, R, W = _arr(P, R, W)
    q = np.asarray(q, float).reshape(-1, 2)
    dist = np.full((len(q), len(P)), -np.inf)
    if len(P) > 1:
        f = pairwise_values(q, i, P, R, W)
        di = np.hypot(*(q - P[i]).T)
        dj = np.hypot(q[:, None, 0] - P[None, :, 0], q[:, None, 1] - P[None, :, 1])
        # |grad f_j| >= |2(d_i + r_i) - 2 max(d_j - r_j, 0)| and <= the sum; use the sum
        gnorm = 2 * (di[:, None] + R[i]) + 2 * np.maximum(dj - R[None, :], 0)
        # (floored: near a site with r = 0 the level set is flat and f itself is ~0)
        dist = f / np.maximum(gnorm, 1e-6)
        dist[:, i] = -np.inf
    g = q @ hp.normals.T - hp.offsets
    jbest = dist.argmax(axis=1)
    kbest = g.argmax(axis=1)
    use_edge = g.max(axis=1) >= dist.max(axis=1)
    return np.where(use_edge, -1 - kbest, jbest), np.maximum(g.max(axis=1), dist.max(axis=1))
