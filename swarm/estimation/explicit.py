"""The authors' explicit trapezoidal HNN step, kept as the comparison variant "explicit".

As in their public code (mertturanli/hnn, src/hnn.cpp), per axis and control step k:

    xdot_k = -(W_k s_{k-1} + I_k),   x_k = x_{k-1} + dt (xdot_k + xdot_{k-1}) / 2,   s = alpha tanh(x / beta)

i.e. the trapezoidal rule applied to the sampled rate, with the output from the previous step.
The linear part is stiff, rate (alpha / beta) sech^2(x / beta) pdot^2; the step is stable only while
dt times that rate stays below 2 (for alpha = 3000 s, beta = 1 m^2 at 10 Hz: |pdot| < 0.08 m/s).
Beyond it the neurons overshoot, saturate near s = +-alpha (K_hat near +-1/alpha) and freeze once
the robot stops. With `lag=True` the bias uses the y of the previous step, as their code does,
which also biases the estimate to about K (1 - K dt). Not for use; for comparison only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..arrays import FloatArray
from .hnn import HnnParams, check_dt, check_measurement
from .model import Measurement, as_pair, gain_from_theta


@dataclass(frozen=True)
class ExplicitHnnParams(HnnParams):
    """HnnParams plus `lag`: pair pdot with the previous step's y, as in the authors' code."""

    lag: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        if not isinstance(self.lag, bool):
            raise ValueError(f"lag: must be a bool, got {self.lag!r}")


@dataclass(frozen=True)
class ExplicitHnnState:
    """Neuron inputs x (m^2), last rate xdot (m^2/s) and, for the lag, last y (m) or None."""

    x: tuple[float, float]
    xdot: tuple[float, float] = (0.0, 0.0)
    y_prev: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "x", as_pair("x", self.x))
        object.__setattr__(self, "xdot", as_pair("xdot", self.xdot))
        if self.y_prev is not None:
            object.__setattr__(self, "y_prev", as_pair("y_prev", self.y_prev))


@dataclass(frozen=True)
class ExplicitHnnEstimator:
    """HNN with the authors' explicit trapezoidal step (unstable at the paper's alpha)."""

    params: ExplicitHnnParams = ExplicitHnnParams()
    name: str = "explicit"

    def initial_state(self) -> ExplicitHnnState:
        return ExplicitHnnState(x=self.params.x0)

    def step(self, state: ExplicitHnnState, measurement: Measurement, dt: float) -> ExplicitHnnState:
        """One explicit trapezoidal step of eq. 12 over dt (s)."""
        if not isinstance(state, ExplicitHnnState):
            raise ValueError(f"state: expected an ExplicitHnnState, got {type(state).__name__}")
        m = check_measurement(measurement)
        dt = check_dt(dt)
        p = self.params
        a = m.regressor
        y_now = np.asarray(m.y)
        y = np.asarray(state.y_prev) if (p.lag and state.y_prev is not None) else y_now
        s_prev = p.output(state.x)
        xdot = -(a * a * s_prev - a * y)  # -(W s + I), W = a^2, I = -a y (eqs. 26-27)
        x = np.asarray(state.x) + dt * 0.5 * (xdot + np.asarray(state.xdot))
        return ExplicitHnnState(x=tuple(x), xdot=tuple(xdot), y_prev=tuple(y_now))

    def theta(self, state: ExplicitHnnState) -> FloatArray:
        """theta_hat = s (eq. 28), in s."""
        return self.params.output(state.x)

    def gain(self, state: ExplicitHnnState) -> FloatArray:
        """K_hat = 1 / theta_hat (eq. 29), in 1/s."""
        return gain_from_theta(self.theta(state), self.params.theta_floor)
