"""Base estimator for comparison: a projected gradient law on the same model y = A theta.

The paper compares against the nonlinear adaptive estimator of its reference [22] (Pierson et al.)
without stating it; this is the standard gradient law on the model of eqs. 23-25, documented as
such rather than as [22]'s exact form:

    theta' = -gamma A^T (A theta - y),   projected onto theta >= theta_min        (per axis)

Per axis this is theta' = -gamma a^2 (theta - y / a), linear in theta, so with the measurement held
over a control step it is integrated exactly: theta <- m + (theta - m) exp(-gamma a^2 dt),
m = y / a, then clipped at theta_min (the exact solution of the projected flow, since theta moves
monotonically toward m). Like the exact HNN step it is stable and unbiased for any step length,
so a comparison measures the laws, not their integrators.

For reference: in theta the HNN of eqs. 12-13 reads theta' = -((alpha^2 - theta^2) / (alpha beta))
a^2 (theta - m), a gradient law with gain close to alpha / beta = 3000 s/m^2. The default
gamma = 50 s/m^2 gives time constants of about 1 s at 0.15 m/s per axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..arrays import FloatArray
from .hnn import check_dt, check_measurement
from .model import Measurement, as_pair, as_scalar, as_vector2, gain_from_theta


@dataclass(frozen=True)
class GradientParams:
    """gamma: adaptation gain (s/m^2); theta0: initial theta per axis (s); theta_min: projection (s).

    theta0 = 0.3 s matches the HNN's start (alpha tanh(x0 / beta) with x0 = 1e-4), so both start
    from K_hat of about 3.3 /s.
    """

    gamma: float = 50.0
    theta0: tuple[float, float] = (0.3, 0.3)
    theta_min: float = 1e-3

    def __post_init__(self) -> None:
        object.__setattr__(self, "gamma", as_scalar("gamma", self.gamma, positive=True))
        object.__setattr__(self, "theta_min", as_scalar("theta_min", self.theta_min, positive=True))
        t0 = as_vector2("theta0", self.theta0)
        if np.any(t0 < self.theta_min):
            raise ValueError(f"theta0: must be >= theta_min = {self.theta_min}, got {t0.tolist()}")
        object.__setattr__(self, "theta0", tuple(float(v) for v in t0))


@dataclass(frozen=True)
class GradientState:
    """Current estimate theta per axis, in s."""

    theta: tuple[float, float]

    def __post_init__(self) -> None:
        object.__setattr__(self, "theta", as_pair("theta", self.theta))


@dataclass(frozen=True)
class GradientEstimator:
    """Projected gradient estimator ("base"). Pure: `step` returns a new state."""

    params: GradientParams = GradientParams()
    name: str = "base"

    def initial_state(self) -> GradientState:
        return GradientState(theta=self.params.theta0)

    def step(self, state: GradientState, measurement: Measurement, dt: float) -> GradientState:
        """Exact step of the projected gradient law over dt (s), measurement held."""
        if not isinstance(state, GradientState):
            raise ValueError(f"state: expected a GradientState, got {type(state).__name__}")
        m = check_measurement(measurement)
        dt = check_dt(dt)
        p = self.params
        a = m.regressor
        out = []
        for k in range(2):
            theta = state.theta[k]
            w = a[k] * a[k]
            if w > 0.0 and dt > 0.0:
                # theta + (m - theta)(1 - exp(-gamma w dt)), written to stay accurate for tiny a
                theta = theta - math.expm1(-p.gamma * w * dt) * (m.y[k] / a[k] - theta)
            out.append(max(theta, p.theta_min))
        return GradientState(theta=(out[0], out[1]))

    def theta(self, state: GradientState) -> FloatArray:
        """Estimate of 1 / (K Kp) per axis, in s."""
        return np.asarray(state.theta, dtype=float)

    def gain(self, state: GradientState) -> FloatArray:
        """K_hat = 1 / theta (1/s); theta >= theta_min > 0 keeps it bounded."""
        return gain_from_theta(self.theta(state), self.params.theta_min)
