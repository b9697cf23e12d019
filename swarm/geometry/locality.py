"""The certified locality bound D_i: beyond it no generator can bound cell i.

Pure computation on a cell or on numbers; docs/geometry.md ("Locality") derives it. For cell
i = {q in S : (|q - p_i| + r_i)^2 - w_i <= max(|q - p_j| - r_j, 0)^2 - w_j for all j != i}
(eq. 1, guaranteed form), computed from any subset of the generators, with R_i an upper bound of
|q - p_i| over that cell and every other robot's radius at most r_max and weight at most w_max:

    D_i = R_i + r_max + sqrt(max(0, (R_i + r_i)^2 - w_i + w_max))

A generator j with |p_j - p_i| > D_i satisfies its constraint on the whole disk of radius R_i
around p_i, hence on the cell: adding it changes nothing. So if every generator within D_i was
among the subset, the subset's cell is the cell of the whole fleet. An empty cell computed from a
subset is empty for the whole fleet too (more generators only add constraints). The same formula
with r = 0 certifies the power cell, and with r = w = 0 (D = 2 R) the ordinary Voronoi cell
(Cortes, Martinez, Bullo 2005): the two fallbacks of an empty cell in ``swarm.agent``.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from numpy.typing import ArrayLike

from ..arrays import FloatMatrix, FloatVector, IntVector
from ..kernels import njit
from .cell import Cell
from .constraints import exit_distance
from .tracing import apex, is_straight
from .workspace import Workspace

#: Largest angle (rad, seen from the pole) of one piece of a curved arc in ``arc_reach``.
REACH_PIECE = math.pi / 16.0
#: Widths of the outer chords tried per piece (each a quarter of the last) before giving up.
REACH_TRIES = 6


def locality_radius(reach: float, r_i: float, w_i: float, r_max: float, w_max: float) -> float:
    """D_i (m) for a cell within ``reach`` m of p_i, own radius r_i (m) and weight w_i (m^2),
    the others' radii at most r_max (m) and weights at most w_max (m^2).

    A generator farther than D_i from p_i cannot bound the cell (module docstring). Bad numbers
    (negative or non-finite reach or radii, non-finite weights) raise ValueError naming them.
    """
    for name, value in (("reach", reach), ("r_i", r_i), ("r_max", r_max)):
        if not (math.isfinite(value) and value >= 0.0):
            raise ValueError(f"{name}: must be finite and >= 0, got {value!r}")
    for name, value in (("w_i", w_i), ("w_max", w_max)):
        if not math.isfinite(value):
            raise ValueError(f"{name}: must be finite, got {value!r}")
    return reach + r_max + math.sqrt(max(0.0, (reach + r_i) ** 2 - w_i + w_max))


def cell_reach(cell: Cell) -> float:
    """An upper bound (m) of |q - p_i| over the cell, curved arcs included; 0 when empty
    (``arc_reach`` on the cell's exact boundary)."""
    b = cell.boundary
    if b is None:
        return 0.0
    return arc_reach(b.cons, b.n_pairs, b.site, float(b.pole[0]), float(b.pole[1]), b.from_site,
                     b.t_cap, b.starts, b.ends, b.which)


@njit(cache=True, export=True)
def arc_reach(cons: FloatMatrix, n_pairs: int, site: FloatVector, px: float, py: float,
              from_site: bool, t_cap: float, starts: FloatVector, ends: FloatVector,
              which: IntVector) -> float:
    """Upper bound (m) of the distance from p_i = site[:2] to the cell whose boundary arcs are
    [starts, ends] on constraints ``which`` (rad around the pole (px, py); ``cell.Boundary``).

    Straight arcs: their end points. Curved arcs, cut into pieces of at most ``REACH_PIECE``:
    the piece lies in the triangle on its chord whose other sides extend the chords to the same
    constraint's boundary one piece-width before and after (``tracing.apex``; convexity), and
    the distance to p_i, being convex, is largest at a corner of it. inf when a triangle does
    not close (the bound then says nothing).
    """
    xi, yi = site[0], site[1]
    best = 0.0
    for arc in range(len(which)):
        a = which[arc]
        s0, e0 = starts[arc], ends[arc]
        n_p = 1 if is_straight(a, n_pairs, cons, site) else max(
            1, int(math.ceil((e0 - s0) / REACH_PIECE)))
        h = (e0 - s0) / n_p
        for q in range(n_p):
            pa, pb = s0 + q * h, s0 + (q + 1) * h
            ra = exit_distance(a, n_pairs, cons, site, px, py, from_site, math.cos(pa),
                               math.sin(pa), t_cap)
            rb = exit_distance(a, n_pairs, cons, site, px, py, from_site, math.cos(pb),
                               math.sin(pb), t_cap)
            x1, y1 = px + ra * math.cos(pa), py + ra * math.sin(pa)
            x2, y2 = px + rb * math.cos(pb), py + rb * math.sin(pb)
            best = max(best, math.hypot(x1 - xi, y1 - yi), math.hypot(x2 - xi, y2 - yi))
            if n_p == 1 and is_straight(a, n_pairs, cons, site):
                continue
            # The outer chords may be any width: narrower ones where the constraint's own
            # region is unbounded one piece-width away, or the triangle does not close.
            closed = False
            w = h
            for _ in range(REACH_TRIES):
                p0, p3 = pa - w, pb + w
                t0 = exit_distance(a, n_pairs, cons, site, px, py, from_site, math.cos(p0),
                                   math.sin(p0), t_cap)
                t3 = exit_distance(a, n_pairs, cons, site, px, py, from_site, math.cos(p3),
                                   math.sin(p3), t_cap)
                if t0 < t_cap and t3 < t_cap:
                    ok, ax, ay, _ = apex(px + t0 * math.cos(p0), py + t0 * math.sin(p0), x1, y1,
                                         x2, y2, px + t3 * math.cos(p3), py + t3 * math.sin(p3))
                    if ok:
                        best = max(best, math.hypot(ax - xi, ay - yi))
                        closed = True
                        break
                w *= 0.25
            if not closed:
                return math.inf
    return best


def cell_locality_radius(cell: Cell, r_i: float, r_max: float, w_max: float) -> float:
    """D_i (m) of a computed cell (``locality_radius`` of its ``cell_reach``): generators
    farther than this from p_i cannot bound it (inf if its reach has no bound). r_i (m) is the
    radius the cell was computed with; 0 for an empty cell, which no generator can make
    non-empty."""
    reach = cell_reach(cell)
    if cell.is_empty:
        return 0.0
    if not math.isfinite(reach):  # no bound on the cell: every generator may matter
        return math.inf
    return locality_radius(reach, r_i, cell.weight, r_max, w_max)


#: Sides of the regular polygon inscribed in the disk of the limited-range cut
#: (``cut_workspace``): its inradius is cos(pi / CUT_SIDES) = 99.88 % of the disk's radius.
CUT_SIDES = 64


def cut_radius(heard: float, r_i: float, w_i: float, r_max: float, w_max: float) -> float:
    """The largest rho (m) with ``locality_radius(rho, r_i, w_i, r_max, w_max) <= heard``: a
    cell cut to the disk of radius rho about p_i is bounded by no generator farther than
    ``heard`` m (docs/geometry.md, "The limited-range cut"); 0 when no rho > 0 is.

    With r = w = 0 this is heard / 2, the r-limited cell of Cortes, Martinez and Bullo (2005).
    Closed form: with H' = heard - r_max and c = w_max - w_i, the condition is rho <= H' and
    (rho + r_i)^2 + c <= (H' - rho)^2, i.e. rho <= (H'^2 - r_i^2 - c) / (2 (H' + r_i))."""
    for name, value in (("heard", heard), ("r_i", r_i), ("r_max", r_max)):
        if not (value >= 0.0 and not math.isnan(value)):
            raise ValueError(f"{name}: must be >= 0, got {value!r}")
    for name, value in (("w_i", w_i), ("w_max", w_max)):
        if not math.isfinite(value):
            raise ValueError(f"{name}: must be finite, got {value!r}")
    if not math.isfinite(heard):
        return math.inf
    h = heard - r_max
    if h <= 0.0:
        return 0.0
    rho = min(h, (h * h - r_i * r_i - (w_max - w_i)) / (2.0 * (h + r_i)))
    if rho <= 0.0:
        return 0.0
    # Rounding: shrink by a hair so that the bound of the cut cell stays at most ``heard``.
    return rho * (1.0 - 1e-9)


def cut_workspace(ws: Workspace, point: ArrayLike, rho: float) -> Workspace | None:
    """S cut to the regular ``CUT_SIDES``-gon inscribed in the disk of radius rho (m) about
    ``point`` (m): a convex workspace inside that disk, whose cells are the limited-range cells
    of docs/geometry.md; None when the cut is empty or degenerate (P farther than rho from S).
    Workspaces with obstacles are refused (ValueError): the cut is derived for Euclidean cells."""
    if ws.has_obstacles:
        raise ValueError("cut_workspace: a workspace with obstacles has no limited-range cut")
    if not (math.isfinite(rho) and rho > 0.0):
        raise ValueError(f"rho: must be finite and > 0, got {rho!r}")
    px, py = (float(v) for v in np.asarray(point, dtype=float).reshape(2))
    if not (math.isfinite(px) and math.isfinite(py)):
        raise ValueError(f"point: must be finite, got {point!r}")
    a = np.arange(CUT_SIDES) * (2.0 * math.pi / CUT_SIDES)
    disk = shapely.Polygon(np.column_stack([px + rho * np.cos(a), py + rho * np.sin(a)]))
    cut = shapely.Polygon(ws.vertices).intersection(disk)
    if not isinstance(cut, shapely.Polygon) or cut.is_empty or cut.area <= 1e-12 * rho * rho:
        return None
    try:
        return Workspace(np.asarray(cut.exterior.coords)[:-1])
    except ValueError:  # a sliver shapely rounded to a non-convex or flat polygon
        return None


def workspace_reach(ws: Workspace, point: ArrayLike) -> float:
    """The largest distance (m) from ``point`` to ``ws`` (a convex polygon: at a vertex); an
    upper bound of the reach of any cell computed in ``ws``."""
    v, p = ws.vertices, np.asarray(point, dtype=float).reshape(2)
    return float(np.max(np.hypot(v[:, 0] - p[0], v[:, 1] - p[1])))
