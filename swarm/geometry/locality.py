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

from .cell import Cell

#: Hausdorff tolerance (m) of the polygon from which a cell's reach is bounded: the bound
#: exceeds the exact farthest distance by at most this much.
REACH_TOL = 1e-2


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


def cell_reach(cell: Cell, tol: float = REACH_TOL) -> float:
    """An upper bound (m) of |q - p_i| over the cell, curved arcs included; 0 when empty.

    The farthest vertex of the inscribed polygon within ``tol`` m of the exact boundary
    (``Cell.boundary_points``, a rigorous Hausdorff bound), plus ``tol``: every cell point is
    within ``tol`` of the polygon, whose farthest point from p_i is a vertex.
    """
    if cell.is_empty:
        return 0.0
    pts = cell.boundary_points(tol)
    return float(np.max(np.hypot(pts[:, 0] - cell.site[0], pts[:, 1] - cell.site[1]))) + tol


def cell_locality_radius(cell: Cell, r_i: float, r_max: float, w_max: float,
                         tol: float = REACH_TOL) -> float:
    """D_i (m) of a computed cell (``locality_radius`` of its ``cell_reach``): generators
    farther than this from p_i cannot bound it. r_i (m) is the radius the cell was computed
    with; 0 for an empty cell, which no generator can make non-empty."""
    if cell.is_empty:
        return 0.0
    return locality_radius(cell_reach(cell, tol), r_i, cell.weight, r_max, w_max)
