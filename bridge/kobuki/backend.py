"""The Kobuki serial backend: joins a DriveLink, the KobukiDriveCore and the SerialDriver.

Threads: the driver's reader thread handles feedback (odometry, pose publishing, safety bits)
and re-sends the current command after every feedback packet (~50 Hz), as kobuki_core does; a
control thread waits on the link for agent commands and writes a new command at once (so agent
command -> serial write takes well under 5 ms), and re-evaluates the watchdog at least every
``tick_s`` and exactly at the command deadline. Every decision and write happens under one lock,
so a stop can never be overtaken by a stale command. Link calls are guarded: a failing
``agent_alive`` counts as "agent lost", a failing publish is logged and counted. The control
thread runs under ``BackendBase._supervise`` (``bridge.backend``): a loop that raises stops the
robot, is counted (``control_failures``) and restarted; repeated failures end the process with
exit code 3.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from ..backend import BackendBase, run_until_signal
from ..config import BridgeConfig
from ..link import DriveLink
from .commands import encode_base_control, get_controller_gain_payload, request_extra_payload
from .drive_core import KobukiDriveCore
from .driver import SerialDriver
from .feedback import decode_feedback
from .framing import frame

log = logging.getLogger(__name__)
INFO_TRIES = 10


@dataclass
class BackendStats:
    """Counters of a KobukiBackend."""

    sends: int = 0
    link_errors: int = 0
    publish_errors: int = 0
    control_failures: int = 0  # the control loop raised (stopped, restarted; bridge.backend)


class KobukiBackend(BackendBase):
    """One robot's serial bridge: ``start()``, then ``stop()`` (sends the final stop)."""

    core: KobukiDriveCore
    stats: BackendStats

    def __init__(self, link: DriveLink, config: BridgeConfig | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.config = config or BridgeConfig()
        self.link = link
        self.clock = clock
        self.core = KobukiDriveCore(self.config.core, self.config.kobuki)
        self.driver = SerialDriver(self.config.device, self._on_packet, self._on_device,
                                   stall_timeout_s=self.config.stall_timeout_s,
                                   reconnect_interval_s=self.config.reconnect_interval_s,
                                   clock=clock)
        self.stats = BackendStats()
        self.last_sent: tuple[int, int] | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._version_tries = 0
        self._gain_tries = 0

    # -- lifecycle ----------------------------------------------------------------------------
    def start(self) -> None:
        """Start the serial reader and the control thread."""
        self.driver.start()
        self._thread = self._start_control(self._control_loop, "kobuki-control")

    def stop(self) -> None:
        """Stop the robot (shutdown stop sent twice), then end both threads and close the port."""
        self._send_shutdown_stop()
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self.driver.stop()

    def status_values(self) -> dict[str, float | int]:
        """Counters of the backend, its core and its driver (for drive_status)."""
        vals = self.core_status()
        for k, v in vars(getattr(self.driver, "stats", object())).items():
            if isinstance(v, (int, float)):
                vals[f"serial_{k}"] = v
        vals["connected"] = int(bool(self.driver.connected))
        return vals

    # -- writes -------------------------------------------------------------------------------
    def _send_locked(self, now: float) -> bool:
        speed, radius = self.core.wire_command(now)
        ok = self.driver.write(encode_base_control(speed, radius))
        if ok:
            self.stats.sends += 1
            self.last_sent = (speed, radius)
        return ok

    def _send_stop_direct(self) -> bool:
        ok = self.driver.write(encode_base_control(0, 0))
        if ok:
            self.stats.sends += 1
            self.last_sent = (0, 0)
        return ok

    # -- reader thread callbacks ----------------------------------------------------------------
    def _on_packet(self, payload: bytes, t: float) -> None:
        fb = decode_feedback(payload)
        with self._lock:
            pose = self.core.on_feedback(fb, t)
            if fb.udid is not None:
                self._version_tries = 0
            if fb.controller is not None:
                self._gain_tries = 0
            self._send_locked(t)
            if self._version_tries > 0:
                self._version_tries -= 1
                self.driver.write(frame(request_extra_payload()))
            if self._gain_tries > 0:
                self._gain_tries -= 1
                self.driver.write(frame(get_controller_gain_payload()))
            events = self.core.drain_events()
        self._publish_feedback(pose, events)

    def _on_device(self, state: str, detail: str, t: float) -> None:
        with self._lock:
            self.core.on_device(state, detail, t)
            if state == "connected":
                self._version_tries = INFO_TRIES
                self._gain_tries = INFO_TRIES
            if state in ("connected", "stall"):
                self._send_locked(t)  # a stop: the core holds the robot until the base streams
            events = self.core.drain_events()
        level = logging.WARNING if state in ("stall", "error", "lost") else logging.INFO
        log.log(level, "device %s: %s", state, detail)
        self._publish_events(events)

    # -- control thread -------------------------------------------------------------------------
    def _control_loop(self) -> None:
        tick = self.config.tick_s
        while not self._stop.is_set():
            if not self._await_link(tick):
                break
            cmd, alive, fix = self._poll_link()
            now = self.clock()
            with self._lock:
                if fix is not None:
                    self.core.apply_fix(fix, now)
                if self.core.set_agent(cmd, alive, now) and self.driver.connected:
                    self._send_locked(now)
                events = self.core.drain_events()
            self._publish_events(events)


def run_backend(link: DriveLink, config: BridgeConfig) -> int:
    """Run until SIGTERM/SIGINT; always sends the final stop and closes the link."""
    return run_until_signal(KobukiBackend(link, config), link)
