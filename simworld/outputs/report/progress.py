"""A one-line progress display on stderr for long simulations.

On a terminal the line is redrawn in place (at most every ``min_interval_s``); elsewhere (a pipe,
a log file, CI) nothing is shown until :meth:`Progress.close`, which prints one final line.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

BAR_WIDTH = 24


def progress_text(label: str, k: int, n: int, elapsed_s: float,
                  eta_s: float | None = None) -> str:
    """The progress line for step ``k`` of ``n`` after ``elapsed_s`` s of wall time. Pure.

    ``eta_s`` defaults to the elapsed time scaled by the remaining fraction.
    """
    frac = 1.0 if n <= 0 else min(max(k / n, 0.0), 1.0)
    filled = int(round(frac * BAR_WIDTH))
    if eta_s is None and frac > 0:
        eta_s = elapsed_s * (1.0 - frac) / frac
    eta_text = "?" if eta_s is None else f"{eta_s:.0f} s"
    return (f"{label} [{'#' * filled}{'.' * (BAR_WIDTH - filled)}] {100 * frac:3.0f}% "
            f"{k}/{n} steps, {elapsed_s:.1f} s elapsed, eta {eta_text}")


class Progress:
    """Callable ``progress(k, n_steps)`` for :func:`simworld.lockstep.run_lockstep`."""

    def __init__(self, label: str, stream: TextIO | None = None,
                 min_interval_s: float = 0.1) -> None:
        self.label = label
        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.min_interval_s = min_interval_s
        self.start = time.perf_counter()
        self._last = -float("inf")
        self._first: tuple[int, float] | None = None  # (k, time) of the first call
        self._k = 0
        self._n = 0

    def __call__(self, k: int, n: int) -> None:
        self._k, self._n = k, n
        now = time.perf_counter()
        if self._first is None:
            self._first = (k, now)
        if self.tty and (now - self._last >= self.min_interval_s or k >= n):
            self._last = now
            k0, t0 = self._first
            # The rate is measured from the first step, so set-up time does not skew the eta.
            eta = (now - t0) * (n - k) / (k - k0) if k > k0 else None
            self.stream.write("\r" + progress_text(self.label, k, n, now - self.start, eta))
            self.stream.flush()

    def close(self, sim_time_s: float | None = None) -> None:
        """Finish the line (terminal) or print the single final line (otherwise)."""
        elapsed = time.perf_counter() - self.start
        sim = "" if sim_time_s is None else f" ({sim_time_s:g} s simulated)"
        final = f"{self.label}: {self._n} steps{sim} in {elapsed:.1f} s"
        if self.tty:
            self.stream.write("\r\033[K" + final + "\n")
        else:
            self.stream.write(final + "\n")
        self.stream.flush()
