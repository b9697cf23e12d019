"""Array type aliases shared by the typed modules (annotations only, no runtime behaviour).

``FloatArray`` holds float64 values (coordinates in m, angles in rad, weights, moments),
``IntArray`` int64 indices and counts, ``BoolArray`` masks. Shapes are not part of the type;
docstrings state them.
"""

from __future__ import annotations

from typing import TypeAlias

import numpy as np
from numpy.typing import NDArray

__all__ = ["BoolArray", "FloatArray", "IntArray"]

FloatArray: TypeAlias = NDArray[np.float64]
IntArray: TypeAlias = NDArray[np.int64]
BoolArray: TypeAlias = NDArray[np.bool_]
