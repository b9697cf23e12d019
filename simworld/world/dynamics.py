"""Unicycle robots: exact zero-order-hold integration, the offset point P, the true actuation gain.

Units: metres, seconds, radians. Poses are arrays ``[..., 3]`` of ``(x, y, theta)`` (the wheel-axle
centre and heading); wheel-level commands are arrays ``[..., 2]`` of ``(v, omega)`` in m/s and rad/s.
Every function is vectorised over the leading axes (one row per robot).

Gain model (what a robot's estimator must learn, paper eqs. 16-21). The agent commands ``(v_c,
omega_c)``, which by eq. 14 corresponds to the commanded velocity of the offset point P,
``u = R(theta) [v_c, l omega_c]`` (the inverse of eq. 14). The robot's actuation scales that velocity
per WORLD axis by its true gain ``K = diag(kx, ky)``, so P actually moves with ``K u``; eq. 14 maps
``K u`` back to the wheel-level ``(v_a, omega_a)`` the robot executes, which is finally saturated to
the robot's physical limits (``swarm.control.saturate``, a common factor on ``v`` and ``omega`` so
that P keeps its direction and only slows down). Without saturation, at every instant

    pdot_P = K R(theta) [v_c, l omega_c],

i.e. P moves K times as fast (per axis) as the held command would move it with a nominal robot.

A command is held constant over a control period (zero-order hold). :class:`World` re-applies the
gain map at the current heading at every physics sub-step, then integrates each sub-step exactly
(:func:`integrate_unicycle`). For an isotropic gain ``kx = ky = k`` the map is heading-independent,
``(v_a, omega_a) = k (v_c, omega_c)``, so the result is the exact arc whatever the physics rate; for
an anisotropic gain the physics rate sets how closely the piecewise-constant heading follows the
continuous model above.

The vectorised functions below are the reference formulas; :func:`step_poses` and :meth:`World.step`
run the same arithmetic, in the same order, in one compiled kernel over robots and sub-steps. The
kinematic maps the robot side has too are not written again here: the offset point, eq. 14 and the
saturation are ``swarm.control``'s (its compiled cores in the kernel), the wrap of headings is
``swarm.angles.wrap_angle``.
"""

from __future__ import annotations

import math
import operator

import numpy as np
from numpy.typing import ArrayLike, NDArray

from swarm.angles import wrap_angle
from swarm.arrays import FloatMatrix
from swarm.control import (
    _from_point_velocity_core,
    _saturate_core,
    offset_point,
    saturate,
    unicycle_from_point_velocity,
)
from swarm.kernels import njit
from swarm.mission.scenario import DEFAULT_PHYSICS_HZ, TURTLEBOT2_OMEGA_MAX, TURTLEBOT2_V_MAX

_SERIES_BELOW = 1e-4  # |a| below which sin(a)/a is taken from its series (error < a^4/120 < 1e-17)

#: ``wrap_angle`` compiled for the world's kernel (the same function).
_wrap_angle = njit(cache=True)(wrap_angle)


def _sin_over(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """sin(a) / a, equal to 1 at a = 0 and free of 0/0 near it."""
    small = np.abs(a) < _SERIES_BELOW
    safe = np.where(small, 1.0, a)
    return np.where(small, 1.0 - a * a / 6.0, np.sin(safe) / safe)


def integrate_unicycle(poses: ArrayLike, commands: ArrayLike, dt: float) -> NDArray[np.float64]:
    """Poses after holding ``(v, omega)`` constant for ``dt`` seconds, integrated exactly.

    Solves x' = v cos th, y' = v sin th, th' = omega in closed form: the robot moves along the
    chord of its arc, of length ``v dt sin(omega dt / 2) / (omega dt / 2)``, in the direction of the
    mid-step heading ``th + omega dt / 2``. This form has no ``v / omega`` and no difference of
    sines, so the straight-line limit ``omega -> 0`` is reached without cancellation. The returned
    heading is wrapped into [-pi, pi).
    """
    p = np.asarray(poses, dtype=float)
    c = np.asarray(commands, dtype=float)
    v, omega = c[..., 0], c[..., 1]
    half = 0.5 * omega * dt
    chord = v * dt * _sin_over(half)
    mid = p[..., 2] + half
    out = np.empty(np.broadcast_shapes(p.shape, c.shape[:-1] + (3,)))
    out[..., 0] = p[..., 0] + chord * np.cos(mid)
    out[..., 1] = p[..., 1] + chord * np.sin(mid)
    out[..., 2] = wrap_angle(p[..., 2] + omega * dt)
    return out


def offset_velocity(poses: ArrayLike, commands: ArrayLike, l: float) -> NDArray[np.float64]:
    """World-frame velocity of P produced by ``(v, omega)`` (m/s): the inverse of eq. 14.

    ``pdot = R(th) [v, l omega]``, i.e. ``(v cos th - l omega sin th, v sin th + l omega cos th)``.
    """
    p = np.asarray(poses, dtype=float)
    c = np.asarray(commands, dtype=float)
    th = p[..., 2]
    cos, sin = np.cos(th), np.sin(th)
    v, lw = c[..., 0], l * c[..., 1]
    return np.stack([v * cos - lw * sin, v * sin + lw * cos], axis=-1)


def apply_actuation_gain(poses: ArrayLike, commands: ArrayLike, gains: ArrayLike, l: float) -> NDArray[np.float64]:
    """Wheel-level ``(v, omega)`` actually executed for the command, before saturation.

    The command's P velocity (inverse of eq. 14) is scaled per world axis by ``gains = (kx, ky)``
    and mapped back by eq. 14, so the executed motion gives P the velocity ``K u`` (eqs. 16-21).
    """
    u = offset_velocity(poses, commands, l)
    theta = np.asarray(poses, dtype=float)[..., 2]
    v, omega = unicycle_from_point_velocity(np.asarray(gains, dtype=float) * u, theta, l)
    return np.stack([v, omega], axis=-1)


def actuate(
    poses: ArrayLike, commands: ArrayLike, gains: ArrayLike, l: float, v_max: float, omega_max: float
) -> NDArray[np.float64]:
    """Executed ``(v, omega)``: the true gain applied to the command, then the physical limits."""
    executed = apply_actuation_gain(poses, commands, gains, l)
    v, omega, _ = saturate(executed[..., 0], executed[..., 1], v_max, omega_max)
    return np.stack([v, omega], axis=-1)


def substep_count(dt: float, physics_hz: float) -> int:
    """Number of equal physics sub-steps for a period of ``dt`` s at ``physics_hz`` (at least 1)."""
    return max(1, math.ceil(dt * physics_hz - 1e-9))


@njit(cache=True)
def _arc(x: float, y: float, th: float, v: float, w: float, h: float
         ) -> tuple[float, float, float]:
    """The pose (m, m, rad) after h s along the exact arc of (v, omega), as
    :func:`integrate_unicycle`: the chord along the mid-step heading; for the worlds' kernels."""
    half = 0.5 * w * h
    if abs(half) < _SERIES_BELOW:
        so = 1.0 - half * half / 6.0
    else:
        so = math.sin(half) / half
    chord = v * h * so
    mid = th + half
    return x + chord * math.cos(mid), y + chord * math.sin(mid), _wrap_angle(th + w * h)


@njit(cache=True)
def _actuated_twist(th: float, v_c: float, w_c: float, kx: float, ky: float, l: float,
                    v_max: float, omega_max: float) -> tuple[float, float]:
    """The twist (m/s, rad/s) the wheels execute for the command (v_c, w_c) at heading th (rad):
    the command's P velocity (eq. 14) times the gain per world axis, mapped back (eq. 15) and
    saturated with one common factor, as :func:`actuate` does; for the worlds' kernels."""
    cos, sin = math.cos(th), math.sin(th)
    lw = l * w_c
    ux = kx * (v_c * cos - lw * sin)
    uy = ky * (v_c * sin + lw * cos)
    v, w = _from_point_velocity_core(ux, uy, th, l)
    v, w, _ = _saturate_core(v, w, v_max, omega_max)
    return v, w


@njit(cache=True)
def _step_kernel(
    poses: FloatMatrix,
    commands: FloatMatrix,
    gains: FloatMatrix,
    h: float,
    substeps: int,
    l: float,
    v_max: float,
    omega_max: float,
    out_poses: FloatMatrix,
    out_executed: FloatMatrix,
) -> None:
    """Per robot, ``substeps`` times: :func:`actuate` then :func:`integrate_unicycle` over ``h`` s.

    Same operations as the vectorised functions, scalar by scalar; ``out_*`` may alias the inputs.
    """
    for i in range(poses.shape[0]):
        x, y, th = poses[i, 0], poses[i, 1], poses[i, 2]
        v_c, w_c = commands[i, 0], commands[i, 1]
        kx, ky = gains[i, 0], gains[i, 1]
        v, w = 0.0, 0.0
        for _ in range(substeps):
            v, w = _actuated_twist(th, v_c, w_c, kx, ky, l, v_max, omega_max)
            x, y, th = _arc(x, y, th, v, w, h)
        out_poses[i, 0], out_poses[i, 1], out_poses[i, 2] = x, y, th
        out_executed[i, 0], out_executed[i, 1] = v, w


def _kernel_array(a: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """``a`` broadcast to ``shape`` as a writable C-contiguous float array (one compiled layout)."""
    if a.shape == shape and a.flags.c_contiguous and a.flags.writeable:
        return a
    return np.array(np.broadcast_to(a, shape), dtype=float, order="C")


def step_poses(
    poses: ArrayLike,
    commands: ArrayLike,
    gains: ArrayLike,
    dt: float,
    *,
    l: float,
    v_max: float = TURTLEBOT2_V_MAX,
    omega_max: float = TURTLEBOT2_OMEGA_MAX,
    substeps: int = 1,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Poses after holding ``commands`` for ``dt`` s, and the (v, omega) executed in the last sub-step.

    The period is cut into ``substeps`` equal parts; in each, :func:`actuate` maps the held command
    at the current heading and :func:`integrate_unicycle` integrates it exactly.
    """
    p = np.asarray(poses, dtype=float)
    h = dt / substeps
    substeps = operator.index(substeps)
    if substeps <= 0:
        return p, np.zeros(p.shape[:-1] + (2,))
    c = np.asarray(commands, dtype=float)
    g = np.asarray(gains, dtype=float)
    if p.shape[-1:] != (3,) or c.shape[-1:] != (2,):
        raise ValueError(f"poses, commands: expected shapes (..., 3) and (..., 2), got {p.shape} and {c.shape}")
    lead = np.broadcast_shapes(p.shape[:-1], c.shape[:-1], g.shape[:-1])
    n = math.prod(lead)
    pk = _kernel_array(p, lead + (3,)).reshape(n, 3)
    ck = _kernel_array(c, lead + (2,)).reshape(n, 2)
    gk = _kernel_array(g, lead + (2,)).reshape(n, 2)
    out = np.empty((n, 3))
    executed = np.empty((n, 2))
    _step_kernel(pk, ck, gk, float(h), substeps, float(l), float(v_max), float(omega_max), out, executed)
    return out.reshape(lead + (3,)), executed.reshape(lead + (2,))


def _positive(name: str, value: float) -> float:
    value = float(value)
    if not value > 0.0:
        raise ValueError(f"{name}: must be > 0, got {value!r}")
    return value


class TrueState:
    """What every simulated world tells of its robots' truth, from its ``_poses`` (n, 3),
    ``_gains`` (n, 2) and ``_time`` (s): the ideal ``World`` and ``kobuki.KobukiWorld``."""

    _poses: np.ndarray
    _gains: np.ndarray
    _time: float

    @property
    def n(self) -> int:
        """Number of robots."""
        return len(self._poses)

    @property
    def time(self) -> float:
        """Simulated time since construction (s)."""
        return self._time

    @property
    def poses(self) -> np.ndarray:
        """Copy of the true poses ``(n, 3)`` (m, m, rad)."""
        return self._poses.copy()

    @property
    def gains(self) -> np.ndarray:
        """The true per-axis actuation gains ``(n, 2)`` (read-only)."""
        return self._gains


def checked_period(commands: ArrayLike, n: int, dt: float) -> tuple[NDArray[np.float64], float]:
    """``commands`` as an ``(n, 2)`` float array of (v, omega) and ``dt`` (s) as a float, both
    checked (finite, the shape, dt >= 0): what every world's ``step`` takes; ValueError otherwise."""
    c = np.asarray(commands, dtype=float)
    if c.shape != (n, 2):
        raise ValueError(f"commands: expected shape ({n}, 2), got {c.shape}")
    if not np.isfinite(c).all():
        raise ValueError("commands: contain NaN or infinite values")
    dt = float(dt)
    if not (math.isfinite(dt) and dt >= 0.0):
        raise ValueError(f"dt: must be finite and >= 0, got {dt!r}")
    return c, dt


class World(TrueState):
    """The true state of n unicycle robots, advanced one control period at a time.

    This is the simulator's ground truth: agents never read it directly (they see poses through the
    localisation model and do not know ``gains``).
    """

    def __init__(
        self,
        poses: ArrayLike,
        gains: ArrayLike,
        *,
        l: float,
        v_max: float = TURTLEBOT2_V_MAX,
        omega_max: float = TURTLEBOT2_OMEGA_MAX,
        physics_hz: float = DEFAULT_PHYSICS_HZ,
    ) -> None:
        p = np.array(poses, dtype=float, order="C")  # C order: the layout the step kernel is compiled for
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"poses: expected shape (n, 3), got {p.shape}")
        if not np.all(np.isfinite(p)):
            raise ValueError("poses: contain NaN or infinite values")
        try:
            g = np.array(np.broadcast_to(np.asarray(gains, dtype=float), (len(p), 2)))
        except ValueError:
            raise ValueError(f"gains: expected shape ({len(p)}, 2), got {np.shape(gains)}") from None
        if not np.all(np.isfinite(g)) or np.any(g <= 0.0):
            raise ValueError("gains: must be finite and > 0")
        self.l = _positive("l", l)
        self.v_max = _positive("v_max", v_max)
        self.omega_max = _positive("omega_max", omega_max)
        self.physics_hz = _positive("physics_hz", physics_hz)
        p[:, 2] = wrap_angle(p[:, 2])
        self._poses = p
        self._gains = g
        self._gains.setflags(write=False)
        self._kernel_gains = np.array(g, order="C")  # private writable copy: one compiled kernel layout
        self._executed = np.zeros((len(p), 2))
        self._time = 0.0

    @property
    def executed(self) -> np.ndarray:
        """Copy of the (v, omega) executed during the last physics sub-step ``(n, 2)`` (m/s, rad/s)."""
        return self._executed.copy()

    @property
    def measured_twist(self) -> np.ndarray:
        """The twist the agent measures ``(n, 2)``: with ideal sensing, the executed one."""
        return self._executed.copy()

    #: Speeds (m/s, rad/s) at or below which a base counts as stopped: the ideal drive stops
    #: exactly.
    STOP_TOLERANCE = (0.0, 0.0)

    def stop_time(self, vw: ArrayLike) -> np.ndarray:
        """Seconds a base running at ``vw`` ``(n, 2)`` (m/s, rad/s) needs, once commanded
        (0, 0), to be within :attr:`STOP_TOLERANCE`: 0, the ideal drive executes each command
        at once."""
        return np.zeros(len(np.asarray(vw)))

    def offset_points(self) -> np.ndarray:
        """True positions of the offset points P ``(n, 2)`` (m)."""
        return offset_point(self._poses, self.l)

    def offset_velocities(self) -> np.ndarray:
        """True velocities of P during the last physics sub-step, at the current heading (m/s)."""
        return offset_velocity(self._poses, self._executed, self.l)

    def step(self, commands: ArrayLike, dt: float) -> NDArray[np.float64]:
        """Hold ``commands`` ``(n, 2)`` of (v, omega) for ``dt`` s; return the new true poses.

        The period runs as :func:`substep_count` sub-steps at about ``physics_hz``.
        """
        c, dt = checked_period(commands, self.n, dt)
        if dt == 0.0:
            return self.poses
        substeps = substep_count(dt, self.physics_hz)
        if not (c.flags.c_contiguous and c.flags.writeable):
            c = np.array(c, order="C")
        # step_poses, in place (the poses and the executed command are private, handed out as copies)
        _step_kernel(self._poses, c, self._kernel_gains, dt / substeps, substeps, self.l, self.v_max,
                     self.omega_max, self._poses, self._executed)
        self._time += dt
        return self.poses
