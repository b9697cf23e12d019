"""Array type aliases shared by the typed modules (annotations only, no runtime behaviour).

``FloatArray`` holds float64 values (coordinates in m, angles in rad, weights, moments),
``IntArray`` int64 indices and counts, ``BoolArray`` masks; their shapes are not part of the type,
docstrings state them. The compiled kernels' array arguments also carry their element type and
number of dimensions (``FloatVector``, ``FloatMatrix``, ``IntVector``, C-contiguous), which the
ahead-of-time build reads from the annotations (``swarm.kernels``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, TypeAlias

import numpy as np
from numpy.typing import NDArray

__all__ = ["ArrayType", "BoolArray", "FloatArray", "FloatMatrix", "FloatVector", "IntArray", "IntVector"]

FloatArray: TypeAlias = NDArray[np.float64]
IntArray: TypeAlias = NDArray[np.int64]
BoolArray: TypeAlias = NDArray[np.bool_]


@dataclass(frozen=True)
class ArrayType:
    """Annotation metadata of an exported kernel's array argument: C-contiguous, element type
    ``code`` ("f8" float64, "i8" int64, "b1" bool), ``ndim`` dimensions."""

    code: str
    ndim: int


#: Array arguments of the kernels (C-contiguous): float64 of one and two dimensions, int64 of one.
FloatVector: TypeAlias = Annotated[NDArray[np.float64], ArrayType("f8", 1)]
FloatMatrix: TypeAlias = Annotated[NDArray[np.float64], ArrayType("f8", 2)]
IntVector: TypeAlias = Annotated[NDArray[np.int64], ArrayType("i8", 1)]
