"""The agent's cell and target in a room with obstacles (pure; docs/estimation-and-control.md,
"Rooms with obstacles").

Two cell kinds, chosen by ``AgentParams.cells``:

* ``"geodesic"``: the guaranteed power cell of eq. 1 in the geodesic metric of the free space F
  (``swarm.geometry.geodesic``), and as target T_i = P_i + G_i, G_i the cell's geodesic
  gradient moment (1 / M_i) int g_i(q) e_i(q) phi(q) dq: u = Kp (T_i - P_i) = Kp G_i is the
  gradient descent of the geodesic cost (eq. 7 with l = g^2), which is eq. 9 (T = C) where the
  whole cell is visible from P_i.
* ``"clipped"``: the baseline raster tools use: the Euclidean cell of S clipped to F, its
  centroid as target (which may lie in an obstacle or behind a wall).

Either way the safety layer keeps the body out of the obstacles: their edges are wall rows
(``swarm.safety._obstacle_rows``) next to S's. ``RoomGeometry`` holds what a room needs once
(the visibility graph, the obstacle edges, the clipped boundary squares); ``room_cell``
computes a robot's own cell alone (``geodesic_cell``: the same numbers as the whole diagram's)
and memoises the last ones, so that robots computing the same configuration (the lockstep
world's fleet) compute it once.
"""

from __future__ import annotations

import math
import weakref
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely

from .arrays import FloatArray
from .geometry import Workspace
from .geometry.geodesic import FreeSpaceGraph, GeodesicCell, geodesic_cell, geodesic_cells

#: The cell kinds of a room (``AgentParams.cells``).
CELL_KINDS = ("geodesic", "clipped")
#: The agent's quadtree leaf, relative to the larger side of F's bounding box (8 cm in a 10 m
#: room): the motion needs the gradient moment, not the 1e-3 area of the reference tests.
AGENT_LEAF_FRACTION = 1.0 / 128
#: Cells kept by ``room_cell`` (a step's guaranteed, power and Voronoi fallbacks).
MEMO_SIZE = 6


class RoomGeometry:
    """What a workspace with obstacles gives every step: F's visibility graph (``graph``), the
    obstacles' edges (``ax, ay, bx, by``: their union's rings, m) and the agent's leaf (m)."""

    def __init__(self, ws: Workspace) -> None:
        if not ws.has_obstacles:
            raise ValueError("ws: has no obstacles (the convex cells of S apply)")
        self.ws = ws
        self.graph = FreeSpaceGraph(ws.free_polygon)
        rings = ws.obstacle_rings
        a = np.concatenate([r[:-1] for r in rings])
        b = np.concatenate([r[1:] for r in rings])
        self.ax, self.ay = np.ascontiguousarray(a[:, 0]), np.ascontiguousarray(a[:, 1])
        self.bx, self.by = np.ascontiguousarray(b[:, 0]), np.ascontiguousarray(b[:, 1])
        self.leaf = self.graph.size * AGENT_LEAF_FRACTION
        self.free = ws.free_polygon
        shapely.prepare(self.free)

    def into_free(self, points: FloatArray) -> FloatArray:
        """The points (n, 2) m, each outside F moved to its nearest point of F's boundary (a
        measured point may lie in an obstacle by up to its uncertainty)."""
        p = np.array(points, dtype=float).reshape(-1, 2)
        out = ~shapely.intersects_xy(self.free, p[:, 0], p[:, 1])
        if np.any(out):
            edge = self.free.boundary
            for k in np.nonzero(out)[0]:
                q = shapely.Point(p[k])
                p[k] = shapely.get_coordinates(edge.interpolate(edge.project(q)))[0]
        return p


_geometries: weakref.WeakKeyDictionary[Workspace, RoomGeometry] = weakref.WeakKeyDictionary()


def room_geometry(ws: Workspace) -> RoomGeometry:
    """The ``RoomGeometry`` of ``ws``, built once per workspace object."""
    geo = _geometries.get(ws)
    if geo is None:
        geo = _geometries[ws] = RoomGeometry(ws)
    return geo


def geodesic_diameter(ws: Workspace) -> float:
    """An upper bound (m) on the geodesic distance between two points of ws's free space F:
    2 D + max B, D the diameter of S and B the finite shortest-path lengths between F's reflex
    vertices (``FreeSpaceGraph.between``). A shortest path is straight (at most D) or bends at
    reflex vertices a, b only, its legs p-a and b-q straight (each at most D)."""
    between = room_geometry(ws).graph.between
    finite = between[np.isfinite(between)]
    return float(2.0 * ws.diameter + (finite.max() if finite.size else 0.0))


_memo: OrderedDict[tuple[Any, ...], tuple[FreeSpaceGraph, dict[int, GeodesicCell]]] = \
    OrderedDict()


def room_cell(geo: RoomGeometry, i: int, p: FloatArray, r: FloatArray, w: FloatArray,
              density: Callable[[FloatArray], Any] | None) -> GeodesicCell:
    """Cell i of ``geodesic_cells`` at the agent's leaf, memoised on the exact input (a pure
    function: the same arguments give the same cell). A robot asks for its own cell only, which
    is computed alone (``geodesic_cell``); when a second cell of the same configuration is asked
    for (the lockstep world's fleet), the whole diagram is computed once for the others. Both
    give the same numbers, bit for bit (tests/test_geodesic.py)."""
    key = (id(geo.graph), id(density), p.tobytes(), r.tobytes(), w.tobytes())
    hit = _memo.get(key)
    if hit is not None and hit[0] is geo.graph:
        _memo.move_to_end(key)
        known = hit[1]
        if i not in known:
            known.update(enumerate(geodesic_cells(p, r, w, geo.graph, density=density,
                                                  leaf=geo.leaf)))
        return known[i]
    cell = geodesic_cell(i, p, r, w, geo.graph, density=density, leaf=geo.leaf)
    _memo[key] = (geo.graph, {i: cell})
    while len(_memo) > MEMO_SIZE:
        _memo.popitem(last=False)
    return cell


@dataclass(frozen=True)
class Moments:
    """Mass (m^2 under phi) and second moment int |q - p|^2 phi dq (m^4) of a room cell."""

    mass: float
    second: float


@dataclass(frozen=True)
class RoomCell:
    """A robot's cell in a room, as the agent's result and the recordings use it: ``area``
    (m^2), ``mass`` and ``second`` (under the density it was computed with; ``second`` is
    int g_i^2 phi for a geodesic cell, int |q - p_i|^2 for a clipped one), ``centroid`` (m) and
    ``shape``: a shapely geometry (clipped) or the quadtree leaves (k, 3) (cx, cy, half side,
    m) of a geodesic cell, drawn by ``outline``. ``boundary`` is None: no traced boundary."""

    index: int
    site: FloatArray
    weight: float
    area: float
    second: float
    mass_value: float
    centroid: FloatArray
    shape: Any
    kind: str
    boundary: None = None

    @property
    def is_empty(self) -> bool:
        return self.area <= 0.0

    def mass(self, density: Any = None) -> float:
        """Mass (m^2), under the density the cell was computed with."""
        return self.mass_value

    def moments(self, density: Any = None) -> Moments:
        """Mass and second moment, under the density the cell was computed with."""
        return Moments(self.mass_value, self.second)

    def outline(self) -> shapely.Geometry:
        """The cell as a shapely geometry (a geodesic cell's: the union of its leaves)."""
        sq = self.shape
        if not isinstance(sq, np.ndarray):
            return sq
        if not len(sq):
            return shapely.Polygon()
        return shapely.union_all(shapely.box(
            sq[:, 0] - sq[:, 2], sq[:, 1] - sq[:, 2], sq[:, 0] + sq[:, 2], sq[:, 1] + sq[:, 2]))

    def boundary_points(self, tol: float = 0.0) -> FloatArray:
        """The outline's largest part's exterior (k, 2) m, without the closing vertex."""
        parts = [g for g in shapely.get_parts(self.outline()) if isinstance(g, shapely.Polygon)]
        if not parts:
            return np.empty((0, 2))
        big = max(parts, key=lambda g: g.area)
        xy: FloatArray = np.asarray(big.exterior.coords)[:-1]
        return xy


def geodesic_room_cell(cell: GeodesicCell, index: int) -> RoomCell:
    """The ``RoomCell`` of a geodesic cell (its shape: its leaves)."""
    return RoomCell(index, cell.site, cell.weight, cell.area, cell.second, cell.mass,
                    cell.mass_centroid, cell.squares, "geodesic")


def clipped_room_cell(polygon: shapely.Polygon, site: FloatArray, weight: float,
                      geo: RoomGeometry, index: int = 0) -> RoomCell:
    """The Euclidean cell ``polygon`` clipped to F (uniform density): area, centroid and
    int |q - site|^2 dq, exact (polygon moments)."""
    piece = shapely.intersection(polygon, geo.free)
    area = float(piece.area)
    if area <= 0.0:
        return RoomCell(index, site, weight, 0.0, 0.0, 0.0, np.full(2, np.nan), piece, "clipped")
    centroid = shapely.get_coordinates(piece.centroid)[0]
    return RoomCell(index, site, weight, area, _second_moment(piece, site), area, centroid,
                    piece, "clipped")


def _second_moment(geom: shapely.Geometry, p: FloatArray) -> float:
    """int over the (multi)polygon of |q - p|^2 dq (m^4): Green's theorem on every ring (holes
    clockwise after ``orient``)."""
    total = 0.0
    for poly in shapely.get_parts(geom):
        if not isinstance(poly, shapely.Polygon):
            continue
        poly = shapely.geometry.polygon.orient(poly, 1.0)
        for ring in [poly.exterior, *poly.interiors]:
            xy = np.asarray(ring.coords) - p
            x0, y0, x1, y1 = xy[:-1, 0], xy[:-1, 1], xy[1:, 0], xy[1:, 1]
            cross = x0 * y1 - x1 * y0
            ixx = (cross * (y0 * y0 + y0 * y1 + y1 * y1)).sum() / 12.0
            iyy = (cross * (x0 * x0 + x0 * x1 + x1 * x1)).sum() / 12.0
            total += ixx + iyy
    return float(total)


def target_of(cell: GeodesicCell) -> tuple[float, float]:
    """T_i = P_i + G_i (m): the point eq. 9 drives P toward in the geodesic metric; NaN for an
    empty cell."""
    g = cell.gradient
    if not (math.isfinite(g[0]) and math.isfinite(g[1])):
        return math.nan, math.nan
    return float(cell.site[0] + g[0]), float(cell.site[1] + g[1])


def room_partition(ws: Workspace, points: FloatArray, radii: FloatArray, weights: FloatArray,
                   kind: str = "geodesic",
                   density: Callable[[FloatArray], Any] | None = None) -> list[RoomCell]:
    """Every robot's cell of one configuration in a room, as an observer draws it: ``kind``
    "geodesic" (``room_cell``, the points moved into F first, as the agents do) or "clipped"
    (the Euclidean guaranteed power cells of S clipped to F, uniform density). points (n, 2) m,
    radii (n,) m, weights (n,) m^2; cell k is robot k's (index k)."""
    from .geometry import gpvd_cells

    if kind not in CELL_KINDS:
        raise ValueError(f"kind: expected one of {', '.join(CELL_KINDS)}, got {kind!r}")
    geo = room_geometry(ws)
    p = np.ascontiguousarray(np.asarray(points, dtype=float).reshape(-1, 2))
    r = np.ascontiguousarray(np.maximum(np.asarray(radii, dtype=float), 0.0))
    w = np.ascontiguousarray(np.asarray(weights, dtype=float))
    if kind == "geodesic":
        inside = np.ascontiguousarray(geo.into_free(p))
        return [geodesic_room_cell(room_cell(geo, k, inside, r, w, density), k)
                for k in range(len(p))]
    out = []
    for k, c in enumerate(gpvd_cells(p, r, w, ws)):
        if c.is_empty:
            out.append(RoomCell(k, p[k], float(w[k]), 0.0, 0.0, 0.0, np.full(2, np.nan),
                                shapely.Polygon(), "clipped"))
        else:
            out.append(clipped_room_cell(c.polygon, p[k], float(w[k]), geo, k))
    return out
