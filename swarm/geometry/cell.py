"""The public cell API: input checks, the ``Cell`` result, its boundary and its polygon.

The tracing itself (compiled) is in ``tracing``; docs/geometry.md states the method and bounds.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, TypeAlias

import numpy as np
import shapely
from numpy.typing import ArrayLike

from ..arrays import FloatArray, IntArray
from . import tracing
from .workspace import Workspace

if TYPE_CHECKING:
    from typing_extensions import TypeIs

    from .density import GaussianMixture, RasterDensity, UniformDensity

#: A density phi under which cell moments are taken (``swarm.geometry.density``); None in the
#: functions that take one means phi = 1. For annotations only: ``density`` imports this module,
#: so the alias is spelt as a string here.
Density: TypeAlias = "UniformDensity | GaussianMixture | RasterDensity"

#: Rays cast on the first pass around the pole.
N_RAYS = 16
#: Neighbours kept before pruning tests (nearest first); with fewer agents all are used.
N_NEAREST = 12
#: Relative tolerance of the Gauss-Kronrod error estimate of the area, per cell.
QUAD_RTOL = 1e-10
#: Hausdorff tolerance (m) of the default inscribed polygon ``Cell.polygon``.
POLYGON_TOL = 1e-4
_ANGLE_OFFSET = 0.123456789  # keeps the first rays off axis-aligned degeneracies


class Boundary:
    """The exact boundary of a non-empty cell: arcs [starts, ends] (rad, seen from ``pole``).

    ``cons``/``n_pairs``/``site`` are the constraint rows of ``constraints``; arc a lies on
    constraint ``which[a]`` (a pairwise region if < n_pairs, else a workspace edge); ``js``
    the indices of the pairwise rows' agents; ``scale`` the workspace diameter (m). The arrays
    are views of the ``tracing.pack``-ed kernel result ``fl``, ``it``, made when first read.
    """

    __slots__ = ("_fl", "_it", "scale", "n_pairs", "from_site")

    def __init__(self, fl: FloatArray, it: IntArray, scale: float) -> None:
        self._fl, self._it, self.scale = fl, it, scale
        self.n_pairs, self.from_site = int(it[1]), bool(it[2])

    @property
    def cons(self) -> FloatArray:
        return self._fl[11 + 2 * self._it[4]:].reshape(-1, 4)

    @property
    def site(self) -> FloatArray:
        return self._fl[7:11]

    @property
    def pole(self) -> FloatArray:
        return self._fl[3:5]

    @property
    def starts(self) -> FloatArray:
        return self._fl[11:11 + self._it[4]]

    @property
    def ends(self) -> FloatArray:
        n_a = self._it[4]
        return self._fl[11 + n_a:11 + 2 * n_a]

    @property
    def js(self) -> IntArray:
        return self._it[7:7 + self._it[5]]

    @property
    def which(self) -> IntArray:
        n_j = self._it[5]
        return self._it[7 + n_j:7 + n_j + self._it[4]]

    @property
    def t_cap(self) -> float:
        """Cap on exit distances used by the kernels (m): beyond any point of the workspace."""
        return 4.0 * self.scale

    def radius(self, phi: ArrayLike, which: ArrayLike) -> FloatArray:
        """rho (m) at angles ``phi`` on the arcs of constraints ``which`` (same shape)."""
        phi = np.asarray(phi, dtype=float)
        flat = tracing.radii_on(self.cons, self.n_pairs, self.site, self.pole[0], self.pole[1],
                                self.from_site, self.t_cap, phi.ravel(),
                                np.asarray(which, dtype=np.int64).ravel())
        return flat.reshape(phi.shape)


@dataclass(frozen=True)
class Moments:
    """Mass (m^2 times density), centroid (m) and second moment about p_i of a cell region."""

    mass: float
    centroid: FloatArray
    second: float


@dataclass(eq=False, slots=True)
class Cell:
    """Cell V_i of robot ``index``: the points of S guaranteed closer to i in power distance.

    ``area`` (m^2), ``centroid`` (m, uniform density, NaN when empty) and ``second`` (the
    integral of |q - p_i|^2 over the cell, m^4) are computed exactly up to the quadrature
    tolerance; ``polygon`` is an inscribed polygon within ``POLYGON_TOL`` of the boundary.
    """

    index: int
    site: FloatArray
    weight: float
    area: float
    centroid: FloatArray
    second: float
    neighbors: IntArray
    boundary: Boundary | None
    quad_error: float = 0.0
    _polygons: dict[float, shapely.Polygon] | None = field(default=None, repr=False)

    @property
    def is_empty(self) -> bool:
        return self.boundary is None

    @property
    def polygon(self) -> shapely.Polygon:
        """Inscribed polygon within ``POLYGON_TOL`` m of the exact boundary (empty if empty)."""
        return self.boundary_polygon(POLYGON_TOL)

    def boundary_polygon(self, tol: float) -> shapely.Polygon:
        """Inscribed polygon whose Hausdorff distance to the cell is at most ``tol`` (m)."""
        if not (tol > 0 and np.isfinite(tol)):
            raise ValueError(f"tol: must be a positive finite length, got {tol!r}")
        if self._polygons is None:
            self._polygons = {}
        if tol not in self._polygons:
            if self.boundary is None:
                self._polygons[tol] = shapely.Polygon()
            else:
                self._polygons[tol] = shapely.Polygon(self.boundary_points(tol))
        return self._polygons[tol]

    def boundary_points(self, tol: float) -> FloatArray:
        """Points (m, CCW) on the exact boundary whose polygon is within ``tol`` m of the cell."""
        if not (tol > 0 and np.isfinite(tol)):
            raise ValueError(f"tol: must be a positive finite length, got {tol!r}")
        if self.boundary is None:
            return np.empty((0, 2))
        return boundary_points(self.boundary, tol)

    @property
    def vertices(self) -> FloatArray:
        """Corner points (m) of the cell boundary where the bounding constraint changes."""
        if self.boundary is None or len(self.boundary.which) < 2:
            return np.empty((0, 2))
        b = self.boundary
        phi = b.ends
        rho = b.radius(phi, b.which)
        corners: FloatArray = b.pole + rho[:, None] * np.column_stack([np.cos(phi), np.sin(phi)])
        return corners

    def moments(self, density: Density | None = None) -> Moments:
        """Mass, mass centroid and second moment about p_i under ``density`` (None: uniform)."""
        if density is None or _is_uniform(density):
            scale = 1.0 if density is None else density.level
            return Moments(scale * self.area, self.centroid.copy(), scale * self.second)
        if self.boundary is None:
            return Moments(0.0, np.full(2, np.nan), 0.0)
        return density.cell_moments(self)

    def mass(self, density: Density | None = None) -> float:
        """Mass M_V of eq. 6 under ``density`` (None: uniform, the area)."""
        return self.moments(density).mass

    def mass_centroid(self, density: Density | None = None) -> FloatArray:
        """Centroid C_V of eq. 5 under ``density`` (m); NaN when the mass is zero."""
        return self.moments(density).centroid


def _is_uniform(density: Density) -> TypeIs[UniformDensity]:
    """Whether ``density`` is constant (``is_uniform``): its moments come with the cell."""
    return bool(getattr(density, "is_uniform", False))


# ----------------------------------------------------------------------------------------------
# Input checking


def _as_config(i: int | None, positions: ArrayLike, radii: ArrayLike, weights: ArrayLike,
               ws: Workspace) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Arrays of a configuration with their shapes checked; numbers are checked in the kernel."""
    if not isinstance(ws, Workspace):
        raise ValueError(f"ws: expected a Workspace, got {type(ws).__name__}")
    p = _array("positions", positions)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) == 0:
        raise ValueError(f"positions: expected shape (n, 2) with n >= 1, got {p.shape}")
    n = len(p)
    r = _array("radii", radii)
    w = _array("weights", weights)
    if r.shape != (n,):
        raise ValueError(f"radii: expected shape ({n},), got {r.shape}")
    if w.shape != (n,):
        raise ValueError(f"weights: expected shape ({n},), got {w.shape}")
    if i is not None:
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
            raise ValueError(f"i: expected an integer index, got {i!r}")
        if not 0 <= i < n:
            raise ValueError(f"i: index {i} out of range for {n} agents")
    return p, r, w


def _array(name: str, values: ArrayLike) -> FloatArray:
    if type(values) is np.ndarray and values.dtype == np.float64:
        return values
    try:
        return np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: not an array of numbers") from None


_BAD_INPUT = {
    tracing.BAD_POSITIONS: "positions: contain NaN or infinite values",
    tracing.BAD_RADII: "radii: must be finite and >= 0",
    tracing.BAD_WEIGHTS: "weights: contain NaN or infinite values",
}


# ----------------------------------------------------------------------------------------------
# Construction


def gpvd_cell(i: int, positions: ArrayLike, radii: ArrayLike, weights: ArrayLike, ws: Workspace, *,
              hint: ArrayLike | None = None) -> Cell:
    """Guaranteed power Voronoi cell of robot ``i`` (paper eq. 1, guaranteed distance).

    positions (n, 2) m, radii (n,) m >= 0 (uncertainty radii r_j), weights (n,) m^2. ``hint``:
    indices likely to bound the cell (its neighbours a moment ago) to start the neighbour search
    from; the result does not depend on it, only the time taken. Bad input raises ValueError
    naming the argument.
    """
    p, r, w = _as_config(i, positions, radii, weights, ws)
    return build_cell(int(i), p, r, w, ws, hint)


def gpvd_cells(positions: ArrayLike, radii: ArrayLike, weights: ArrayLike, ws: Workspace) -> list[Cell]:
    """All n cells of a configuration (see ``gpvd_cell``)."""
    p, r, w = _as_config(None, positions, radii, weights, ws)
    return [build_cell(i, p, r, w, ws) for i in range(len(p))]


_NO_HINT = np.empty(0, dtype=np.int64)


def build_cell(i: int, p: FloatArray, r: FloatArray, w: FloatArray, ws: Workspace,
               hint: ArrayLike | None = None) -> Cell:
    """``gpvd_cell`` on arrays whose shapes were checked (numbers are checked by the kernel)."""
    hint = _NO_HINT if hint is None else np.asarray(hint, dtype=np.int64).ravel()
    fl, it = tracing.build_packed(i, p, r, w, ws.edge_rows, ws.vertices, ws.diameter, N_RAYS,
                                  N_NEAREST, _ANGLE_OFFSET, QUAD_RTOL, hint)
    return unpack(i, float(w[i]), fl, it, ws)


def build_settings(ws: Workspace) -> tuple[FloatArray, FloatArray, float, int, int, float, float]:
    """The arguments that follow (i, p, r, w) in ``tracing.build`` for workspace ``ws`` (minus
    the hint): for compiled callers that trace cells themselves."""
    return (ws.edge_rows, ws.vertices, ws.diameter, N_RAYS, N_NEAREST, _ANGLE_OFFSET,
            QUAD_RTOL)


def unpack(i: int, w_i: float, fl: FloatArray, it: IntArray, ws: Workspace) -> Cell:
    """The ``Cell`` of a ``tracing.pack``-ed result (cell i, weight w_i m^2); its arrays are
    views of ``fl`` and ``it``. Bad input numbers raise ValueError naming the argument."""
    status, n_a, n_j, n_n = int(it[0]), int(it[4]), int(it[5]), int(it[6])
    a = 7 + n_j + n_a  # the neighbours follow js and which (one arc per start angle)
    neighbors = it[a:a + n_n]
    if status != tracing.OK:
        if status in _BAD_INPUT:
            raise ValueError(_BAD_INPUT[status])
        return Cell(i, fl[7:9], w_i, 0.0, fl[5:7], 0.0, neighbors, None)
    return Cell(i, fl[7:9], float(fl[10]), float(fl[0]), fl[5:7], float(fl[1]), neighbors,
                Boundary(fl, it, ws.diameter), float(fl[2]))


def boundary_points(b: Boundary, tol: float) -> FloatArray:
    """Points (m) on the exact boundary, CCW, whose polygon is within ``tol`` of the cell
    (``tracing.polygon_points``: a rigorous apex-triangle bound per chord)."""
    return tracing.polygon_points(b.cons, b.n_pairs, b.site, b.pole[0], b.pole[1], b.from_site,
                                  b.t_cap, b.starts, b.ends, b.which, float(tol))
