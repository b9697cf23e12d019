"""Density functions phi(q) over the workspace and their exact moments over a cell (eqs. 4-6).

* ``UniformDensity``: phi = level; moments come with the cell.
* ``GaussianMixture``: phi = baseline + sum_k w_k N(q; mu_k, sigma_k^2 I). Along every ray from
  the cell's pole the radial integrals have a closed form (erf), so only the angle is integrated,
  by adaptive Gauss-Kronrod on each boundary arc.
* ``RasterDensity``: piecewise constant per pixel. Green's theorem turns the area integral into a
  boundary integral that is exact, pixel by pixel, over the cell's inscribed polygon (tolerance
  ``RASTER_POLYGON_TOL`` times the workspace diameter).
"""

from __future__ import annotations

import math
from typing import TypeAlias

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..arrays import FloatMatrix, FloatVector, IntVector
from ..kernels import njit
from .cell import Cell, Moments
from .constraints import exit_distance
from .quadrature import NODES, WEIGHTS_G, WEIGHTS_K

#: What exit distances along rays from a cell's pole need (``constraints.exit_distance``):
#: (cons (K, 4), n_pairs, site (x_i, y_i, r_i, w_i), pole x m, pole y m, from_site, t_cap m).
RayFrame: TypeAlias = tuple[FloatMatrix, int, FloatVector, float, float, bool, float]
#: The arcs of a cell's boundary: (starts rad, ends rad, constraint of each arc).
Arcs: TypeAlias = tuple[FloatVector, FloatVector, IntVector]
#: A Gaussian mixture: (means (k, 2) m, sigmas (k,) m, weights (k,), baseline per m^2).
Mixture: TypeAlias = tuple[FloatMatrix, FloatVector, FloatVector, float]

#: Relative tolerance of the angular quadrature of Gaussian-mixture moments.
GAUSS_RTOL = 1e-9
#: Polygon tolerance for raster integration, as a fraction of the workspace diameter.
RASTER_POLYGON_TOL = 1e-6
_PIECE_MAX = math.pi / 6.0
_SQRT_HALF_PI = math.sqrt(0.5 * math.pi)


class UniformDensity:
    """phi(q) = level everywhere (the paper's simulations use a uniform density)."""

    is_uniform = True

    def __init__(self, level: float = 1.0) -> None:
        if not (isinstance(level, (int, float, np.integer, np.floating)) and np.isfinite(level)
                and level > 0):
            raise ValueError(f"level: must be a positive finite number, got {level!r}")
        self.level = float(level)

    def __call__(self, points: ArrayLike) -> NDArray[np.float64]:
        q = np.asarray(points, dtype=float)
        return np.full(q.shape[:-1], self.level)

    def __repr__(self) -> str:
        return f"UniformDensity({self.level})"


class GaussianMixture:
    """phi(q) = baseline + sum_k weights_k N(q; means_k, sigmas_k^2 I) (normalised 2-D Gaussians).

    means (k, 2) m, sigmas (k,) m > 0, weights (k,) >= 0 (mass of each bump), baseline >= 0
    (density per m^2 everywhere).
    """

    is_uniform = False

    def __init__(self, means: ArrayLike, sigmas: ArrayLike, weights: ArrayLike,
                 baseline: float = 0.0) -> None:
        mu = _finite("means", means)
        if mu.ndim != 2 or mu.shape[1] != 2 or len(mu) == 0:
            raise ValueError(f"means: expected shape (k, 2) with k >= 1, got {mu.shape}")
        sg = _finite("sigmas", sigmas)
        wt = _finite("weights", weights)
        if sg.shape != (len(mu),):
            raise ValueError(f"sigmas: expected shape ({len(mu)},), got {sg.shape}")
        if wt.shape != (len(mu),):
            raise ValueError(f"weights: expected shape ({len(mu)},), got {wt.shape}")
        if np.any(sg <= 0):
            raise ValueError("sigmas: must be > 0")
        if np.any(wt < 0):
            raise ValueError("weights: must be >= 0")
        if not (np.isfinite(baseline) and baseline >= 0):
            raise ValueError(f"baseline: must be a finite number >= 0, got {baseline!r}")
        if baseline == 0 and not np.any(wt > 0):
            raise ValueError("weights: all zero and baseline 0 give a density that is zero")
        self.means, self.sigmas, self.weights, self.baseline = mu, sg, wt, float(baseline)

    def __call__(self, points: ArrayLike) -> NDArray[np.float64]:
        q = np.asarray(points, dtype=float)
        d2 = ((q[..., None, :] - self.means) ** 2).sum(axis=-1)
        amp = self.weights / (2.0 * np.pi * self.sigmas**2)
        out: NDArray[np.float64] = self.baseline + (amp * np.exp(-0.5 * d2 / self.sigmas**2)).sum(
            axis=-1)
        return out

    def cell_moments(self, cell: Cell) -> Moments:
        """Mass, centroid and second moment about p_i of the cell under this density."""
        b = cell.boundary
        if b is None:
            return Moments(0.0, np.full(2, np.nan), 0.0)
        mass, mx, my, sec = _gauss_moments(
            (b.cons, b.n_pairs, b.site, float(b.pole[0]), float(b.pole[1]), b.from_site, b.t_cap),
            (b.starts, b.ends, b.which), (self.means, self.sigmas, self.weights, self.baseline),
            GAUSS_RTOL)
        return _moments(mass, b.pole, mx, my, sec)

    def __repr__(self) -> str:
        return (f"GaussianMixture(means={self.means.tolist()}, sigmas={self.sigmas.tolist()}, "
                f"weights={self.weights.tolist()}, baseline={self.baseline})")


class RasterDensity:
    """A density map: values (ny, nx) >= 0 per pixel over bounds (xmin, ymin, xmax, ymax) m.

    Row 0 is at ymin and column 0 at xmin; the density is constant inside a pixel and zero
    outside the bounds.
    """

    is_uniform = False

    def __init__(self, values: ArrayLike, bounds: ArrayLike) -> None:
        v = _finite("values", values)
        if v.ndim != 2 or v.shape[0] < 1 or v.shape[1] < 1:
            raise ValueError(f"values: expected a 2-D array (ny, nx), got shape {v.shape}")
        if np.any(v < 0):
            raise ValueError("values: a density must be >= 0")
        bd = _finite("bounds", bounds)
        if bd.shape != (4,) or not (bd[2] > bd[0] and bd[3] > bd[1]):
            raise ValueError(f"bounds: expected (xmin, ymin, xmax, ymax) with max > min, got {bd}")
        self.values, self.bounds = v, tuple(float(x) for x in bd)
        ny, nx = v.shape
        xmin, ymin, xmax, ymax = self.bounds
        self.dx, self.dy = (xmax - xmin) / nx, (ymax - ymin) / ny
        self._xe = xmin + self.dx * np.arange(nx + 1)  # column edges
        # Per-row tables over padded columns (a zero-density column on each side of the map):
        # the value and the left edge of each column.
        f = np.zeros((ny, nx + 2))
        f[:, 1:-1] = v
        self._f = f
        self._left = np.concatenate([[-np.inf], self._xe])
        xe = self._xe
        # Cumulative integrals along each row of f, s f and s^2 f, at the left edge of every
        # padded column: int_{-inf}^{x} s^n f(s, y) ds = C_n + f (x^{n+1} - left^{n+1}) / (n + 1).
        self._cum = []
        for n in range(3):
            seg = v * (xe[1:] ** (n + 1) - xe[:-1] ** (n + 1)) / (n + 1)
            c = np.zeros((ny, nx + 2))
            c[:, 1:] = np.cumsum(np.concatenate([np.zeros((ny, 1)), seg], axis=1), axis=1)
            self._cum.append(c)

    def __call__(self, points: ArrayLike) -> NDArray[np.float64]:
        q = np.asarray(points, dtype=float)
        xmin, ymin, xmax, ymax = self.bounds
        col = np.floor((q[..., 0] - xmin) / self.dx).astype(int)
        row = np.floor((q[..., 1] - ymin) / self.dy).astype(int)
        inside = (col >= 0) & (col < self.values.shape[1]) & (row >= 0) & \
            (row < self.values.shape[0])
        out = np.zeros(q.shape[:-1])
        out[inside] = self.values[row[inside], col[inside]]
        return out

    def cell_moments(self, cell: Cell) -> Moments:
        """Moments over the cell's inscribed polygon, exact for the piecewise-constant map."""
        b = cell.boundary
        if b is None:
            return Moments(0.0, np.full(2, np.nan), 0.0)
        pts = cell.boundary_points(RASTER_POLYGON_TOL * b.scale)
        mass, fx, fy, sec = self.polygon_moments(pts, cell.site)
        if not mass > 0:
            return Moments(0.0, np.full(2, np.nan), 0.0)
        return Moments(mass, np.array([fx, fy]) / mass, sec)

    def polygon_moments(self, pts: NDArray[np.float64],
                        site: NDArray[np.float64]) -> tuple[float, float, float, float]:
        """(mass, first moment x, first moment y, second moment about ``site``) over a CCW
        polygon, by Green's theorem split at every pixel edge (Simpson is exact on each piece)."""
        a = pts
        b = np.roll(pts, -1, axis=0)
        xmin, ymin, xmax, ymax = self.bounds
        ny, nx = self.values.shape
        taus = [np.zeros(len(a)), np.ones(len(a))]
        edges = [np.arange(len(a)), np.arange(len(a))]
        for axis, lo, step, count in ((0, xmin, self.dx, nx), (1, ymin, self.dy, ny)):
            u0, u1 = a[:, axis], b[:, axis]
            first = np.ceil((np.minimum(u0, u1) - lo) / step).astype(int)
            last = np.floor((np.maximum(u0, u1) - lo) / step).astype(int)
            first = np.clip(first, 0, count + 1)
            last = np.clip(last, -1, count)
            n_cross = np.maximum(last - first + 1, 0)
            if n_cross.sum() == 0:
                continue
            e = np.repeat(np.arange(len(a)), n_cross)
            k = first[e] + (np.arange(n_cross.sum()) - np.repeat(np.cumsum(n_cross) - n_cross,
                                                                   n_cross))
            line = lo + k * step
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (line - u0[e]) / (u1[e] - u0[e])
            good = np.isfinite(t) & (t > 0) & (t < 1)
            taus.append(t[good])
            edges.append(e[good])
        tau = np.concatenate(taus)
        edge = np.concatenate(edges)
        order = np.lexsort((tau, edge))
        tau, edge = tau[order], edge[order]
        same = edge[1:] == edge[:-1]
        t0, t1, e = tau[:-1][same], tau[1:][same], edge[:-1][same]
        d = b[e] - a[e]
        p0 = a[e] + t0[:, None] * d
        p1 = a[e] + t1[:, None] * d
        pm = 0.5 * (p0 + p1)
        dy = p1[:, 1] - p0[:, 1]
        row = np.floor((pm[:, 1] - ymin) / self.dy).astype(int)
        col = np.floor((pm[:, 0] - xmin) / self.dx).astype(int)
        in_rows = (row >= 0) & (row < ny)
        row = np.clip(row, 0, ny - 1)
        pcol = np.clip(col, -1, nx) + 1  # padded column index
        fv = self._f[row, pcol] * in_rows
        left = self._left[pcol]
        left = np.where(np.isfinite(left), left, 0.0)
        c0, c1, c2 = (c[row, pcol] * in_rows for c in self._cum)
        sx, sy = float(site[0]), float(site[1])

        def integrands(p: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
            x, y = p[:, 0], p[:, 1]
            f0 = c0 + fv * (x - left)
            f1 = c1 + fv * (x * x - left * left) / 2.0
            f2 = c2 + fv * (x**3 - left**3) / 3.0
            # int (s - sx)^2 f ds = int s^2 f - 2 sx int s f + sx^2 int f
            g2 = f2 - 2.0 * sx * f1 + sx * sx * f0
            return f0, f1, y * f0, g2 + (y - sy) ** 2 * f0

        v0, vm, v1 = integrands(p0), integrands(pm), integrands(p1)
        out = [float(np.sum((s0 + 4.0 * sm + s1) * dy) / 6.0) for s0, sm, s1 in zip(v0, vm, v1)]
        return out[0], out[1], out[2], out[3]

    def __repr__(self) -> str:
        return f"RasterDensity(shape={self.values.shape}, bounds={self.bounds})"


def _moments(mass: float, pole: NDArray[np.float64], mx: float, my: float, sec: float) -> Moments:
    if not mass > 0:
        return Moments(0.0, np.full(2, np.nan), 0.0)
    return Moments(float(mass), pole + np.array([mx, my]) / mass, float(sec))


def _finite(name: str, values: ArrayLike) -> NDArray[np.float64]:
    try:
        v = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: not an array of numbers") from None
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name}: contain NaN or infinite values")
    return v


# ----------------------------------------------------------------------------------------------
# Gaussian-mixture kernel


@njit(cache=True)
def _erf_diff(a: float, b: float) -> float:
    """erf(a) - erf(b) without cancellation in the tails."""
    if a > 3.0 and b > 3.0:
        return math.erfc(b) - math.erfc(a)
    if a < -3.0 and b < -3.0:
        return math.erfc(-a) - math.erfc(-b)
    return math.erf(a) - math.erf(b)


@njit(cache=True)
def _radial(cx: float, cy: float, ux: float, uy: float, rho: float,
            mixture: Mixture) -> tuple[float, float, float]:
    """Integrals over t in [0, rho] of phi(c + t u) t^n, n = 1, 2, 3 (closed form, erf).

    For one component |q - mu|^2 = (t - m)^2 + h^2 with m = -u.(c - mu), so each term is a
    1-D Gaussian in t; J_n = int t^n e dt obey J_{n+1} = m J_n + s^2 (n J_{n-1} - rho^n e(rho)
    + [n = 0] e(0)).
    """
    means, sigmas, weights, baseline = mixture
    r2 = rho * rho
    i1 = baseline * r2 / 2.0
    i2 = baseline * r2 * rho / 3.0
    i3 = baseline * r2 * r2 / 4.0
    for k in range(len(weights)):
        s = sigmas[k]
        s2 = s * s
        dx, dy = cx - means[k, 0], cy - means[k, 1]
        m = -(ux * dx + uy * dy)
        h2 = dx * dx + dy * dy - m * m
        amp = weights[k] / (2.0 * math.pi * s2) * math.exp(-0.5 * max(h2, 0.0) / s2)
        if amp == 0.0:
            continue
        e0 = math.exp(-0.5 * m * m / s2)
        er = math.exp(-0.5 * (rho - m) ** 2 / s2)
        j0 = s * _SQRT_HALF_PI * _erf_diff((rho - m) / (s * math.sqrt(2.0)),
                                            -m / (s * math.sqrt(2.0)))
        j1 = m * j0 + s2 * (e0 - er)
        j2 = m * j1 + s2 * (j0 - rho * er)
        j3 = m * j2 + s2 * (2.0 * j1 - r2 * er)
        i1 += amp * j1
        i2 += amp * j2
        i3 += amp * j3
    return i1, i2, i3


@njit(cache=True)
def _gauss_piece(s: float, e: float, k: int, frame: RayFrame,
                 mixture: Mixture) -> tuple[float, float, float, float, float]:
    """Gauss-Kronrod (7, 15) of the moments between angles s and e, on constraint k: (mass,
    |K15 - G7| of the mass, first moment about the pole x, y, second moment about p_i)."""
    cons, n_pairs, site, px, py, from_site, t_cap = frame
    half = 0.5 * (e - s)
    mid = 0.5 * (e + s)
    ox, oy = px - site[0], py - site[1]
    o2 = ox * ox + oy * oy
    mk = mg = mx = my = sec = 0.0
    for j in range(15):
        x = mid + half * NODES[j]
        ux, uy = math.cos(x), math.sin(x)
        rho = exit_distance(k, n_pairs, cons, site, px, py, from_site, ux, uy, t_cap)
        i1, i2, i3 = _radial(px, py, ux, uy, rho, mixture)
        wk = WEIGHTS_K[j]
        mk += wk * i1
        mg += WEIGHTS_G[j] * i1
        mx += wk * i2 * ux
        my += wk * i2 * uy
        sec += wk * (o2 * i1 + 2.0 * (ux * ox + uy * oy) * i2 + i3)
    return half * mk, abs(half * (mk - mg)), half * mx, half * my, half * sec


@njit(cache=True, export=True)
def _gauss_moments(frame: RayFrame, arcs: Arcs, mixture: Mixture,
                   rtol: float) -> tuple[float, float, float, float]:
    """(mass, first moment about the pole x, y, second moment about p_i) of a cell, with every
    piece halved until |K15 - G7| of its mass meets rtol times the cell's mass."""
    starts, ends, which = arcs
    ps = [0.0]
    pe = [0.0]
    pk = [0]
    ps.pop()
    pe.pop()
    pk.pop()
    for a in range(len(starts)):
        n_split = max(1, int(math.ceil((ends[a] - starts[a]) / _PIECE_MAX)))
        w = (ends[a] - starts[a]) / n_split
        for q in range(n_split):
            ps.append(starts[a] + q * w)
            pe.append(starts[a] + (q + 1) * w)
            pk.append(which[a])
    total = 0.0
    for q in range(len(ps)):
        total += _gauss_piece(ps[q], pe[q], pk[q], frame, mixture)[0]
    budget = rtol * max(total, 1e-300) / (2.0 * math.pi)
    mass = mx = my = sec = 0.0
    for _ in range(100000):
        if len(ps) == 0:
            break
        s, e, k = ps.pop(), pe.pop(), pk.pop()
        m0, err, m_x, m_y, se = _gauss_piece(s, e, k, frame, mixture)
        if err <= budget * (e - s) or e - s <= 1e-10:
            mass += m0
            mx += m_x
            my += m_y
            sec += se
        else:
            mid = 0.5 * (s + e)
            ps.append(s)
            pe.append(mid)
            pk.append(k)
            ps.append(mid)
            pe.append(e)
            pk.append(k)
    return mass, mx, my, sec
