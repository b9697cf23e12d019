"""Angles (rad): the one wrap into [-pi, pi), for the agent, the simulator and the drive layer.

Light on purpose: it imports no numeric kernels, no numba and no numpy, so that the bridge can
use it without loading the agent's kernels.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, overload

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

__all__ = ["wrap_angle"]


@overload
def wrap_angle(theta: float) -> float: ...


@overload
def wrap_angle(theta: NDArray[np.float64]) -> NDArray[np.float64]: ...


def wrap_angle(theta: Any) -> Any:
    """``theta`` (rad) wrapped into [-pi, pi): ``(theta + pi) mod 2 pi - pi``.

    A float gives a float, a numpy array an array, element by element (``%`` is ``np.mod``
    there, with the sign of the divisor as Python's). The simulator's compiled world kernel
    runs this same function under numba, with the same results.
    """
    return (theta + math.pi) % (2.0 * math.pi) - math.pi
