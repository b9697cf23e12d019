"""Power-cell weights from estimated gains (eqs. 30-31) and the mass-normalised form of [22].

    delta_i = w_i - f(K_hat_i),   f(K) = |K| (Euclidean norm of the 2-vector K_hat)        (eq. 30)
    w_i'    = -k_w sum_{j in N_i} (delta_i - delta_j)                 law "paper", eq. 31
    w_i'    = -(k_w / M_i) sum_{j in N_i} (delta_i - delta_j)         law "pierson", [22]

Weights are in m^2 (they enter the power distance of eq. 1), K_hat in 1/s, so f carries the
paper's implicit unit conversion (1 m^2 per 1/s); k_w is in 1/s, M_i is the cell mass (m^2 for a
uniform density of 1).

Integration ("discrete-time trapezoidal integration", paper section 4): the rate r_k is sampled
once per control step from the latest data (own w before the update, own K_hat, the neighbours'
latest deltas) and integrated by the trapezoidal rule over the last two samples,

    w_{k+1} = w_k + dt (r_k + r_{k-1}) / 2,

the discrete integrator dt/2 (z + 1)/(z - 1) also used in the authors' estimator code; the first
step has no r_{k-1} and uses r_k. For the consensus mode with Laplacian eigenvalue lambda this is
stable iff dt k_w lambda < 2 (dt k_w lambda / M_i for [22]); lambda <= 2 max degree, so for
k_w = 0.2 /s and six neighbours any dt < 0.83 s is stable (divide by M_i for "pierson").
A step much longer than the control period (a process that was descheduled, frozen or starved on
a loaded machine: dt k_w |N_i| > ``STALL_STEP``) is integrated instead by the exact solution with
the neighbours' deltas held, w <- w + (mean_j delta_j - delta_i) (1 - exp(-k_w |N_i| dt)), which
is stable for any dt; the trapezoid there would overshoot, and repeated stalls would make the
weights diverge. With the paper's law the lockstep world never takes that branch (dt k_w |N_i| is
about 0.1 at 20 Hz); with [22]'s law a near-empty cell does (gain k_w / M_i with M_i below about
0.1 m^2), where the trapezoid would ring.
With symmetric neighbour sets the paper law conserves sum_i w_i exactly (eq. 38), and [22]'s law
conserves sum_i M_i w_i for fixed masses; at steady state all deltas are equal, so
w_i - w_j = f(K_i) - f(K_j) (Corollary 1, eq. 41).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .arrays import FloatArray
from .estimation.model import as_pair, as_scalar, new_frozen

LAWS: tuple[str, ...] = ("paper", "pierson")
#: dt * gain * |N_i| above which a step counts as a stall and is integrated exactly.
STALL_STEP = 0.5


@dataclass(frozen=True)
class WeightParams:
    """k_w (1/s, paper: 0.2), law "paper" (eq. 31) or "pierson" ([22]), mass_floor (m^2).

    mass_floor bounds the [22] gain k_w / M_i: an empty cell has M_i = 0.
    """

    k_w: float = 0.2
    law: str = "paper"
    mass_floor: float = 1e-2

    def __post_init__(self) -> None:
        object.__setattr__(self, "k_w", as_scalar("k_w", self.k_w, positive=True))
        if self.law not in LAWS:
            raise ValueError(f"law: must be one of {LAWS}, got {self.law!r}")
        object.__setattr__(self, "mass_floor", as_scalar("mass_floor", self.mass_floor, positive=True))


@dataclass(frozen=True)
class WeightState:
    """Weight w (m^2) and the rate sampled at the previous step (m^2/s), None before the first."""

    w: float
    rate: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "w", as_scalar("w", self.w))
        if self.rate is not None:
            object.__setattr__(self, "rate", as_scalar("rate", self.rate))


def performance(k_hat: ArrayLike) -> float:
    """f(K_hat) = |K_hat|, Euclidean norm of the estimated gain pair (paper section 3.3)."""
    k0, k1 = as_pair("k_hat", k_hat)
    return _norm(k0, k1)


def _norm(k0: float, k1: float) -> float:
    return math.sqrt(k0 * k0 + k1 * k1)  # what np.linalg.norm computes for a 2-vector


def weight_delta(w: float, k_hat: ArrayLike) -> float:
    """delta = w - f(K_hat) (eq. 30), in m^2."""
    return as_scalar("w", w) - performance(k_hat)


_FLOAT_TYPES = (float, np.float64)


def _neighbour_deltas(neighbour_deltas: ArrayLike) -> list[float]:
    """The neighbours' deltas as a list of finite floats (fast path for a list or tuple of floats)."""
    obj: object = neighbour_deltas  # seen as an object, the type() tests below narrow it for mypy
    if type(obj) is list or type(obj) is tuple:
        ok = True
        for v in obj:
            if type(v) not in _FLOAT_TYPES or not math.isfinite(v):
                ok = False
                break
        if ok:
            return [float(v) for v in obj]
    try:
        d = np.asarray(neighbour_deltas, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"neighbour_deltas: expected a sequence of numbers, got {neighbour_deltas!r}") from None
    if d.ndim > 1:
        raise ValueError(f"neighbour_deltas: expected a 1-D sequence, got shape {d.shape}")
    if not np.all(np.isfinite(d)):
        raise ValueError("neighbour_deltas: contain NaN or infinite values")
    out: list[float] = d.reshape(-1).tolist()
    return out


def _pairwise_sum(a: list[float], lo: int, n: int) -> float:
    """Sum of a[lo:lo + n] in the order of numpy's pairwise summation (bit-identical to np.sum)."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    if n <= 128:
        r0, r1, r2, r3, r4, r5, r6, r7 = a[lo:lo + 8]
        i = 8
        stop = n - n % 8
        while i < stop:
            j = lo + i
            r0 += a[j]
            r1 += a[j + 1]
            r2 += a[j + 2]
            r3 += a[j + 3]
            r4 += a[j + 4]
            r5 += a[j + 5]
            r6 += a[j + 6]
            r7 += a[j + 7]
            i += 8
        res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
        while i < n:
            res += a[lo + i]
            i += 1
        return res
    n2 = n // 2
    n2 -= n2 % 8
    return _pairwise_sum(a, lo, n2) + _pairwise_sum(a, lo + n2, n - n2)


def _mass_gain(params: WeightParams, mass: float | None) -> float:
    if params.law == "paper":
        return params.k_w
    if mass is None:
        raise ValueError("mass: required by the 'pierson' law")
    m = as_scalar("mass", mass, nonnegative=True)
    return params.k_w / max(m, params.mass_floor)


def weight_rate(delta_i: float, neighbour_deltas: ArrayLike, params: WeightParams = WeightParams(),
                mass: float | None = None) -> float:
    """w_i' (m^2/s) from eq. 31, or [22]'s form with the cell mass M_i (m^2) for law "pierson".

    No neighbours give a zero rate.
    """
    d_i = as_scalar("delta_i", delta_i)
    d = _neighbour_deltas(neighbour_deltas)
    return _rate(d_i, d, _mass_gain(params, mass))


def _rate(d_i: float, d: list[float], gain: float) -> float:
    """Unchecked core of `weight_rate`: -gain sum_j (d_i - d_j), summed in np.sum's order."""
    diffs = [d_i - v for v in d]
    return -gain * (0.0 + _pairwise_sum(diffs, 0, len(diffs)))  # 0.0 +: np.sum's start, -0.0 -> 0.0


def weight_step(
    state: WeightState,
    k_hat: ArrayLike,
    neighbour_deltas: ArrayLike,
    dt: float,
    params: WeightParams = WeightParams(),
    mass: float | None = None,
) -> WeightState:
    """One agent's weight after dt (s): trapezoidal rule over the previous and the current rate.

    The current rate uses this agent's weight before the update, its K_hat (1/s), the neighbours'
    latest deltas (m^2) and, for "pierson", its cell mass (m^2).
    """
    if not isinstance(state, WeightState):
        raise ValueError(f"state: expected a WeightState, got {type(state).__name__}")
    dt = as_scalar("dt", dt, nonnegative=True)
    # weight_rate(weight_delta(state.w, k_hat), neighbour_deltas, params, mass), checks in its order
    k0, k1 = as_pair("k_hat", k_hat)
    delta = as_scalar("delta_i", state.w - _norm(k0, k1))
    return weight_advance(state, delta, _neighbour_deltas(neighbour_deltas), dt,
                          _mass_gain(params, mass))


def weight_advance(state: WeightState, delta: float, neighbour_deltas: list[float], dt: float,
                   gain: float) -> WeightState:
    """Unchecked core of `weight_step`: own delta (m^2), the neighbours' deltas (a list of
    finite floats, m^2), dt >= 0 (s), gain k_w or k_w / M_i (1/s, `mass_gain`)."""
    rate = _rate(delta, neighbour_deltas, gain)
    n = len(neighbour_deltas)
    if n and dt * gain * n > STALL_STEP:
        # A stall: exact solution of w' = -gain n (w - w*) with the neighbours' deltas held.
        target = _pairwise_sum(neighbour_deltas, 0, n) / n - delta
        w = state.w + target * -math.expm1(-gain * n * dt)
    else:
        previous = rate if state.rate is None else state.rate
        w = state.w + 0.5 * dt * (rate + previous)
    if math.isfinite(w) and math.isfinite(rate):  # floats as WeightState stores them
        return new_frozen(WeightState, w=w, rate=rate)
    return WeightState(w=w, rate=rate)  # raises as before


def neighbour_deltas(values: ArrayLike) -> list[float]:
    """The neighbours' deltas (m^2) as a list of finite floats, else ValueError."""
    return _neighbour_deltas(values)


def mass_gain(params: WeightParams, mass: float | None = None) -> float:
    """The law's gain (1/s): k_w for "paper", k_w / max(M_i, mass_floor) for "pierson" (M_i
    the cell mass, m^2)."""
    return _mass_gain(params, mass)


def fleet_weight_step(
    w: ArrayLike,
    prev_rate: ArrayLike | None,
    k_hat: ArrayLike,
    adjacency: ArrayLike,
    dt: float,
    params: WeightParams = WeightParams(),
    masses: ArrayLike | None = None,
) -> tuple[FloatArray, FloatArray]:
    """`weight_step` for a whole fleet at once: returns (new weights (n,), current rates (n,)).

    w: (n,) weights (m^2); prev_rate: (n,) previous rates or None; k_hat: (n, 2) gains (1/s);
    adjacency: (n, n) 0/1 neighbour matrix, adjacency[i, j] = 1 when j is in N_i (the diagonal is
    irrelevant); masses: (n,) cell masses (m^2) for "pierson".
    """
    w = np.asarray(w, dtype=float)
    if w.ndim != 1 or not np.all(np.isfinite(w)):
        raise ValueError(f"w: expected a finite 1-D array, got shape {w.shape}")
    n = w.shape[0]
    k = np.asarray(k_hat, dtype=float)
    if k.shape != (n, 2) or not np.all(np.isfinite(k)):
        raise ValueError(f"k_hat: expected a finite array of shape ({n}, 2), got {k.shape}")
    adj = np.asarray(adjacency, dtype=float)
    if adj.shape != (n, n) or not np.all((adj == 0.0) | (adj == 1.0)):
        raise ValueError(f"adjacency: expected a 0/1 matrix of shape ({n}, {n})")
    dt = as_scalar("dt", dt, nonnegative=True)
    if params.law == "paper":
        gains = np.full(n, params.k_w)
    else:
        if masses is None:
            raise ValueError("masses: required by the 'pierson' law")
        m = np.asarray(masses, dtype=float)
        if m.shape != (n,) or not np.all(np.isfinite(m)) or np.any(m < 0.0):
            raise ValueError(f"masses: expected {n} finite values >= 0")
        gains = params.k_w / np.maximum(m, params.mass_floor)
    delta = w - np.linalg.norm(k, axis=1)
    adj = adj.copy()
    np.fill_diagonal(adj, 0.0)
    rate = -gains * (adj.sum(axis=1) * delta - adj @ delta)
    if prev_rate is None:
        previous = rate
    else:
        previous = np.asarray(prev_rate, dtype=float)
        if previous.shape != (n,) or not np.all(np.isfinite(previous)):
            raise ValueError(f"prev_rate: expected {n} finite values or None")
    w_new = w + 0.5 * dt * (rate + previous)
    deg = adj.sum(axis=1)
    stall = (deg > 0) & (dt * gains * deg > STALL_STEP)
    if np.any(stall):  # the exact held-neighbour solution, as in `weight_advance`
        held = (adj @ delta)[stall] / deg[stall] - delta[stall]
        w_new[stall] = w[stall] + held * -np.expm1(-gains[stall] * deg[stall] * dt)
    return w_new, rate
