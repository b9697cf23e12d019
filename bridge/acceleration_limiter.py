"""Optional acceleration limiter on (v, omega), as kobuki_core's AccelerationLimiter (per axis,
per send); the drive core applies it for every backend.

Each axis moves toward its target by at most ``accel * dt`` upward and ``decel * dt`` downward
(signed rates, as kobuki_core: increases of v or omega are bounded by the acceleration, decreases
by the deceleration, whatever the sign of the velocity). Defaults 0.5 m/s^2, 3.5 rad/s^2 and
decelerations 1.2 times those. Safety stops bypass the limiter (see ``bridge.core``).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class LimiterConfig:
    """Limits (m/s^2, rad/s^2, magnitudes) of the acceleration limiter."""

    linear_accel: float = 0.5
    angular_accel: float = 3.5
    linear_decel: float = 0.6
    angular_decel: float = 4.2


class AccelerationLimiter:
    """Rate-limits (v, omega) commands; time is passed in (s, any monotonic origin)."""

    def __init__(self, config: LimiterConfig | None = None) -> None:
        self.config = config or LimiterConfig()
        self.v = 0.0
        self.omega = 0.0
        self._last_t: float | None = None

    def reset(self, v: float = 0.0, omega: float = 0.0, now: float | None = None) -> None:
        """Set the limiter state (after a safety stop the base is commanded to 0)."""
        self.v, self.omega, self._last_t = v, omega, now

    def limit(self, v: float, omega: float, now: float) -> tuple[float, float]:
        """Limited (v m/s, omega rad/s) at time ``now`` (s) toward the target (v, omega)."""
        if self._last_t is None:
            dt = 0.0
        else:
            dt = max(0.0, now - self._last_t)
        self._last_t = now
        c = self.config
        self.v = _axis(self.v, v, dt, c.linear_accel, c.linear_decel)
        self.omega = _axis(self.omega, omega, dt, c.angular_accel, c.angular_decel)
        return self.v, self.omega


def _axis(last: float, target: float, dt: float, accel: float, decel: float) -> float:
    if target > last:
        return min(target, last + abs(accel) * dt)
    if target < last:
        return max(target, last - abs(decel) * dt)
    return target
