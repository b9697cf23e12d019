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

from .model import Measurement, as_scalar, as_vector2, gain_from_theta
from .neuron import neuron_flow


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
        object.__setattr__(self, "x0", tuple(float(v) for v in as_vector2("x0", self.x0)))
        object.__setattr__(self, "theta_floor", as_scalar("theta_floor", self.theta_floor, positive=True))

    def output(self, x) -> np.ndarray:
        """Neuron outputs s = alpha tanh(x / beta) (eq. 13), i.e. theta_hat (eq. 28), in s."""
        return self.alpha * np.tanh(np.asarray(x, dtype=float) / self.beta)


@dataclass(frozen=True)
class HnnState:
    """Neuron inputs x (eq. 12), one per axis, in m^2."""

    x: tuple[float, float]

    def __post_init__(self) -> None:
        object.__setattr__(self, "x", tuple(float(v) for v in as_vector2("x", self.x)))


def check_dt(dt) -> float:
    """dt (s) as a finite float >= 0, else ValueError."""
    return as_scalar("dt", dt, nonnegative=True)


def check_measurement(measurement) -> Measurement:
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
        a = m.regressor
        x = tuple(neuron_flow(state.x[k], a[k], m.y[k], dt, p.alpha, p.beta) for k in range(2))
        if not all(math.isfinite(v) for v in x):  # cannot happen for finite inputs; keep the promise
            raise ValueError("measurement: produced a non-finite network state")
        return HnnState(x=x)

    def theta(self, state: HnnState) -> np.ndarray:
        """theta_hat = s (eq. 28), estimate of 1 / (K Kp) per axis, in s."""
        return self.params.output(state.x)

    def gain(self, state: HnnState) -> np.ndarray:
        """K_hat = 1 / theta_hat (eq. 29), in 1/s, bounded as in `gain_from_theta`."""
        return gain_from_theta(self.theta(state), self.params.theta_floor)
