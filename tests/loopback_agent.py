"""A stand-in agent for bridge tests: sends (v, omega) on a ``bridge.link.LoopbackLink`` every
period while ``on`` is set, from its own thread."""

from __future__ import annotations

import threading


class LoopbackAgent:
    """Commands (v m/s, omega rad/s) every ``period`` s; ``last`` is the last send's result."""

    def __init__(self, link, v: float = 0.2, omega: float = 0.3, period: float = 0.05) -> None:
        self.link, self.v, self.omega, self.period = link, v, omega, period
        self.last = None
        self.on = threading.Event()
        self.on.set()
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.wait(self.period):
            if self.on.is_set():
                self.last = self.link.send_command(self.v, self.omega)

    def close(self) -> None:
        self._stop.set()
        self._t.join(1.0)
