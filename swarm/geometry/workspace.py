"""The workspace S: a convex outer polygon in the plane (metres), optionally with obstacles (holes)."""

from __future__ import annotations

from collections.abc import Sequence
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

    ``obstacles``: polygons inside S that no robot may enter (tables, pillars, walls), each a
    vertex sequence ``(k, 2)`` or a shapely Polygon (which may have holes of its own, as the walls
    of a map do); they are clipped to S. The free space is S minus their union
    (``free_polygon``); ``free_space(r)`` is where a robot centre with body radius r may be.
    Without obstacles the workspace is the convex S of the paper and everything else is as before.
    """

    def __init__(self, vertices: ArrayLike,
                 obstacles: Sequence[ArrayLike | shapely.Polygon] = ()) -> None:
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
        #: The obstacles clipped to S (shapely Polygons, each of positive area), in input order.
        self.obstacles: tuple[shapely.Polygon, ...] = _obstacles(obstacles, shapely.Polygon(v))
        if self.obstacles and self.free_polygon.is_empty:
            raise ValueError("obstacles: cover the whole workspace (no free space)")

    @property
    def has_obstacles(self) -> bool:
        """Whether S has obstacles (holes): the free space is then non-convex."""
        return bool(self.obstacles)

    @cached_property
    def free_polygon(self) -> shapely.Geometry:
        """S minus the obstacles (a Polygon, or a MultiPolygon when they split S), m."""
        if not self.obstacles:
            return self.polygon
        return shapely.normalize(self.polygon.difference(shapely.union_all(self.obstacles)))

    @cached_property
    def obstacle_rings(self) -> tuple[FloatArray, ...]:
        """The rings (exteriors, then any holes) of the union of the obstacles, each (k, 2) m
        closed (last vertex = first): the lines that figures and scenes draw, and the edges the
        safety layer keeps clear of. Empty without obstacles."""
        rings: list[FloatArray] = []
        if self.obstacles:
            for poly in shapely.get_parts(shapely.union_all(self.obstacles)):
                for ring in [poly.exterior, *poly.interiors]:
                    xy = np.asarray(ring.coords, dtype=float)
                    xy.setflags(write=False)
                    rings.append(xy)
        return tuple(rings)

    def free_space(self, body_radius: float) -> shapely.Geometry:
        """Where the centre of a round body of radius ``body_radius`` (m) may be: S shrunk by it
        and every obstacle grown by it, with mitred corners.

        A mitred offset of a polygon contains its exact (rounded) offset, so the set returned is
        contained in the exact free space of the centre: conservative, and polygonal, which the
        geodesic cells need. Empty geometry when no place is wide enough.
        """
        r = float(body_radius)
        if not (r >= 0.0 and np.isfinite(r)):
            raise ValueError(f"body_radius: must be a finite length >= 0, got {body_radius!r}")
        cache = self.__dict__.setdefault("_free_space", {})
        if r not in cache:
            if r == 0.0:
                cache[r] = self.free_polygon
            else:
                inner = self.polygon.buffer(-r, join_style="mitre")
                if self.obstacles:
                    grown = shapely.union_all([o.buffer(r, join_style="mitre")
                                               for o in self.obstacles])
                    inner = inner.difference(grown)
                cache[r] = shapely.normalize(inner)
        return cache[r]

    def clearance(self, points: ArrayLike) -> FloatArray | np.float64:
        """Euclidean distance (m) from each point (..., 2) to the nearest obstacle or wall of S,
        negative (minus the distance to the free space) for a point outside the free space.

        For a body of radius r centred there, ``clearance - r`` is the true gap to the nearest
        obstacle or wall (exact: shapely distances to the polygons, not to a mitred offset)."""
        q = np.asarray(points, dtype=float)
        x, y = q[..., 0], q[..., 1]
        free = self.free_polygon
        d = shapely.distance(free.boundary, shapely.points(x, y))
        inside = shapely.contains_xy(free, x, y)
        out = np.where(inside, d, -d)
        if out.ndim == 0:
            return np.float64(out)
        res: FloatArray = np.asarray(out, dtype=float)
        return res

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
        """Boolean mask of the points (..., 2) that lie in S (boundary included) and in no
        obstacle's interior; a scalar for one point."""
        inside = self.signed_distance(points) <= 1e-12 * max(1.0, self.diameter)
        if not self.obstacles:
            return inside
        q = np.asarray(points, dtype=float)
        blocked = np.zeros(np.shape(inside), dtype=bool)
        for o in self.obstacles:
            blocked |= shapely.contains_xy(o, q[..., 0], q[..., 1])
        res = inside & ~blocked
        return np.bool_(res) if np.ndim(res) == 0 else res

    def __repr__(self) -> str:
        if not self.obstacles:
            return f"Workspace({self.vertices.tolist()!r})"
        return f"Workspace({self.vertices.tolist()!r}, obstacles={len(self.obstacles)})"


def _signed_area2(v: FloatArray) -> float:
    w = np.roll(v, -1, axis=0)
    return float(np.sum(v[:, 0] * w[:, 1] - w[:, 0] * v[:, 1]))


def _obstacles(values: Sequence[ArrayLike | shapely.Polygon], outer: shapely.Polygon
               ) -> tuple[shapely.Polygon, ...]:
    """The obstacles as valid shapely Polygons clipped to ``outer``; ValueError naming
    ``obstacles[k]`` for a bad one."""
    if isinstance(values, (str, bytes)) or not isinstance(values, Sequence):
        raise ValueError(f"obstacles: expected a sequence of polygons, got {type(values).__name__}")
    out: list[shapely.Polygon] = []
    for k, value in enumerate(values):
        key = f"obstacles[{k}]"
        if isinstance(value, shapely.Polygon):
            poly = value
        else:
            try:
                v = np.asarray(value, dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"{key}: not a sequence of (x, y) pairs") from None
            if v.ndim != 2 or v.shape[1] != 2:
                raise ValueError(f"{key}: expected shape (k, 2), got {v.shape}")
            if len(v) < 3:
                raise ValueError(f"{key}: a polygon needs at least 3 vertices, got {len(v)}")
            if not np.all(np.isfinite(v)):
                raise ValueError(f"{key}: empty, or contains NaN or infinite values")
            poly = shapely.Polygon(v)
        if poly.is_empty or not np.all(np.isfinite(shapely.get_coordinates(poly))):
            raise ValueError(f"{key}: empty, or contains NaN or infinite values")
        if poly.area <= _EPS_AREA:
            raise ValueError(f"{key}: degenerate polygon (zero area)")
        if not poly.is_valid:
            raise ValueError(f"{key}: not a simple polygon ({shapely.is_valid_reason(poly)})")
        clipped = poly.intersection(outer)
        if clipped.area <= _EPS_AREA:
            raise ValueError(f"{key}: lies outside the workspace polygon")
        parts = [g for g in shapely.get_parts(clipped) if isinstance(g, shapely.Polygon)
                 and g.area > _EPS_AREA]
        out.extend(shapely.normalize(g) for g in parts)
    return tuple(out)
