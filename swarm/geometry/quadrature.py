"""Gauss-Kronrod (7, 15) rule on [-1, 1], used for every integral along a cell boundary arc.

The 15-point Kronrod rule gives the value, and its difference from the embedded 7-point Gauss
rule is the error estimate that drives adaptive subdivision (as in QUADPACK's QK15).
"""

from __future__ import annotations

import numpy as np

from ..arrays import FloatArray

_XK_HALF = np.array([
    0.991455371120812639206854697526329, 0.949107912342758524526189684047851,
    0.864864423359769072789712788640926, 0.741531185599394439863864773280788,
    0.586087235467691130294144845693013, 0.405845151377397166906606412076961,
    0.207784955007898467600689403773245, 0.0,
])
_WK_HALF = np.array([
    0.022935322010529224963732008058970, 0.063092092629978553290700663189204,
    0.104790010322250183839876322541518, 0.140653259715525918745189590510238,
    0.169004726639267902826583426598550, 0.190350578064785409913256402421014,
    0.204432940075298892414161999234649, 0.209482141084727828012999174891714,
])
_WG_ON_K = np.array([0.0, 0.129484966168869693270611432679082, 0.0,
                     0.279705391489276667901467771423780, 0.0,
                     0.381830050505118944950369775488975, 0.0,
                     0.417959183673469387755102040816327])

#: The 15 Kronrod nodes on [-1, 1], ascending.
NODES = np.concatenate([-_XK_HALF[:-1], _XK_HALF[::-1]])
#: Kronrod weights matching NODES.
WEIGHTS_K = np.concatenate([_WK_HALF[:-1], _WK_HALF[::-1]])
#: Gauss weights on the same nodes (zero where a node is Kronrod-only).
WEIGHTS_G = np.concatenate([_WG_ON_K[:-1], _WG_ON_K[::-1]])


def nodes_on(starts: FloatArray, ends: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Kronrod nodes mapped to each interval [starts[a], ends[a]] and half-widths (A,)."""
    half = 0.5 * (ends - starts)
    mid = 0.5 * (ends + starts)
    return mid[:, None] + half[:, None] * NODES[None, :], half
