"""Guaranteed power Voronoi cells, their moments under a density, and the coverage cost.

Pure computation (numpy, numba kernels, shapely for output polygons), no I/O. See
docs/geometry.md for the method and its error bounds.
"""

from .cell import Boundary, Cell, Density, Moments, build_cell, gpvd_cell, gpvd_cells
from .coverage import NeutralRegion, coverage_cost, neutral_region, region_ratios, workspace_mass
from .density import GaussianMixture, RasterDensity, UniformDensity
from .locality import (
    cell_locality_radius,
    cell_reach,
    cut_radius,
    cut_workspace,
    locality_radius,
    workspace_reach,
)
from .workspace import Workspace

__all__ = [
    "Boundary", "Cell", "Density", "GaussianMixture", "Moments", "NeutralRegion", "RasterDensity",
    "UniformDensity", "Workspace", "build_cell", "cell_locality_radius", "cell_reach",
    "coverage_cost", "cut_radius", "cut_workspace", "gpvd_cell", "gpvd_cells", "locality_radius", "neutral_region",
    "region_ratios", "workspace_mass", "workspace_reach",
]
