"""Position fixes from ROS 2 localisation (no rclpy here): AMCL's ``amcl_pose``
(geometry_msgs/PoseWithCovarianceStamped) or a motion-capture pose (geometry_msgs/PoseStamped).

``FixReader.read(msg, now, speed)`` turns one message into a ``PositionFix`` (x, y m, theta rad
in the workspace frame, radius m) or a rejection with its reason:

- **frame**: ``header.frame_id`` must be ``frame`` (e.g. "map"; "" accepts any). The fix frame
  is placed in the workspace frame by ``origin`` (its x, y m, theta rad there).
- **radius**, a k-sigma bound: with Sigma the 2x2 x-y block of the pose covariance
  (row-major 6x6, entries 0, 1, 6, 7), ``r = max(floor, k * sqrt(lambda_max(Sigma)))``. The
  disk of that radius contains the k-sigma ellipse of the position error, so for a Gaussian
  error it holds the true position with probability at least ``1 - exp(-k^2 / 2)`` (k = 3:
  98.9 %; chi-square with 2 degrees of freedom). A PoseStamped carries no covariance: its
  radius is ``floor`` (``fix_radius``, the motion-capture system's accuracy).
- **age**: ``now - header.stamp`` (ROS time, s) must lie in ``[-max_age_s, max_age_s]``; an
  unset stamp (0) cannot be aged and is rejected. The robot kept moving since the stamp, so
  ``speed * age`` (m) is added to the radius.
- **malformed**: a non-finite field, a negative variance or a covariance block that is not
  positive semi-definite, or a zero quaternion. A quaternion that is not unit length is
  normalised by the heading formula; its heading is taken.

Rejections are returned as ``(None, reason)`` with reason ``frame``, ``stale``, ``future``,
``unstamped`` or ``malformed``; the backend counts them (``backend_fix_rej_<reason>``) and
publishes a ``rejected_fix`` event.
"""

from __future__ import annotations

import math
from typing import Any

from ..link import PositionFix

#: Reasons a fix is rejected.
FIX_REJECTIONS = ("frame", "stale", "future", "unstamped", "malformed")


def heading_of(q: Any) -> float:
    """Heading (rad) of a geometry_msgs/Quaternion of any length (the formula is invariant to
    scale); NaN for a zero or non-finite one."""
    x, y, z, w = (float(q.x), float(q.y), float(q.z), float(q.w))
    n = x * x + y * y + z * z + w * w
    if not (math.isfinite(n) and n > 1e-12):
        return math.nan
    return math.atan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)


def xy_sigma_max(cov: Any) -> float:
    """sqrt of the largest eigenvalue (m) of the x-y block of a row-major 6x6 covariance (m^2);
    NaN when the block is not a valid covariance (non-finite, negative variance, not PSD)."""
    try:
        a, b1, b2, d = float(cov[0]), float(cov[1]), float(cov[6]), float(cov[7])
    except (IndexError, TypeError, ValueError):
        return math.nan
    if not all(math.isfinite(v) for v in (a, b1, b2, d)) or a < 0 or d < 0:
        return math.nan
    b = 0.5 * (b1 + b2)
    scale = max(a, d, 1e-300)
    if a * d - b * b < -1e-9 * scale * scale or abs(b1 - b2) > 1e-6 * scale + 1e-12:
        return math.nan
    half = 0.5 * (a + d)
    lam = half + math.sqrt(max(0.0, (0.5 * (a - d)) ** 2 + b * b))
    return math.sqrt(max(0.0, lam))


class FixReader:
    """Screens localisation messages into fixes (module docstring)."""

    def __init__(self, *, with_covariance: bool = True, frame: str = "map", k_sigma: float = 3.0,
                 radius_floor: float = 0.0, max_age_s: float = 0.5,
                 origin: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        self.with_covariance = with_covariance
        self.frame = frame
        self.k_sigma = float(k_sigma)
        self.radius_floor = float(radius_floor)
        self.max_age_s = float(max_age_s)
        self.origin = tuple(float(v) for v in origin)

    def read(self, msg: Any, now: float, speed: float = 0.0) -> tuple[PositionFix | None, str]:
        """(fix, "") or (None, reason) for one message at ROS time ``now`` (s), the robot moving
        at ``speed`` (m/s)."""
        header = msg.header
        frame = str(header.frame_id).lstrip("/")
        if self.frame and frame != self.frame.lstrip("/"):
            return None, "frame"
        stamp = float(header.stamp.sec) + 1e-9 * float(header.stamp.nanosec)
        if stamp == 0.0:
            return None, "unstamped"
        age = float(now) - stamp
        if age > self.max_age_s:
            return None, "stale"
        if age < -self.max_age_s:
            return None, "future"
        pose = msg.pose.pose if self.with_covariance else msg.pose
        x, y = float(pose.position.x), float(pose.position.y)
        theta = heading_of(pose.orientation)
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(theta)):
            return None, "malformed"
        radius = self.radius_floor
        if self.with_covariance:
            sigma = xy_sigma_max(msg.pose.covariance)
            if not math.isfinite(sigma):
                return None, "malformed"
            radius = max(radius, self.k_sigma * sigma)
        radius += abs(float(speed)) * max(0.0, age) if math.isfinite(speed) else 0.0
        ox, oy, oth = self.origin
        c, s = math.cos(oth), math.sin(oth)
        return PositionFix(ox + c * x - s * y, oy + s * x + c * y,
                           math.remainder(theta + oth, 2.0 * math.pi), radius), ""
