"""Exact flow of one Hopfield neuron over a control step (eqs. 10-13 for one axis).

The estimator's model is diagonal (eq. 23), so the network splits into one neuron per axis:

    dx/dt = -(w s + i),   s = alpha tanh(x / beta),   w = a^2,   i = -a y        (eqs. 12, 13, 26, 27)

with a = -pdot (m/s) and y = P - C (m). Over one control step the measurement (a, y) is held
constant (zero-order hold), so the neuron is a scalar autonomous ODE. Its right-hand side is
non-increasing in x, so every trajectory is monotone. When m = y / a satisfies |m| < alpha
there is one stable equilibrium, s* = m, x* = beta artanh(m / alpha), and the flow has a closed
form: with u = x / beta, u* = x* / beta, d = u - u* and k = m / alpha,

    sinh(d(t)) exp(k d(t)) = sinh(d(0)) exp(k d(0)) exp(-c t),   c = w (alpha^2 - m^2) / (alpha beta)

(integrate du / (tanh u - k) once). The left side is strictly increasing in d, so d(t) keeps the
sign of d(0) and shrinks: the step can never overshoot the equilibrium, for any step length. The
equation is solved for d(t) to rounding by a bracketed Newton iteration on ln|d|.

When |m| >= alpha (a measurement that no positive gain below alpha can explain, e.g. a nearly
stalled robot far from its target) there is no equilibrium; the right-hand side then has one sign
everywhere and the step uses classical Runge-Kutta sub-steps, each short enough that both the
local rate times the sub-step and the travel of x / beta stay <= 0.05 (at most 2000 sub-steps);
every stage moves x the same way, so it cannot reverse. This case is not stiff in practice:
|y| >= alpha |a| bounds the rate w alpha / beta by y^2 / (alpha beta), about 0.03 /s for y = 10 m at
the paper's alpha and beta, so one sub-step is the rule.
"""

from __future__ import annotations

import math

from ..kernels import njit

_LN2 = math.log(2.0)
_MAX_ITER = 200
_RK4_RATE_STEP = 0.05
_RK4_MAX_SUBSTEPS = 2000
_LOG_UNDERFLOW = -745.0  # exp() of anything below is 0 in double precision


def _check(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: must be a real number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name}: must be finite, got {v}")
    return v


@njit(cache=True)
def _log_sinh_exp(z: float) -> float:
    """ln(sinh(e^z)) without overflow or loss of precision for small e^z."""
    if z < -20.0:
        d = math.exp(z)
        return z + d * d / 6.0
    d = math.exp(z)
    if d < 20.0:
        return math.log(math.sinh(d))
    return d - _LN2 + math.log1p(-math.exp(-2.0 * d))


@njit(cache=True)
def _dlog_sinh_exp(z: float) -> float:
    """Derivative of _log_sinh_exp: e^z coth(e^z)."""
    if z < -20.0:
        d = math.exp(z)
        return 1.0 + d * d / 3.0
    d = math.exp(z)
    return d / math.tanh(d)


@njit(cache=True)
def _solve_log_distance(z0: float, kappa: float, target: float) -> float:
    """Solve phi(z) = target for z <= z0, phi(z) = ln sinh(e^z) + kappa e^z, |kappa| < 1.

    phi is strictly increasing (phi' = e^z (coth e^z + kappa) > 0) and phi(z0) > target. The root
    is bracketed by [target - 2 e^z0, z0] because phi(z) <= z + 2 e^z.
    """
    hi = z0
    lo = target - 2.0 * math.exp(z0)
    z = lo if lo > target else target  # min(max(target, lo), hi) as Python evaluates it
    if hi < z:
        z = hi  # phi(z) ~ z for a small distance
    for _ in range(_MAX_ITER):
        f = _log_sinh_exp(z) + kappa * math.exp(z) - target
        if f == 0.0:
            return z
        if f > 0.0:
            hi = z
        else:
            lo = z
        fp = _dlog_sinh_exp(z) + kappa * math.exp(z)
        zn = z - f / fp
        if not lo < zn < hi:
            zn = 0.5 * (lo + hi)
        if abs(zn - z) <= 4e-16 * max(1.0, abs(z)):
            return zn
        z = zn
    return z


@njit(cache=True)
def _rk4_no_equilibrium(x0: float, w: float, i: float, dt: float, alpha: float, beta: float) -> float:
    # (|i| + w alpha) / beta bounds both the local rate w alpha / beta and the speed of x / beta.
    load = (abs(i) + w * alpha) / beta * dt
    n = _RK4_MAX_SUBSTEPS
    if math.isfinite(load):
        q = load / _RK4_RATE_STEP  # compared as a float: a huge load must not overflow an int
        if q < _RK4_MAX_SUBSTEPS:
            n = max(1, int(math.ceil(q)))
    h = dt / n
    wa = w * alpha
    x = x0
    for _ in range(n):  # g(x) = -(wa tanh(x / beta) + i)
        k1 = -(wa * math.tanh(x / beta) + i)
        k2 = -(wa * math.tanh((x + 0.5 * h * k1) / beta) + i)
        k3 = -(wa * math.tanh((x + 0.5 * h * k2) / beta) + i)
        k4 = -(wa * math.tanh((x + h * k3) / beta) + i)
        x += h * (k1 + 2.0 * k2 + 2.0 * k3 + k4) / 6.0
    return x


@njit(cache=True, export=True)
def _flow(x0: float, a: float, y: float, dt: float, alpha: float, beta: float) -> float:
    """Unchecked core of `neuron_flow`: finite arguments, dt >= 0, alpha > 0, beta > 0, x0 / beta finite."""
    u0 = x0 / beta
    w = a * a
    if dt == 0.0 or w == 0.0:
        return x0
    m = y / a
    k = m / alpha
    if not abs(k) < 1.0:
        return _rk4_no_equilibrium(x0, w, -a * y, dt, alpha, beta)
    u_star = math.atanh(k)
    d0 = u0 - u_star
    if d0 == 0.0:
        return x0
    sign = 1.0 if d0 > 0.0 else -1.0
    kappa = sign * k
    z0 = math.log(abs(d0))
    decay = w * alpha * (1.0 - k) * (1.0 + k) / beta * dt  # c dt
    target = _log_sinh_exp(z0) + kappa * abs(d0) - decay
    if not target > _LOG_UNDERFLOW:
        return beta * u_star
    z1 = _solve_log_distance(z0, kappa, target)
    e1, ad0 = math.exp(z1), abs(d0)
    d1 = ad0 if ad0 < e1 else e1  # min(exp(z1), |d0|) as Python evaluates it
    return beta * (u_star + sign * d1)


@njit(cache=True, export=True)
def _flow_pair(x: tuple[float, float], a: tuple[float, float], y: tuple[float, float], dt: float,
               alpha: float, beta: float) -> tuple[float, float]:
    """`_flow` of both axes: x, a, y are (x axis, y axis) pairs."""
    return _flow(x[0], a[0], y[0], dt, alpha, beta), _flow(x[1], a[1], y[1], dt, alpha, beta)


def _check_u0(x0: float, beta: float) -> None:
    if not math.isfinite(x0 / beta):
        raise ValueError(f"x0: x0 / beta overflows ({x0} / {beta})")


def neuron_flow(x0: float, a: float, y: float, dt: float, alpha: float, beta: float) -> float:
    """State x(dt) of one neuron of eq. 12 started at x0, with W = a^2 and I = -a y held fixed.

    x0: neuron input (units of beta); a = -pdot (m/s, eq. 23); y = P - C (m, eq. 24);
    dt >= 0 (s); alpha > 0 (s), beta > 0 (m^2) as in eq. 13.

    Guarantee: with an equilibrium (a != 0, |y / a| < alpha) the result is the exact solution to
    rounding and lies between x0 and x* = beta artanh(y / (a alpha)) for every dt, so the discrete
    estimator has the continuous one's fixed point (no bias) and cannot oscillate or diverge. With
    a = 0 there is no information (W = I = 0) and x0 is returned.
    """
    x0 = _check("x0", x0)
    a = _check("a", a)
    y = _check("y", y)
    dt = _check("dt", dt)
    alpha = _check("alpha", alpha)
    beta = _check("beta", beta)
    if dt < 0.0:
        raise ValueError(f"dt: must be >= 0, got {dt}")
    if alpha <= 0.0:
        raise ValueError(f"alpha: must be > 0, got {alpha}")
    if beta <= 0.0:
        raise ValueError(f"beta: must be > 0, got {beta}")
    _check_u0(x0, beta)
    return _flow(x0, a, y, dt, alpha, beta)


def neuron_flow_pair(x: tuple[float, float], a: tuple[float, float], y: tuple[float, float],
                     dt: float, alpha: float, beta: float) -> tuple[float, float]:
    """Both axes of the diagonal network at once; the arguments must already be valid floats
    (a `Measurement`, an estimator state and parameters), only the x0 / beta overflow is checked."""
    _check_u0(x[0], beta)
    _check_u0(x[1], beta)
    return _flow_pair(x, a, y, dt, alpha, beta)
