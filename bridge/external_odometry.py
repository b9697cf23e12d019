"""The bridge frame over a base's own odometry frame, for a base that integrates its odometry
itself (the ROS 2 backend's ``odom`` topic).

The drive core reads and moves it like any odometry (``bridge.core.BaseOdometry``); the backend
feeds it the base's samples with ``update``.
"""

from __future__ import annotations

import math

from swarm.angles import wrap_angle


class ExternalOdometry:
    """The bridge frame over a base's own odometry frame (the ROS 2 backend's ``odom`` topic).

    The bridge pose is ``anchor (+) inverse(baseline) (+) odom``: the first sample after
    ``reinit`` (a (re)connect) becomes the baseline, so the pose starts at the anchor
    (``initial_pose``, then each fix) and never jumps when the base restarts its odometry.
    ``distance`` sums the travelled path. A sample that moves more than ``max_jump_m`` from
    the previous one is ignored; ``max_bad`` of them in a row re-baseline.
    """

    def __init__(self, max_jump_m: float = 0.5, max_bad: int = 3) -> None:
        self.max_jump_m = float(max_jump_m)
        self.max_bad = int(max_bad)
        self.x = self.y = self.theta = 0.0
        self.v = self.omega = 0.0
        self.distance = 0.0
        self._anchor = (0.0, 0.0, 0.0)
        self._base: tuple[float, float, float] | None = None
        self._last: tuple[float, float, float] | None = None
        self._bad = 0

    def reinit(self) -> None:
        """Forget the odometry frame: the next sample becomes the baseline (pose kept)."""
        self._anchor = (self.x, self.y, self.theta)
        self._base = self._last = None
        self._bad = 0
        self.v = self.omega = 0.0

    def set_pose(self, x: float, y: float, theta: float) -> None:
        """Put the robot at (x, y, theta) in the bridge frame now (start pose, a fix)."""
        self.x, self.y, self.theta = float(x), float(y), wrap_angle(float(theta))
        self._anchor = (self.x, self.y, self.theta)
        self._base = self._last

    def update(self, x: float, y: float, theta: float, v: float, omega: float) -> bool:
        """Take one odometry sample (odom frame m, rad; twist m/s, rad/s); False if ignored."""
        vals = (x, y, theta, v, omega)
        if not all(isinstance(a, (int, float)) and math.isfinite(a) for a in vals):
            return False
        x, y, theta = float(x), float(y), float(theta)
        if self._last is not None:
            step = math.hypot(x - self._last[0], y - self._last[1])
            if step > self.max_jump_m:
                self._bad += 1
                if self._bad < self.max_bad:
                    return False
                self.reinit()  # the base restarted its odometry: re-baseline
            else:
                self.distance += step
        self._bad = 0
        if self._base is None:
            self._base = (x, y, theta)
        bx, by, bth = self._base
        dx, dy = x - bx, y - by
        c, s = math.cos(-bth), math.sin(-bth)
        rx, ry, rth = c * dx - s * dy, s * dx + c * dy, theta - bth  # odom relative to baseline
        ax, ay, ath = self._anchor
        c, s = math.cos(ath), math.sin(ath)
        self.x, self.y = ax + c * rx - s * ry, ay + s * rx + c * ry
        self.theta = wrap_angle(ath + rth)
        self.v, self.omega = float(v), float(omega)
        self._last = (x, y, theta)
        return True
