"""Kobuki drive kinematics: (v, omega) to the BaseControl (speed, radius) pair and back.

``velocity_to_speed_radius`` follows kobuki_core's DiffDrive::velocityCommands exactly (same
special cases, same float operations, saturation to int16 and truncation toward zero).
``speed_radius_to_velocity`` is the base's side, as the emulator executes it.
"""

from __future__ import annotations

import math

WHEELBASE_M = 0.23
WHEEL_RADIUS_M = 0.035
TICK_TO_RAD = 0.002436916871363930
TICKS_PER_M = 11724.41658
EPSILON = 1e-4
INT16_MIN, INT16_MAX = -0x8000, 0x7FFF


def _bound(value: float) -> int:
    """Saturate to int16 and truncate toward zero, as a C cast after clamping."""
    if value > INT16_MAX:
        return INT16_MAX
    if value < INT16_MIN:
        return INT16_MIN
    return int(value)


def velocity_to_speed_radius(v: float, omega: float, wheelbase_m: float = WHEELBASE_M
                             ) -> tuple[int, int]:
    """BaseControl (speed mm/s, radius mm) for a body twist (v m/s, omega rad/s).

    Radius 0 means straight, 1 means spin in place (speed is then the wheel speed), otherwise the
    speed is that of the outer wheel and a positive radius puts the arc centre on the left.
    """
    v = float(v)
    omega = float(omega)
    if not (math.isfinite(v) and math.isfinite(omega)):
        raise ValueError(f"velocity command ({v}, {omega}) is not finite")
    if abs(omega) < EPSILON:
        return _bound(1000.0 * v), 0
    radius = v * 1000.0 / omega
    if abs(v) < EPSILON or abs(radius) <= 1.0:
        return _bound(1000.0 * wheelbase_m * omega / 2.0), 1
    if radius > 0.0:
        speed = (radius + 1000.0 * wheelbase_m / 2.0) * omega
    else:
        speed = (radius - 1000.0 * wheelbase_m / 2.0) * omega
    return _bound(speed), _bound(radius)


def speed_radius_to_velocity(speed_mm_s: int, radius_mm: int, wheelbase_m: float = WHEELBASE_M
                             ) -> tuple[float, float]:
    """Body twist (v m/s, omega rad/s) that the base executes for a BaseControl command."""
    half_b = 1000.0 * wheelbase_m / 2.0
    if radius_mm == 0:
        return speed_mm_s / 1000.0, 0.0
    if radius_mm == 1:
        return 0.0, speed_mm_s / half_b
    outer = radius_mm + half_b if radius_mm > 0 else radius_mm - half_b
    omega = speed_mm_s / outer
    return omega * radius_mm / 1000.0, omega


def wheel_speeds(v: float, omega: float, wheelbase_m: float = WHEELBASE_M) -> tuple[float, float]:
    """Left and right wheel rim speeds (m/s) of a body twist."""
    return v - omega * wheelbase_m / 2.0, v + omega * wheelbase_m / 2.0
