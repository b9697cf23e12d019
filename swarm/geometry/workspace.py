"""The workspace S: a convex polygon in the plane (metres)."""

from __future__ import annotations

from functools import cached_property

import numpy as np
import shapely
from numpy.typing import ArrayLike

from ..arrays import BoolArray, FloatArray

_EPS_AREA = 1e-12


class Workspace:
    """A convex polygonal workspace S (paper section 2), vertices in metres.

    The vertices are stored counter-clockwise without repetition of the first one. Each edge k
    is also kept as the half-plane ``normals[k] . q <= offsets[k]`` (outward unit normals), which
    is what the cell computation uses.
    """

    def __init__(self, vertices: ArrayLike) -> None:
        try:
            v = np.asarray(vertices, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"vertices: not a sequence of (x, y) pairs ({exc})") from None
        if v.ndim != 2 or v.shape[1] != 2:
            raise ValueError(f"vertices: expected shape (m, 2), got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError("vertices: contain NaN or infinite values")
        if len(v) > 1 and np.allclose(v[0], v[-1]):
            v = v[:-1]
        # Drop repeated consecutive vertices.
        keep = np.linalg.norm(v - np.roll(v, 1, axis=0), axis=1) > 1e-12
        v = v[keep]
        if len(v) < 3:
            raise ValueError("vertices: a workspace needs at least 3 distinct vertices")
        area2 = _signed_area2(v)
        if abs(area2) <= 2 * _EPS_AREA * max(1.0, np.ptp(v, axis=0).max() ** 2):
            raise ValueError("vertices: degenerate workspace (zero area)")
        if area2 < 0:
            v = v[::-1].copy()
        edges = np.roll(v, -1, axis=0) - v
        cross = edges[:, 0] * np.roll(edges[:, 1], -1) - edges[:, 1] * np.roll(edges[:, 0], -1)
        scale = np.linalg.norm(edges, axis=1) * np.linalg.norm(np.roll(edges, -1, axis=0), axis=1)
        if np.any(cross < -1e-12 * scale):
            raise ValueError("vertices: the workspace polygon must be convex")
        # Remove collinear vertices (they would give zero-length arcs).
        collinear = np.abs(cross) <= 1e-12 * scale
        if np.any(collinear):
            v = v[np.roll(~collinear, 1)]
            edges = np.roll(v, -1, axis=0) - v
        self.vertices: FloatArray = v
        lengths = np.linalg.norm(edges, axis=1)
        self.normals: FloatArray = np.column_stack([edges[:, 1], -edges[:, 0]]) / lengths[:, None]
        self.offsets: FloatArray = np.einsum("ij,ij->i", self.normals, v)
        #: Edge rows (n_x, n_y, offset, 0) in the layout of ``constraints``.
        self.edge_rows: FloatArray = np.column_stack([self.normals, self.offsets,
                                                      np.zeros(len(self.offsets))])
        self.edge_rows.setflags(write=False)
        self.vertices.setflags(write=False)
        self.normals.setflags(write=False)
        self.offsets.setflags(write=False)

    @classmethod
    def rectangle(cls, xmin: float, ymin: float, xmax: float, ymax: float) -> Workspace:
        """Axis-aligned rectangle [xmin, xmax] x [ymin, ymax] (m)."""
        vals = {"xmin": xmin, "ymin": ymin, "xmax": xmax, "ymax": ymax}
        for name, val in vals.items():
            if not isinstance(val, (int, float, np.integer, np.floating)) or not np.isfinite(val):
                raise ValueError(f"{name}: must be a finite number, got {val!r}")
        if not xmax > xmin:
            raise ValueError(f"xmax: must exceed xmin ({xmax} <= {xmin})")
        if not ymax > ymin:
            raise ValueError(f"ymax: must exceed ymin ({ymax} <= {ymin})")
        return cls([(xmin, ymin), (xmax, ymin), (xmax, ymax), (xmin, ymax)])

    @cached_property
    def area(self) -> float:
        """Area of S (m^2)."""
        return 0.5 * _signed_area2(self.vertices)

    @cached_property
    def centroid(self) -> FloatArray:
        """Centroid of S under uniform density (m)."""
        v, w = self.vertices, np.roll(self.vertices, -1, axis=0)
        cross = v[:, 0] * w[:, 1] - w[:, 0] * v[:, 1]
        c: FloatArray = ((v + w) * cross[:, None]).sum(axis=0) / (6.0 * self.area)
        return c

    @cached_property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of S (m)."""
        lo, hi = self.vertices.min(axis=0), self.vertices.max(axis=0)
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])

    @cached_property
    def diameter(self) -> float:
        """Largest distance between two points of S (m)."""
        d = self.vertices[:, None, :] - self.vertices[None, :, :]
        return float(np.sqrt((d**2).sum(axis=2).max()))

    @cached_property
    def polygon(self) -> shapely.Polygon:
        """S as a shapely polygon."""
        return shapely.Polygon(self.vertices)

    def signed_distance(self, points: ArrayLike) -> FloatArray | np.float64:
        """Largest edge violation ``normals . q - offsets`` per point: <= 0 inside S (m).

        points (..., 2) m give shape (...): a scalar for one point (2,)."""
        q = np.asarray(points, dtype=float)
        d: FloatArray | np.float64 = (q @ self.normals.T - self.offsets).max(axis=-1)
        return d

    def contains(self, points: ArrayLike) -> BoolArray | np.bool_:
        """Boolean mask of the points (..., 2) that lie in S (boundary included); a scalar for
        one point."""
        return self.signed_distance(points) <= 1e-12 * max(1.0, self.diameter)

    def __repr__(self) -> str:
        return f"Workspace({self.vertices.tolist()!r})"


def _signed_area2(v: FloatArray) -> float:
    w = np.roll(v, -1, axis=0)
    return float(np.sum(v[:, 0] * w[:, 1] - w[:, 0] * v[:, 1]))
