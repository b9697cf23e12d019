"""Whole-configuration quantities: coverage cost H (eqs. 2-3, 7), region ratios, neutral region."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import ArrayLike

from ..arrays import FloatArray
from .cell import Cell, Density, build_cell, gpvd_cells
from .workspace import Workspace


@dataclass(frozen=True)
class NeutralRegion:
    """The points of S that no cell claims (GPVD cells do not tile S)."""

    area: float  # m^2, exact up to the cells' quadrature tolerance
    ratio: float  # area / area(S)
    polygon: shapely.Geometry  # S minus the cells' inscribed polygons


def coverage_cost(positions: ArrayLike, radii: ArrayLike, weights: ArrayLike, ws: Workspace,
                  density: Density | None = None, cells: Sequence[Cell] | None = None) -> float:
    """H of eq. 7 with l(d) = d^2: sum_i int_{V_i} (|q - p_i|^2 - w_i) phi(q) dq (m^4 phi).

    ``density`` None means phi = 1. Pass ``cells`` to reuse cells already computed for the same
    configuration.
    """
    if cells is None:
        cells = gpvd_cells(positions, radii, weights, ws)
    total = 0.0
    for c in cells:
        if c.is_empty:
            continue
        m = c.moments(density)
        total += m.second - c.weight * m.mass
    return float(total)


def workspace_mass(ws: Workspace, density: Density | None = None) -> float:
    """Mass of S under ``density`` (its area when None)."""
    whole = build_cell(0, ws.centroid[None, :].copy(), np.zeros(1), np.zeros(1), ws)
    return whole.mass(density)


def region_ratios(positions: ArrayLike, radii: ArrayLike, weights: ArrayLike, ws: Workspace,
                  density: Density | None = None, cells: Sequence[Cell] | None = None) -> FloatArray:
    """Mass of each V_i over the mass of S (area ratios when ``density`` is None)."""
    if cells is None:
        cells = gpvd_cells(positions, radii, weights, ws)
    total = ws.area if density is None else workspace_mass(ws, density)
    return np.array([c.mass(density) / total for c in cells])


def neutral_region(positions: ArrayLike, radii: ArrayLike, weights: ArrayLike, ws: Workspace,
                   cells: Sequence[Cell] | None = None) -> NeutralRegion:
    """The part of S outside every cell: its area, its share of S and a polygon of it."""
    if cells is None:
        cells = gpvd_cells(positions, radii, weights, ws)
    area = max(ws.area - sum(c.area for c in cells), 0.0)
    polys = [c.polygon for c in cells if not c.is_empty]
    rest = ws.polygon.difference(shapely.union_all(polys)) if polys else ws.polygon
    return NeutralRegion(float(area), float(area / ws.area), rest)
