"""The linear-in-parameters model of the closed loop (eqs. 16-25, 29) shared by all estimators.

With the coverage law applied to the offset point P, u = Kp (C - P) (eq. 9), and a robot whose
actuation scales every command by an unknown gain K, the point moves as pdot = K u. Per axis

    y = P - C = a theta,   a = -pdot,   theta = 1 / (K Kp)            (eqs. 19-25)

so theta is in s and K_hat = 1 / theta_hat (eq. 29) is in 1/s; with the paper's Kp = 1 /s it reads
as the dimensionless actuation gain K. The model is diagonal (eq. 23), so each axis is estimated
on its own. y and pdot must belong to the same point P and the same instant; pairing a position
with a velocity one control step later or earlier biases the estimate (to about K (1 - K dt)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import SupportsFloat, TypeVar

import numpy as np
from numpy.typing import ArrayLike

from ..arrays import FloatArray

_T = TypeVar("_T")


def as_vector2(name: str, value: ArrayLike) -> FloatArray:
    """`value` as a finite float array of shape (2,), else ValueError naming `name`."""
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: must be a pair of numbers, got {value!r}") from None
    if v.shape != (2,):
        raise ValueError(f"{name}: expected shape (2,), got {v.shape}")
    if not (math.isfinite(v[0]) and math.isfinite(v[1])):
        raise ValueError(f"{name}: contains NaN or infinite values ({v.tolist()})")
    return v


_FLOAT_TYPES = (float, np.float64)
_F64 = np.dtype(np.float64)


def as_pair(name: str, value: ArrayLike) -> tuple[float, float]:
    """`value` as a pair of finite Python floats, with the checks and messages of `as_vector2`.

    Fast path for what the hot loops pass (a tuple of two floats, or a float array of shape (2,));
    anything else goes through `as_vector2`, so the accepted inputs and the errors are the same.
    """
    obj: object = value  # seen as an object, the type() tests below narrow it for mypy
    if type(obj) is tuple and len(obj) == 2:
        a, b = obj
        ta, tb = type(a), type(b)
        if ta is float and tb is float:
            if math.isfinite(a) and math.isfinite(b):
                return obj  # already what is asked for (a tuple is immutable)
        elif ta in _FLOAT_TYPES and tb in _FLOAT_TYPES and math.isfinite(a) and math.isfinite(b):
            return float(a), float(b)
    elif type(obj) is np.ndarray and obj.dtype is _F64 and obj.shape == (2,):
        a, b = obj.tolist()
        if math.isfinite(a) and math.isfinite(b):
            return a, b
    v = as_vector2(name, value)
    return float(v[0]), float(v[1])


def new_frozen(cls: type[_T], **fields: object) -> _T:
    """``cls(**fields)`` for a frozen dataclass whose fields the caller has already validated and
    normalised exactly as its ``__post_init__`` would: the same object, built without re-running
    the per-field checks (used on the per-step hot paths)."""
    obj = object.__new__(cls)
    obj.__dict__.update(fields)
    return obj


def as_scalar(name: str, value: SupportsFloat, *, positive: bool = False, nonnegative: bool = False) -> float:
    """`value` as a finite float, optionally required > 0 or >= 0, else ValueError naming `name`."""
    if isinstance(value, bool):
        raise ValueError(f"{name}: must be a number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name}: must be finite, got {v}")
    if positive and not v > 0.0:
        raise ValueError(f"{name}: must be > 0, got {v}")
    if nonnegative and not v >= 0.0:
        raise ValueError(f"{name}: must be >= 0, got {v}")
    return v


@dataclass(frozen=True)
class Measurement:
    """One sample of the model y = A theta (eqs. 23-25) for the offset point P.

    pdot: measured velocity of P (m/s); y: P - C at the same instant (m). Stored as tuples.
    heading: the robot's heading when the paired command was issued (rad), or None when unknown;
    an estimator that models the drive's lag in the robot's frame uses its change from sample to
    sample (the paper's network does not use it).
    pieces: the drive's own timeline since the last sample (``swarm.estimation.timeline``), or
    None (the lockstep pairing: the command y held over the whole step): per interval between
    two of the drive's measurements, (duration s, y_x m, y_y m, heading rad) of the command it
    executed there, the last one y's; an estimator with a drive lag propagates it through them
    (the paper's network does not use them).
    """

    pdot: tuple[float, float]
    y: tuple[float, float]
    heading: float | None = None
    pieces: tuple[tuple[float, float, float, float], ...] | None = None

    def __post_init__(self) -> None:
        pdot, y = as_pair("pdot", self.pdot), as_pair("y", self.y)
        if pdot is not self.pdot:
            object.__setattr__(self, "pdot", pdot)
        if y is not self.y:
            object.__setattr__(self, "y", y)
        if self.heading is not None:
            object.__setattr__(self, "heading", as_scalar("heading", self.heading))
        if self.pieces is not None:
            out = []
            for k, piece in enumerate(self.pieces):
                if len(piece) != 4:
                    raise ValueError(f"pieces[{k}]: expected (duration, y_x, y_y, heading), "
                                     f"got {piece!r}")
                out.append((as_scalar(f"pieces[{k}].duration", piece[0], nonnegative=True),
                            as_scalar(f"pieces[{k}].y_x", piece[1]),
                            as_scalar(f"pieces[{k}].y_y", piece[2]),
                            as_scalar(f"pieces[{k}].heading", piece[3])))
            object.__setattr__(self, "pieces", tuple(out))

    @property
    def regressor(self) -> FloatArray:
        """Diagonal of A = diag(-pdot_x, -pdot_y) (eq. 23), m/s."""
        return -np.asarray(self.pdot)


def measurement_from_centroid(p: ArrayLike, c: ArrayLike, pdot: ArrayLike) -> Measurement:
    """Sample with y = P - C (eq. 24): offset point P (m), target C (m), velocity of P (m/s).

    Exact only while the command really was u = Kp (C - P): once saturation or the collision guard
    shortens the command, use `measurement_from_command`.
    """
    return Measurement(pdot=as_pair("pdot", as_vector2("pdot", pdot)),
                       y=as_pair("y", as_vector2("p", p) - as_vector2("c", c)))


def measurement_from_command(u: ArrayLike, pdot: ArrayLike, kp: ArrayLike = 1.0) -> Measurement:
    """Sample with y = -u / Kp, u the velocity command of P actually sent (m/s), Kp in 1/s.

    Equal to eq. 24 when u = Kp (C - P), and still consistent with pdot = K u when u was saturated
    or guarded, so theta keeps meaning 1 / (K Kp). kp: scalar or per-axis pair (diagonal Kp).
    """
    u = as_vector2("u", u)
    k = np.broadcast_to(np.asarray(kp, dtype=float), (2,)) if np.ndim(kp) == 0 else as_vector2("kp", kp)
    if not np.all(np.isfinite(k)) or np.any(k <= 0.0):
        raise ValueError(f"kp: must be finite and > 0, got {kp!r}")
    return Measurement(pdot=as_pair("pdot", as_vector2("pdot", pdot)), y=as_pair("y", -u / k))


def gain_from_theta(theta: ArrayLike, theta_floor: float) -> FloatArray:
    """K_hat = 1 / theta_hat per axis (eq. 29), in 1/s, bounded by 1 / theta_floor.

    theta_hat is a network output and may pass through 0 (or turn negative) on inconsistent data;
    inverting it there would give an unbounded gain and weights. Where |theta| < theta_floor the
    magnitude is clamped to theta_floor, keeping the sign (theta = 0 counts as positive).
    """
    t0, t1 = as_pair("theta", theta)
    floor = as_scalar("theta_floor", theta_floor, positive=True)
    return np.array(gain_pair(t0, t1, floor))


def gain_pair(t0: float, t1: float, theta_floor: float) -> tuple[float, float]:
    """Unchecked core of `gain_from_theta` on two finite floats and a floor > 0."""
    return _gain_axis(t0, theta_floor), _gain_axis(t1, theta_floor)


def _gain_axis(t: float, floor: float) -> float:
    mag = abs(t)
    if mag < floor:
        mag = floor
    return (-1.0 if t < 0.0 else 1.0) / mag
