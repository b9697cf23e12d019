"""Counted, rate-limited logging of rejections: every rejection is counted, at most one log line
per reason per interval says how many were suppressed since the last one."""

from __future__ import annotations

import logging
import time
from collections import Counter
from collections.abc import Callable


class RejectionLog:
    """Counts by reason, and logs each reason at most once per ``interval_s`` (s)."""

    def __init__(self, logger: logging.Logger, interval_s: float = 5.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.logger = logger
        self.interval_s = float(interval_s)
        self.counts: Counter[str] = Counter()
        self._clock = clock
        self._last: dict[str, float] = {}
        self._since: Counter[str] = Counter()

    def reject(self, reason: str, detail: str = "") -> None:
        """Count one rejection under ``reason`` and log it if the reason is not muted."""
        self.counts[reason] += 1
        now = self._clock()
        last = self._last.get(reason)
        if last is not None and now - last < self.interval_s:
            self._since[reason] += 1
            return
        more = self._since.pop(reason, 0)
        suffix = f" (+{more} more since the last report)" if more else ""
        self.logger.warning("rejected (%s) %s%s", reason, detail, suffix)
        self._last[reason] = now

    @property
    def total(self) -> int:
        return sum(self.counts.values())
