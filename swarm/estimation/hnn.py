"""Hopfield-network gain estimator (eqs. 10-13, 23-29), integrated exactly per control step.

Each control step holds the latest measurement (A, y) fixed and advances every neuron by the exact
flow of eq. 12 (see `swarm.estimation.neuron`). The discrete estimator therefore has the continuous
one's equilibrium theta = y / a (no bias), never overshoots it and is stable for any step length:
at the paper's alpha = 3000 s, beta = 1 m^2 the local rate (alpha / beta) sech^2(x / beta) pdot^2
reaches about 1300 /s at 0.65 m/s, far beyond what an explicit step at 5-100 Hz tolerates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ..arrays import FloatArray
from .model import Measurement, as_pair, as_scalar, gain_pair, new_frozen
from .neuron import neuron_flow_pair


@dataclass(frozen=True)
class HnnParams:
    """Parameters of the network: alpha (s), beta (m^2), initial neuron inputs x0 (m^2).

    Defaults are the paper's (section 5) and the authors' code: alpha = 3000, beta = 1,
    x0 = 1e-4 per axis (theta_hat starts at about 0.3 s, K_hat at about 3.3 /s).
    theta_floor (s) bounds the inverted gain, K_hat <= 1 / theta_floor (see `gain_from_theta`).
    """

    alpha: float = 3000.0
    beta: float = 1.0
    x0: tuple[float, float] = (1e-4, 1e-4)
    theta_floor: float = 1e-3

    def __post_init__(self) -> None:
        object.__setattr__(self, "alpha", as_scalar("alpha", self.alpha, positive=True))
        object.__setattr__(self, "beta", as_scalar("beta", self.beta, positive=True))
        object.__setattr__(self, "x0", as_pair("x0", self.x0))
        object.__setattr__(self, "theta_floor", as_scalar("theta_floor", self.theta_floor, positive=True))

    def output(self, x: ArrayLike) -> FloatArray:
        """Neuron outputs s = alpha tanh(x / beta) (eq. 13), i.e. theta_hat (eq. 28), in s."""
        return self.alpha * np.tanh(np.asarray(x, dtype=float) / self.beta)


@dataclass(frozen=True)
class HnnState:
    """Neuron inputs x (eq. 12), one per axis, in m^2."""

    x: tuple[float, float]

    def __post_init__(self) -> None:
        object.__setattr__(self, "x", as_pair("x", self.x))


def check_dt(dt: float) -> float:
    """dt (s) as a finite float >= 0, else ValueError."""
    return as_scalar("dt", dt, nonnegative=True)


def check_measurement(measurement: object) -> Measurement:
    if not isinstance(measurement, Measurement):
        raise ValueError(f"measurement: expected a Measurement, got {type(measurement).__name__}")
    return measurement


@dataclass(frozen=True)
class HnnEstimator:
    """The paper's estimator with the exact per-step flow. Pure: `step` returns a new state."""

    params: HnnParams = HnnParams()
    name: str = "hnn"

    def initial_state(self) -> HnnState:
        return HnnState(x=self.params.x0)

    def step(self, state: HnnState, measurement: Measurement, dt: float) -> HnnState:
        """Advance by dt (s) with W = A^T A, I = -A^T y (eqs. 26-27) held over the step."""
        if not isinstance(state, HnnState):
            raise ValueError(f"state: expected an HnnState, got {type(state).__name__}")
        m = check_measurement(measurement)
        dt = check_dt(dt)
        p = self.params
        pdot = m.pdot
        a = (-pdot[0], -pdot[1])  # the regressor diag(A) = -pdot (eq. 23)
        x = neuron_flow_pair(state.x, a, m.y, dt, p.alpha, p.beta)
        if not (math.isfinite(x[0]) and math.isfinite(x[1])):  # cannot happen for finite inputs; keep the promise
            raise ValueError("measurement: produced a non-finite network state")
        return new_frozen(HnnState, x=x)  # two finite floats: what HnnState(x=x) would store

    def _theta_pair(self, state: HnnState) -> tuple[float, float]:
        """`HnnParams.output` of the state as two floats: the same operations, numpy's tanh
        included (it may differ from math.tanh in the last bit), so results are unchanged."""
        p = self.params
        x0, x1 = state.x
        t0, t1 = np.tanh(np.array((x0 / p.beta, x1 / p.beta))).tolist()
        return p.alpha * t0, p.alpha * t1

    def theta(self, state: HnnState) -> FloatArray:
        """theta_hat = s (eq. 28), estimate of 1 / (K Kp) per axis, in s."""
        return np.array(self._theta_pair(state))

    def gain(self, state: HnnState) -> FloatArray:
        """K_hat = 1 / theta_hat (eq. 29), in 1/s, bounded as in `gain_from_theta`."""
        t0, t1 = self._theta_pair(state)
        return np.array(gain_pair(t0, t1, self.params.theta_floor))
