"""What the drive backends (Kobuki serial, ROS 2) share: the blocking run, reading the agent
link, publishing the core's events, the counters of the drive core that every drive_status
carries, and the supervision of the control thread.

Supervision: the control loop runs under ``_supervise``, as the serial reader keeps itself
alive. When the loop raises, the robot is stopped at once (a zero twist written straight to the
base, then the core's stop reason ``control``, so that no other thread sends the old command),
the failure is logged, counted (``control_failures``) and published (event
``control_failure``), and the loop is restarted after ``CONTROL_RESTART_S``; the robot then
waits for a fresh command. The ``CONTROL_MAX_FAILURES``-th failure within ``CONTROL_WINDOW_S``
gives up: ``run`` sends the final stop and returns ``CONTROL_FAILED_EXIT``, so that the process
ends non-zero and its service manager restarts it. A control thread found dead by ``run`` (a
failure the supervisor could not catch) stops the robot and ends the process the same way.
"""

from __future__ import annotations

import logging
import threading
import time
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable
from typing import Any, Protocol

from swarm.signals import stop_on_signals

from .core import DriveCore
from .link import DriveLink

log = logging.getLogger(__name__)

#: Seconds between a control loop's failure and its restart.
CONTROL_RESTART_S = 0.1
#: This many failures of the control loop within ``CONTROL_WINDOW_S`` (s) end the backend.
CONTROL_MAX_FAILURES = 5
CONTROL_WINDOW_S = 10.0
#: Exit code of a bridge whose control loop failed for good (or whose control thread died).
CONTROL_FAILED_EXIT = 3


class BackendCounters(Protocol):
    """The counters every backend's ``stats`` dataclass has."""

    link_errors: int
    publish_errors: int
    control_failures: int


class BackendBase(ABC):
    """Base of a backend with ``start()``, ``stop()``, a ``core`` (bridge.core.DriveCore)
    guarded by ``_lock``, a ``link`` (bridge.link.DriveLink), a ``clock()`` (s), a ``_stop``
    event, a ``stats`` dataclass with ``link_errors`` and ``publish_errors``, and
    ``_send_locked(t)`` that sends the core's current command to the robot, and
    ``_send_stop_direct()`` that sends a stop without the core. The control loop runs on
    ``_control_thread`` under ``_supervise`` (module docstring); ``failure`` says why the
    backend gave up (None while it runs)."""

    core: DriveCore[Any]
    link: DriveLink
    clock: Callable[[], float]
    stats: BackendCounters
    _lock: threading.Lock
    _stop: threading.Event
    _control_thread: threading.Thread | None = None
    failure: str | None = None

    @abstractmethod
    def start(self) -> None:
        """Start the backend's threads."""

    @abstractmethod
    def stop(self) -> None:
        """Send the final stop, end the threads and release the base."""

    @abstractmethod
    def _send_locked(self, now: float) -> bool:
        """Send the core's current command at ``now`` (s), holding ``_lock``; False on failure."""

    @abstractmethod
    def _send_stop_direct(self) -> bool:
        """Send a zero twist to the base without asking the core; False on failure."""

    # -- the control thread and its supervision ------------------------------------------------
    def _start_control(self, loop: Callable[[], None], name: str) -> threading.Thread:
        """Start the control thread: ``loop`` under ``_supervise``."""
        t = threading.Thread(target=self._supervise, args=(loop,), name=name, daemon=True)
        self._control_thread = t
        t.start()
        return t

    def _supervise(self, loop: Callable[[], None]) -> None:
        """Run ``loop`` until the backend stops; restart it when it raises (module docstring)."""
        failures: deque[float] = deque()
        while not self._stop.is_set():
            try:
                loop()
                return  # the loop returns only when the backend stops
            except BaseException as exc:  # noqa: BLE001 - a dead loop would leave the robot driving
                if self._stop.is_set():
                    return
                t = time.monotonic()
                failures.append(t)
                while failures and t - failures[0] > CONTROL_WINDOW_S:
                    failures.popleft()
                self._control_failed(exc)
                if len(failures) >= CONTROL_MAX_FAILURES:
                    self.failure = (f"the control loop failed {len(failures)} times within "
                                    f"{CONTROL_WINDOW_S:g} s, last: {type(exc).__name__}: {exc}")
                    log.error("%s; giving up", self.failure)
                    return
                self._stop.wait(CONTROL_RESTART_S)
                if not self._stop.is_set():
                    self._control_restored()

    def _control_failed(self, exc: BaseException) -> None:
        """Stop the robot, hold it in the core (reason ``control``), log, count, publish."""
        self.stats.control_failures += 1
        log.error("the control loop failed (%d so far); stopping the robot and restarting the "
                  "loop", self.stats.control_failures, exc_info=exc)
        events: list[tuple[str, str]] = []
        got = self._lock.acquire(timeout=1.0)  # the loop may have died holding it: then unlocked
        try:
            try:
                self._send_stop_direct()
            except Exception:  # noqa: BLE001
                log.exception("sending the stop failed")
            if got:
                try:
                    self.core.set_control(False, f"{type(exc).__name__}: {exc}"[:200],
                                          self.clock())
                    events = self.core.drain_events()
                except Exception:  # noqa: BLE001 - the direct stop is out; the core may be broken
                    log.exception("holding the robot in the drive core failed")
        finally:
            if got:
                self._lock.release()
        self._publish_events(events)

    def _control_restored(self) -> None:
        """The loop runs again: release the core's ``control`` hold (a fresh command is needed)."""
        try:
            with self._lock:
                self.core.set_control(True, "", self.clock())
                events = self.core.drain_events()
        except Exception:  # noqa: BLE001 - the next failure is counted by the loop itself
            log.exception("releasing the control hold failed")
            return
        log.info("control loop restarted")
        self._publish_events(events)

    def _check_control(self) -> bool:
        """False when the backend must end: it gave up (``failure``), or the control thread is
        dead while the backend runs (the robot is then stopped here)."""
        t = self._control_thread
        if self.failure is None and t is not None and not t.is_alive() \
                and not self._stop.is_set():
            self.failure = "the control thread died"
            log.error("%s; stopping the robot", self.failure)
            self._control_failed(RuntimeError(self.failure))
        return self.failure is None

    def _send_shutdown_stop(self) -> None:
        """The first half of ``stop()``: the core's shutdown stop, sent twice, and its events."""
        with self._lock:
            try:
                self.core.shutdown()
                now = self.clock()
                for _ in range(2):
                    self._send_locked(now)
                events = self.core.drain_events()
            except Exception:  # noqa: BLE001 - whatever failed, the base gets its stop
                log.exception("the drive core failed at shutdown; sending the stop directly")
                events = []
                for _ in range(2):
                    self._send_stop_direct()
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

    def run(self, stop_event: threading.Event) -> int:
        """Start, block until ``stop_event`` is set or the control loop failed for good, then
        stop. Returns the exit code: 0, or ``CONTROL_FAILED_EXIT`` after a control failure."""
        self.start()
        try:
            while not stop_event.wait(0.05):
                if not self._check_control():
                    break
        finally:
            self.stop()
        if self.failure is not None:
            log.error("exiting with %d: %s", CONTROL_FAILED_EXIT, self.failure)
            return CONTROL_FAILED_EXIT
        return 0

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
    """Set ``stop_event`` on SIGTERM and SIGINT (call from the main thread), from a thread of
    its own, never inside the handler (``swarm.signals``: no deadlock with a loop waiting on
    the event)."""
    stop_on_signals(stop_event)


def run_until_signal(backend, link) -> int:
    """Run ``backend`` until SIGTERM/SIGINT, its counters feeding the link's drive_status; the
    backend always sends its final stop, and the link is closed. Exit code 0, or
    ``CONTROL_FAILED_EXIT`` when the control loop failed for good."""
    stop_event = threading.Event()
    install_stop_signals(stop_event)
    if hasattr(link, "set_status_source"):
        link.set_status_source(backend.status_values)
    try:
        code = backend.run(stop_event)
    finally:
        try:
            link.close()
        except Exception:  # noqa: BLE001
            log.exception("closing the link failed")
    return code
