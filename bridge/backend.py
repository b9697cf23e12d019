"""What the drive backends (Kobuki serial, ROS 2) share: the blocking run, and the counters of
the drive core that every drive_status carries."""

from __future__ import annotations

import threading


class BackendBase:
    """Mixin for a backend with ``start()``, ``stop()``, a ``core`` (bridge.core.DriveCore)
    guarded by ``_lock``, a ``clock()`` (s) and a ``stats`` dataclass."""

    def run(self, stop_event: threading.Event) -> None:
        """Start, block until ``stop_event`` is set, then stop."""
        self.start()
        try:
            while not stop_event.wait(0.2):
                pass
        finally:
            self.stop()

    def core_status(self) -> dict[str, float | int]:
        """Counters of the core and the backend, whether the robot is held stopped, and the
        current uncertainty radius (m) and distance driven (m)."""
        now = self.clock()
        with self._lock:
            reasons = self.core.stop_reasons(now)
            vals: dict[str, float | int] = {f"core_{k}": v
                                            for k, v in vars(self.core.stats).items()}
            pose = self.core.last_pose
        vals.update({f"backend_{k}": v for k, v in vars(self.stats).items()})
        vals["stopped"] = int(bool(reasons))
        if pose is not None:
            vals["radius"] = float(pose.radius)
            vals["distance"] = float(self.core.odometry.distance)
        return vals
