"""Guaranteed power Voronoi cells, their moments under a density, and the coverage cost.

Pure numpy/shapely computation, no I/O. See docs/geometry.md for the method and its error bounds.
"""

from .cell import Cell, Moments, gpvd_cell, gpvd_cells
from .workspace import Workspace

__all__ = ["Cell", "Moments", "Workspace", "gpvd_cell", "gpvd_cells"]
