"""What the drive backends (Kobuki serial, ROS 2) share: the blocking run, reading the agent
link, publishing the core's events, and the counters of the drive core that every drive_status
carries."""

from __future__ import annotations

import logging
import signal
import threading
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any, Protocol

from .core import DriveCore
from .link import DriveLink

log = logging.getLogger(__name__)


class BackendCounters(Protocol):
    """The counters every backend's ``stats`` dataclass has."""

    link_errors: int
    publish_errors: int


class BackendBase(ABC):
    """Base of a backend with ``start()``, ``stop()``, a ``core`` (bridge.core.DriveCore)
    guarded by ``_lock``, a ``link`` (bridge.link.DriveLink), a ``clock()`` (s), a ``_stop``
    event, a ``stats`` dataclass with ``link_errors`` and ``publish_errors``, and
    ``_send_locked(t)`` that sends the core's current command to the robot."""

    core: DriveCore[Any]
    link: DriveLink
    clock: Callable[[], float]
    stats: BackendCounters
    _lock: threading.Lock
    _stop: threading.Event

    @abstractmethod
    def start(self) -> None:
        """Start the backend's threads."""

    @abstractmethod
    def stop(self) -> None:
        """Send the final stop, end the threads and release the base."""

    @abstractmethod
    def _send_locked(self, now: float) -> bool:
        """Send the core's current command at ``now`` (s), holding ``_lock``; False on failure."""

    def _send_shutdown_stop(self) -> None:
        """The first half of ``stop()``: the core's shutdown stop, sent twice, and its events."""
        with self._lock:
            self.core.shutdown()
            now = self.clock()
            for _ in range(2):
                self._send_locked(now)
            events = self.core.drain_events()
        self._publish_events(events)

    def _await_link(self, tick: float) -> bool:
        """Sleep until a command arrives or just after the core's command deadline, at most
        ``tick`` s; False when the backend is stopping. A failing link is counted, not fatal."""
        left = self.core.command_deadline() - self.clock()
        wait = left + 2e-4 if 0.0 <= left < tick else tick  # wake just after the deadline
        try:
            self.link.wait_for_command(wait)
        except Exception:  # noqa: BLE001
            self.stats.link_errors += 1
            log.exception("wait_for_command failed")
            self._stop.wait(tick)
        return not self._stop.is_set()

    def _poll_link(self):
        """(newest command, agent alive, position fix) from the link; a link that cannot be
        read counts as a lost agent (the core then stops the robot)."""
        cmd = fix = None
        alive = False
        try:
            cmd = self.link.latest_command()
            alive = bool(self.link.agent_alive())
            fix = self.link.take_fix()
        except Exception:  # noqa: BLE001 - an unreadable agent is a lost agent
            self.stats.link_errors += 1
            log.exception("reading the agent link failed")
        return cmd, alive, fix

    def _publish_feedback(self, pose, events: list[tuple[str, str]]) -> None:
        """Publish a new odometry pose (the core's tuple, or None) and then the core's events;
        transport trouble is counted and logged, never raised into the robot loop."""
        if pose is not None:
            try:
                self.link.publish_pose(*pose)
            except Exception:  # noqa: BLE001 - transport trouble must not stop the robot loop
                self.stats.publish_errors += 1
                log.exception("publish_pose failed")
        self._publish_events(events)

    def _publish_events(self, events: list[tuple[str, str]]) -> None:
        """Log and publish the core's events (bumper, cliff, watchdog...); failures counted."""
        for kind, detail in events:
            log.info("event %s %s", kind, detail)
            try:
                self.link.publish_event(kind, detail)
            except Exception:  # noqa: BLE001
                self.stats.publish_errors += 1
                log.exception("publish_event failed")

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


def install_stop_signals(stop_event: threading.Event) -> None:
    """Set ``stop_event`` on SIGTERM and SIGINT (call from the main thread)."""
    def handler(signum, _frame):
        stop_event.set()
    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


def run_until_signal(backend, link) -> int:
    """Run ``backend`` until SIGTERM/SIGINT, its counters feeding the link's drive_status; the
    backend always sends its final stop, and the link is closed. Exit code 0."""
    stop_event = threading.Event()
    install_stop_signals(stop_event)
    if hasattr(link, "set_status_source"):
        link.set_status_source(backend.status_values)
    try:
        backend.run(stop_event)
    finally:
        try:
            link.close()
        except Exception:  # noqa: BLE001
            log.exception("closing the link failed")
    return 0
