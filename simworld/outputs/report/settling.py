"""Settling times of a run (pure functions of the recorded time series).

A signal e(t) >= 0, sampled at times t_k, *settles* into a band b at the earliest sample time
t_k such that e(t_j) <= b for every j >= k (every component, when e has several). If the last
sample is outside the band the signal has not settled within the run (``None``). Definitions
used for the summary (docs/results.md, "Settling times"):

- estimate: e = |K_hat - K| / K per agent and axis, band ``ESTIMATE_BAND`` (2 %);
- position: e = |C_i - P_i| per agent (m), band max(``POSITION_BAND`` x max_i |C_i - P_i| at
  t = 0, ``POSITION_FLOOR_FACTOR`` x max_i r_i, ``POSITION_FLOOR_MIN_M``);
- weights: e = max_i delta_i - min_i delta_i (m^2), the disagreement whose vanishing is
  Corollary 1 (eq. 41), band max(``WEIGHTS_BAND`` x its peak over the run, ``WEIGHTS_FLOOR_M2``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ESTIMATE_BAND = 0.02
"""Relative band of |K_hat - K| / K."""

POSITION_BAND = 0.02
"""Band of |C - P| as a fraction of its initial fleet maximum."""

POSITION_FLOOR_FACTOR = 0.5
"""Floor of the position band as a fraction of the largest uncertainty radius r_i."""

POSITION_FLOOR_MIN_M = 0.01
"""Absolute floor of the position band (m), for fleets with r_i = 0."""

WEIGHTS_BAND = 0.02
"""Band of the delta disagreement as a fraction of its peak over the run."""

WEIGHTS_FLOOR_M2 = 1e-3
"""Absolute floor of the delta-disagreement band (m^2)."""


def settling_time(t: np.ndarray, error: np.ndarray, band: float | np.ndarray) -> float | None:
    """Earliest t_k (s) after which ``error`` (T, ...) stays <= ``band`` for every component.

    ``band`` is a scalar or broadcasts against ``error[k]``. Returns ``t[0]`` if the error is
    always inside and ``None`` if the last sample is outside (not settled). NaN counts as outside.
    """
    t = np.asarray(t, dtype=float)
    e = np.asarray(error, dtype=float)
    if t.ndim != 1 or len(t) == 0 or e.shape[:1] != t.shape:
        raise ValueError(f"error: first axis must match t {t.shape}, got {e.shape}")
    inside = np.less_equal(e, band)
    inside = inside.reshape(len(t), -1).all(axis=1)
    if not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    return float(t[0] if len(outside) == 0 else t[outside[-1] + 1])


def estimate_error(k_hat: np.ndarray, true_gain: np.ndarray) -> np.ndarray:
    """|K_hat - K| / K, (T, n, 2) from K_hat (T, n, 2) and the true K (n, 2)."""
    k = np.asarray(true_gain, dtype=float)
    return np.abs(np.asarray(k_hat, dtype=float) - k) / np.abs(k)


def delta_disagreement(deltas: np.ndarray) -> np.ndarray:
    """max_i delta_i - min_i delta_i per sample (T,), m^2."""
    d = np.asarray(deltas, dtype=float)
    return d.max(axis=1) - d.min(axis=1)


def position_band(position_error: np.ndarray, radii: np.ndarray) -> float:
    """Band of |C - P| (m): see the module docstring."""
    e0 = float(np.max(position_error[0])) if np.size(position_error[0]) else 0.0
    r = float(np.max(radii)) if np.size(radii) else 0.0
    return max(POSITION_BAND * e0, POSITION_FLOOR_FACTOR * r, POSITION_FLOOR_MIN_M)


def weights_band(deltas: np.ndarray) -> float:
    """Band of the delta disagreement (m^2): see the module docstring."""
    return max(WEIGHTS_BAND * float(np.max(delta_disagreement(deltas))), WEIGHTS_FLOOR_M2)


@dataclass(frozen=True)
class Settling:
    """Settling times (s, ``None`` when not settled within the run) and the bands used."""

    position: float | None
    estimate: float | None
    weights: float | None
    position_band_m: float
    estimate_band: float
    weights_band_m2: float

    def times(self) -> dict[str, float | None]:
        """The three settling times by name."""
        return {"position": self.position, "estimate": self.estimate, "weights": self.weights}

    def bands(self) -> dict[str, float]:
        """The three bands by name (m, relative, m^2)."""
        return {"position_m": self.position_band_m, "estimate_rel": self.estimate_band,
                "weights_m2": self.weights_band_m2}


def settling_times(t: np.ndarray, position_error: np.ndarray, radii: np.ndarray,
                   k_hat: np.ndarray, true_gain: np.ndarray, deltas: np.ndarray) -> Settling:
    """All three settling times of a run from its time series (shapes as in the Recording)."""
    pb = position_band(position_error, radii)
    wb = weights_band(deltas)
    return Settling(
        position=settling_time(t, position_error, pb),
        estimate=settling_time(t, estimate_error(k_hat, true_gain), ESTIMATE_BAND),
        weights=settling_time(t, delta_disagreement(deltas), wb),
        position_band_m=pb, estimate_band=ESTIMATE_BAND, weights_band_m2=wb)
