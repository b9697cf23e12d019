"""Our gain estimator for measured (noisy, lagged) twists: windowed least squares in Hopfield form.

The paper's network (eqs. 10-13, 23-29) fits y = a theta with the regressor a = -pdot, the
MEASURED velocity of P, and at alpha = 3000 s it follows every sample: quantised encoders, slip and
the motor's lag enter through the regressor and through each sample's own y / a. This estimator
("wls") keeps the model of eqs. 16-25, pdot = g r with g = K Kp = 1 / theta (1/s) and r = -y the
command of P divided by Kp (m), but turns it around so that the noise sits where least squares
tolerates it, and adds the drive's known dynamics. Derivation: docs/estimation-and-control.md
("Our estimator under realistic sensing").

Per axis and control step k (r_k = -y_k, pdot_k the measured velocity, dt the step):

1. pairing with the lag: the drive answers a command through a first-order lag of time
   constant ``lag_s`` (the motor's, plus the age of the latest feedback packet), so the velocity
   the twist shows is g times the lagged command ``q_k = q_{k-1} + (r_k - q_{k-1}) (1 -
   exp(-dt / lag_s))`` (``q_k = r_k`` when ``lag_s = 0``, the ideal world). The wheels lag in
   the robot's frame, so when the samples carry the heading of their command
   (``Measurement.heading``) the previous q_{k-1} is first turned by the heading change: the
   world-frame form of the body-frame lag;
2. gating: a sample is used only if ``|q_k| >= min_reference`` (excitation: a nearly stopped
   robot's quantised twist says nothing) and the measured velocity of P (both axes) changed by at
   most ``max_accel dt`` since the last step, and no gated sample is younger than ``hold_s`` (the
   drive's acceleration limits are binding, or the robot is turning hard: the lag model is off;
   the first step, a start from rest, counts as gated);
3. memory: ``W_k = lam W_{k-1} + q_k^2``, ``I_k = lam I_{k-1} + q_k pdot_k`` with ``lam =
   exp(-dt / memory_s)`` on used samples only (information is forgotten only when new
   information replaces it, so a robot at rest keeps its estimate);
4. the estimate is the equilibrium of the Hopfield neuron with energy E(g) = W g^2 / 2 - I g
   + c (g - g_o)^2 / 2 (eqs. 10-11 with a linear activation), ``g = (I + c g_o) / (W + c)``,
   and theta = 1 / g. g_o = I_o / W_o is the other axis's fit and c = ``axis_coupling`` a
   small weight (equal to one sample of 0.1 m): an axis along which the robot hardly moves
   borrows the other's estimate, while a well-excited axis keeps its own.

5. lag fit (``lag_spread_s`` > 0, set for a drive with dynamics): the drive's real lag is not
   known exactly (the motor's time constant is assumed, the feedback packet's phase against the
   control clock differs per robot), and a lag error eps biases every sample of a decaying
   command by about eps times its decay rate, the same sign for a whole approach. The velocity is
   modelled to first order in eps as ``pdot = g q + b s`` with ``s = dq / d lag_s`` (propagated
   with q) and ``b = g eps``; g_x, g_y and the common b are the equilibrium of a three-neuron
   Hopfield network (energy E = sum (pdot - g q - b s)^2 / 2 + c (g_x - g_y)^2 / 2 + rho b^2 / 2,
   rho = (``velocity_noise`` / ``lag_spread_s``)^2, the prior that |eps| is of the order of
   ``lag_spread_s``), one linear solve.

Before an axis's first used sample its estimate is the prior 1 / theta0, where the other
estimators start (K_hat about 3.3 /s); the first used sample replaces it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from ..arrays import FloatArray
from .hnn import check_dt, check_measurement
from .model import Measurement, as_pair, as_scalar, new_frozen

try:  # the LAPACK solve numpy.linalg.solve calls, without its per-call checks (same bits)
    from numpy.linalg import _umath_linalg

    _SOLVE1: Any = _umath_linalg.solve1
except (ImportError, AttributeError):  # pragma: no cover - another numpy layout
    _SOLVE1 = None


@np.errstate(all="ignore")  # a singular m gives NaN here, not a warning; see _solve3
def _quiet_solve(a: np.ndarray, b: np.ndarray) -> list[float]:
    """The LAPACK gufunc on float64 ``a`` (3, 3) and ``b`` (3,), as floats."""
    return list(_SOLVE1(a, b, signature="dd->d").tolist())


def _solve3(m: list[list[float]], v: list[float]) -> list[float]:
    """x of m x = v for the lag fit's 3 x 3 system (lists of floats): the gufunc that
    ``numpy.linalg.solve`` runs, called directly (it costs most of the fit's time there: 1-D
    checks and type promotion per call); a result that is not finite (a singular m) goes through
    ``numpy.linalg.solve`` itself, for its error."""
    a, b = np.array(m), np.array(v)
    if _SOLVE1 is not None:
        x = _quiet_solve(a, b)
        if math.isfinite(x[0]) and math.isfinite(x[1]) and math.isfinite(x[2]):
            return x
    return list(np.linalg.solve(a, b).tolist())


HOLD_LAGS = 3.0
"""hold_s for a drive with dynamics, in lags (``lag_s``): once the drive's limits stop binding,
its velocity joins the lag model's as exp(-t / lag_s), so after three lags 5 % of the gap is
left (0.21 s for the ``kobuki`` preset)."""


@dataclass(frozen=True)
class WindowedParams:
    """lag_s (s), memory_s (s), min_reference (m), max_accel (m/s^2), hold_s (s),
    axis_coupling (m^2), theta0 (s) per axis, theta_floor and theta_ceiling (s: the estimate
    g = 1 / theta stays in [1 / theta_ceiling, 1 / theta_floor]); lag_spread_s (s, 0: no lag fit)
    and velocity_noise (m/s, the per-sample noise of the measured velocity of P) of the lag fit.

    The defaults suit the ideal world (no drive dynamics: no lag, no hold); for a Kobuki model
    ``swarm.mission.build.agent_params_of`` sets ``lag_s`` from the ``[sensing]`` table and
    ``hold_s`` = ``HOLD_LAGS`` x ``lag_s``.
    """

    lag_s: float = 0.0
    memory_s: float = 20.0
    min_reference: float = 0.01
    max_accel: float = 0.25
    hold_s: float = 0.0
    axis_coupling: float = 0.01
    theta0: tuple[float, float] = (0.3, 0.3)
    theta_floor: float = 1e-3
    theta_ceiling: float = 1e3
    lag_spread_s: float = 0.0
    velocity_noise: float = 1e-3

    def __post_init__(self) -> None:
        object.__setattr__(self, "lag_s", as_scalar("lag_s", self.lag_s, nonnegative=True))
        object.__setattr__(self, "memory_s", as_scalar("memory_s", self.memory_s, positive=True))
        object.__setattr__(self, "min_reference",
                           as_scalar("min_reference", self.min_reference, nonnegative=True))
        object.__setattr__(self, "max_accel", as_scalar("max_accel", self.max_accel, positive=True))
        object.__setattr__(self, "hold_s", as_scalar("hold_s", self.hold_s, nonnegative=True))
        object.__setattr__(self, "axis_coupling",
                           as_scalar("axis_coupling", self.axis_coupling, nonnegative=True))
        t0 = as_pair("theta0", self.theta0)
        if t0[0] <= 0.0 or t0[1] <= 0.0:
            raise ValueError(f"theta0: must be > 0, got {list(t0)}")
        object.__setattr__(self, "theta0", t0)
        object.__setattr__(self, "theta_floor",
                           as_scalar("theta_floor", self.theta_floor, positive=True))
        object.__setattr__(self, "theta_ceiling",
                           as_scalar("theta_ceiling", self.theta_ceiling, positive=True))
        if self.theta_ceiling <= self.theta_floor:
            raise ValueError(f"theta_ceiling: must be > theta_floor ({self.theta_floor}), "
                             f"got {self.theta_ceiling}")
        object.__setattr__(self, "lag_spread_s",
                           as_scalar("lag_spread_s", self.lag_spread_s, nonnegative=True))
        object.__setattr__(self, "velocity_noise",
                           as_scalar("velocity_noise", self.velocity_noise, positive=True))
        if self.lag_spread_s > 0.0 and self.lag_s == 0.0:
            raise ValueError("lag_spread_s: a lag fit needs a drive lag (lag_s > 0)")

    @property
    def lag_ridge(self) -> float:
        """rho = (velocity_noise / lag_spread_s)^2 (m^2/s^2): the prior weight on b = g eps."""
        return (self.velocity_noise / self.lag_spread_s) ** 2


@dataclass(frozen=True)
class WindowedState:
    """Per axis: memory W (m^2), I (m^2/s), lagged command q (m); the last measured velocity of P
    (m/s, None before the first step), the time since the last gated sample (s) and the number of
    samples used per axis. With the lag fit, per axis also: s = dq / d lag_s (m/s) and the
    memories sum q s (m^2/s), sum s^2 (m^2/s^2), sum s pdot (m^2/s^2)."""

    w: tuple[float, float]
    i: tuple[float, float]
    q: tuple[float, float] = (0.0, 0.0)
    pdot_prev: tuple[float, float] | None = None
    since_gate_s: float = 0.0
    used: tuple[int, int] = (0, 0)
    heading: float | None = None
    s: tuple[float, float] = (0.0, 0.0)
    qs: tuple[float, float] = (0.0, 0.0)
    ss: tuple[float, float] = (0.0, 0.0)
    sp: tuple[float, float] = (0.0, 0.0)
    # The lag fit of these memories, (params, [g_x, g_y, b]): filled by the first ``gain`` and
    # carried by ``step`` while no sample is used (the memories, hence M and v, are then the
    # same floats, so is the solve). A cache: not part of the state's value.
    fit: tuple[Any, tuple[float, ...]] | None = field(default=None, compare=False, repr=False)


@dataclass(frozen=True)
class WindowedEstimator:
    """Windowed least squares on the lagged command ("wls"). Pure: `step` returns a new state."""

    params: WindowedParams = WindowedParams()
    name: str = "wls"
    #: The agent passes the drive's timeline (``Measurement.pieces``) when it has one.
    drive_timeline: ClassVar[bool] = True

    def initial_state(self) -> WindowedState:
        return WindowedState(w=(0.0, 0.0), i=(0.0, 0.0))

    def step(self, state: WindowedState, measurement: Measurement, dt: float) -> WindowedState:
        """One control step over dt (s) with the measured pdot and the command's y."""
        if not isinstance(state, WindowedState):
            raise ValueError(f"state: expected a WindowedState, got {type(state).__name__}")
        m = check_measurement(measurement)
        dt = check_dt(dt)
        if dt == 0.0:
            return state
        p = self.params
        fit = p.lag_spread_s > 0.0
        if m.pieces is not None:
            q, sn, heading = self._through(state, m.pieces)
            # On the drive's timeline a sample can come a fraction of a period after a change
            # of the command, before the measured twist shows that the drive's limits bind
            # (the lockstep pairing reads it a whole period later): a change of the modelled
            # velocity g q beyond max_accel dt holds the samples as a measured one does, once
            # g is estimated (the prior 1 / theta0 can be far off, and would hold a moving
            # robot's first sample back indefinitely).
            jump = False
            if state.used[0] or state.used[1]:
                g = self.gain(state)
                jump = math.hypot(g[0] * (q[0] - state.q[0]), g[1] * (q[1] - state.q[1])) \
                    > p.max_accel * dt
            return self._use(state, m, dt, q, sn, heading, jump)
        follow = 1.0 if p.lag_s == 0.0 else -math.expm1(-dt / p.lag_s)
        q0, s0 = state.q, state.s
        if m.heading is not None and state.heading is not None and follow < 1.0:
            # the drive lags in the robot's frame: the lagged command turns with the robot
            c, s = math.cos(m.heading - state.heading), math.sin(m.heading - state.heading)
            q0 = (c * q0[0] - s * q0[1], s * q0[0] + c * q0[1])
            if fit:
                s0 = (c * s0[0] - s * s0[1], s * s0[0] + c * s0[1])
        if fit:
            # d/d lag of q_k = q_{k-1} + (r_k - q_{k-1}) f(lag), f = 1 - exp(-dt / lag)
            df = -(1.0 - follow) * dt / (p.lag_s * p.lag_s)
            sn = (s0[0] * (1.0 - follow) + (-m.y[0] - q0[0]) * df,
                  s0[1] * (1.0 - follow) + (-m.y[1] - q0[1]) * df)
        else:
            sn = s0
        q = (q0[0] + (-m.y[0] - q0[0]) * follow, q0[1] + (-m.y[1] - q0[1]) * follow)
        return self._use(state, m, dt, q, sn, m.heading)

    def _through(self, state: WindowedState, pieces: tuple[tuple[float, float, float, float], ...]
                 ) -> tuple[tuple[float, float], tuple[float, float], float | None]:
        """q and s = dq / d lag_s at the drive's measurement (step 1 on the drive's timeline,
        ``Measurement.pieces``): from the last sample through each interval (duration d s, y,
        heading) with f = 1 - exp(-d / lag_s), the state turned by the heading change of each
        command first; and the last command's heading."""
        p = self.params
        fit = p.lag_spread_s > 0.0
        q, sv, heading = state.q, state.s, state.heading
        for d, yx, yy, h in pieces:
            if p.lag_s == 0.0:
                q, heading = (-yx, -yy), h
                continue
            if heading is not None and h != heading:
                c, s = math.cos(h - heading), math.sin(h - heading)
                q = (c * q[0] - s * q[1], s * q[0] + c * q[1])
                if fit:
                    sv = (c * sv[0] - s * sv[1], s * sv[0] + c * sv[1])
            heading = h
            follow = -math.expm1(-d / p.lag_s)
            if fit:
                df = -(1.0 - follow) * d / (p.lag_s * p.lag_s)
                sv = (sv[0] * (1.0 - follow) + (-yx - q[0]) * df,
                      sv[1] * (1.0 - follow) + (-yy - q[1]) * df)
            q = (q[0] + (-yx - q[0]) * follow, q[1] + (-yy - q[1]) * follow)
        return q, sv, heading

    def _use(self, state: WindowedState, m: Measurement, dt: float, q: tuple[float, float],
             sn: tuple[float, float], heading: float | None, jump: bool = False
             ) -> WindowedState:
        """Steps 2-3 of one control step over dt (s): gate the sample (q, measured pdot) and add
        it to the memory; ``sn`` the new s, ``heading`` the one the state keeps; ``jump``: the
        modelled velocity changed too fast (gated as a measured change is)."""
        p = self.params
        fit = p.lag_spread_s > 0.0
        pd = m.pdot
        since = state.since_gate_s + dt
        prev = state.pdot_prev
        if prev is None or jump or math.hypot(pd[0] - prev[0], pd[1] - prev[1]) \
                > p.max_accel * dt:
            since = 0.0  # the start from rest counts as a gated sample
        w, i, used = list(state.w), list(state.i), list(state.used)
        qs, ss, sp = list(state.qs), list(state.ss), list(state.sp)
        if since >= p.hold_s:
            lam = math.exp(-dt / p.memory_s)
            for k in range(2):
                if abs(q[k]) >= p.min_reference and q[k] != 0.0:
                    w[k] = lam * w[k] + q[k] * q[k]
                    i[k] = lam * i[k] + q[k] * pd[k]
                    if fit:
                        qs[k] = lam * qs[k] + q[k] * sn[k]
                        ss[k] = lam * ss[k] + sn[k] * sn[k]
                        sp[k] = lam * sp[k] + sn[k] * pd[k]
                    used[k] += 1
        used_t = (used[0], used[1])
        return new_frozen(WindowedState, w=(w[0], w[1]), i=(i[0], i[1]), q=q, pdot_prev=pd,
                          since_gate_s=since, used=used_t, heading=heading,
                          s=sn, qs=(qs[0], qs[1]), ss=(ss[0], ss[1]), sp=(sp[0], sp[1]),
                          fit=state.fit if used_t == state.used else None)

    def theta(self, state: WindowedState) -> FloatArray:
        """Estimate of 1 / (K Kp) per axis, in s: 1 / K_hat."""
        return 1.0 / self.gain(state)

    def gain(self, state: WindowedState) -> FloatArray:
        """K_hat per axis (1/s): I / W, shrunk toward the other axis's I / W with the weight
        ``axis_coupling`` (an axis the robot hardly moves along borrows the other's estimate);
        the prior 1 / theta0 before any used sample; kept in [1 / theta_ceiling, 1 /
        theta_floor]. The model's gain is positive (a drive that answers its command): a fit at
        or below 0, a robot commanded that does not move (a starved world's frozen poses) or
        moves against its command, gives the smallest gain, never the largest, so that such a
        robot's weight shrinks its cell instead of claiming the workspace."""
        p = self.params
        cap, low = 1.0 / p.theta_floor, 1.0 / p.theta_ceiling
        if p.lag_spread_s > 0.0 and (state.used[0] or state.used[1]):
            return np.array([max(low, min(cap, g)) for g in self._lag_fit(state)[:2]])
        raw = [state.i[k] / state.w[k] if state.used[k] else math.nan for k in range(2)]
        out = []
        for k in range(2):
            other = raw[1 - k]
            if state.used[k] == 0 and state.used[1 - k] == 0:
                g = 1.0 / p.theta0[k]
            elif state.used[1 - k] == 0:
                g = raw[k]
            else:
                g = (state.i[k] + p.axis_coupling * other) / (state.w[k] + p.axis_coupling)
            out.append(max(low, min(cap, g)))
        return np.array(out)

    def lag_fit(self, state: WindowedState) -> FloatArray:
        """(g_x, g_y, b) of the lag fit (module docstring, step 5): the equilibrium of the
        three-neuron Hopfield network with connection matrix M and bias v, M (g_x, g_y, b) = v
        (1/s, 1/s, dimensionless; b / g is the lag error eps in s). An axis without a used sample
        takes the other's gain through the coupling (or the prior 1 / theta0 without one)."""
        return np.array(self._lag_fit(state))

    def _lag_fit(self, state: WindowedState) -> tuple[float, ...]:
        """:meth:`lag_fit` as floats: M and v as lists, one LAPACK solve (``_solve3``), kept in
        the state (``WindowedState.fit``) for the states that carry the same memories."""
        p = self.params
        if state.fit is not None and state.fit[0] is p:
            return state.fit[1]
        x = tuple(self._solve_lag_fit(state))
        object.__setattr__(state, "fit", (p, x))  # a cache of a frozen state (its docstring)
        return x

    def _solve_lag_fit(self, state: WindowedState) -> list[float]:
        """The lag fit's M and v of ``state``'s memories, solved."""
        p = self.params
        c = p.axis_coupling
        w, qs = state.w, state.qs
        m = [[w[0] + c, -c, qs[0]], [-c, w[1] + c, qs[1]],
             [qs[0], qs[1], state.ss[0] + state.ss[1] + p.lag_ridge]]
        v = [state.i[0], state.i[1], 0.0 + state.sp[0] + state.sp[1]]
        for k in range(2):
            if state.used[k] == 0 and c == 0.0:
                m[k][k], m[k][2], m[2][k], v[k] = 1.0, 0.0, 0.0, 1.0 / p.theta0[k]
        return _solve3(m, v)
