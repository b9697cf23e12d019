"""What the numeric kernels' compilation is doing, for a first run that explains itself.

numba compiles the project's kernels (``swarm.kernels``) on their first call and keeps them in an
on-disk cache; on a fresh install that takes a minute or more, in which a command would otherwise
print nothing. This module

* counts the seconds this process spends compiling (``compile_seconds``): numba's
  ``numba:compile`` events, which fire on a cache miss only, so a warm run counts 0 s. The
  lockstep world reports them as ``compile_time_s``, apart from ``wall_time_s``;
* marks other long compilations as activities (``activity``: the ahead-of-time build);
* prints a progress line (``ProgressLine``) on stderr while either is going on: what is being
  built and the elapsed time, at the start and every ``every_s`` (5 s) after it, and one line
  when it is over.

The watch is installed by ``swarm.kernels`` when it imports numba (``install``), so a process in
ahead-of-time mode, which never imports numba, never loads it for this.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO


@dataclass(frozen=True)
class Snapshot:
    """The watch at one instant: ``busy`` while something compiles; ``since`` (monotonic s) when
    the current burst began; ``current`` what is being built; ``done`` kernels compiled so far;
    ``seconds`` spent compiling so far; ``last_end`` (monotonic s) when a compilation last ended."""

    busy: bool
    since: float | None
    current: str | None
    done: int
    seconds: float
    last_end: float | None


class _Watch:
    """Thread-safe tally of numba's compilations and of named activities in this process."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._depth: dict[int, int] = {}       # thread id -> nesting of compilations
        self._outer: dict[int, float] = {}     # thread id -> start of its outermost one
        self._names: dict[int, list[str]] = {}  # thread id -> stack of kernel names
        self._activities: dict[int, tuple[str, float]] = {}
        self._next_activity = 0
        self._seconds = 0.0
        self._done = 0
        self._last_end: float | None = None
        self.installed = False

    def started(self, name: str) -> None:
        tid, now = threading.get_ident(), time.monotonic()
        with self._lock:
            d = self._depth.get(tid, 0)
            if d == 0:
                self._outer[tid] = now
            self._depth[tid] = d + 1
            self._names.setdefault(tid, []).append(name)

    def ended(self) -> None:
        tid, now = threading.get_ident(), time.monotonic()
        with self._lock:
            d = self._depth.get(tid, 0)
            if d <= 0:
                return
            self._depth[tid] = d - 1
            stack = self._names.get(tid, [])
            if stack:
                stack.pop()
            self._done += 1
            if d == 1:
                self._seconds += now - self._outer.pop(tid, now)
            self._last_end = now

    def begin_activity(self, label: str) -> int:
        with self._lock:
            key = self._next_activity
            self._next_activity += 1
            self._activities[key] = (label, time.monotonic())
            return key

    def end_activity(self, key: int, built: bool = True) -> None:
        """``built``: the activity made something (it counts as done; loading modules does not)."""
        with self._lock:
            if self._activities.pop(key, None) is not None:
                self._last_end = time.monotonic()
                self._done += built

    def snapshot(self) -> Snapshot:
        now = time.monotonic()
        with self._lock:
            starts = list(self._outer.values()) + [t for _, t in self._activities.values()]
            current = None
            for stack in self._names.values():
                if stack:
                    current = _shown(stack)
            if current is None and self._activities:
                current = next(reversed(self._activities.values()))[0]
            running = sum(now - t for t in self._outer.values())
            return Snapshot(busy=bool(starts), since=min(starts) if starts else None,
                            current=current, done=self._done, seconds=self._seconds + running,
                            last_end=self._last_end)


_PROJECT = ("swarm.", "simworld.", "bridge.")


def _shown(stack: list[str]) -> str:
    """The kernel to name among those being compiled (outermost first): the innermost of this
    project's, rather than a numba helper that one of them needs."""
    ours = [n for n in stack if n.startswith(_PROJECT)]
    return ours[-1] if ours else stack[0]


_WATCH = _Watch()


def install() -> None:
    """Listen to numba's compile events (once per process; imports numba's event module, so it is
    called where numba is imported anyway: ``swarm.kernels``)."""
    if _WATCH.installed:
        return
    from numba.core import event

    class _Listener(event.Listener):  # type: ignore[misc]  # numba is untyped
        def on_start(self, ev: Any) -> None:
            disp = (ev.data or {}).get("dispatcher")
            func = getattr(disp, "py_func", None)
            name = f"{func.__module__}.{func.__qualname__}" if func is not None else "a kernel"
            _WATCH.started(name)

        def on_end(self, ev: Any) -> None:
            _WATCH.ended()

    event.register("numba:compile", _Listener())
    _WATCH.installed = True


def compile_seconds() -> float:
    """Seconds this process has spent in numba compilations so far (0 if none, or if numba is
    not used); the difference of two calls times the compilation between them."""
    return _WATCH.snapshot().seconds


@contextmanager
def activity(label: str) -> Iterator[None]:
    """Mark a compilation that numba's events do not see (the ahead-of-time build, a subprocess)
    as going on, so that a progress line reports it under ``label``."""
    key = _WATCH.begin_activity(label)
    try:
        yield
    finally:
        _WATCH.end_activity(key)


def cold_cache(cache: Path) -> bool:
    """True when numba's kernel cache ``cache`` holds no compiled kernel at all (a first run)."""
    try:
        return not any(cache.rglob("*.nbi"))
    except OSError:
        return True


class ProgressLine:
    """A daemon thread that prints on ``stream`` what is being compiled: a line as soon as a
    compilation starts (polled every ``poll_s``), one every ``every_s`` while it lasts, and one
    when, after at least one kernel, nothing has compiled for ``settle_s``. ``stop()`` ends
    it."""

    def __init__(self, prog: str, stream: TextIO | None = None, every_s: float = 5.0,
                 poll_s: float = 0.2, settle_s: float = 1.5, cache: Path | None = None) -> None:
        self.prog = prog
        self.stream = stream if stream is not None else sys.stderr
        self.every_s, self.poll_s, self.settle_s = float(every_s), float(poll_s), float(settle_s)
        self.cache = cache
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="compile-progress", daemon=True)
        self.lines = 0
        self.loading: int | None = None  # the activity of a first run's imports

    @property
    def stopped(self) -> bool:
        return self._stop.is_set()

    def start(self) -> ProgressLine:
        self._thread.start()
        return self

    def loaded(self) -> None:
        """The command has imported what it needs: the loading activity (if any) is over."""
        key, self.loading = self.loading, None
        if key is not None:
            _WATCH.end_activity(key, built=False)

    def stop(self) -> None:
        self.loaded()
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(2.0)

    def say(self, text: str) -> None:
        try:
            print(f"{self.prog}: {text}", file=self.stream, flush=True)
        except (OSError, ValueError):  # a closed stream: say nothing
            pass
        self.lines += 1

    def _run(self) -> None:
        burst: float | None = None  # start of the burst being reported
        done0, seconds0 = 0, 0.0
        next_at = 0.0
        while not self._stop.wait(self.poll_s):
            s = _WATCH.snapshot()
            now = time.monotonic()
            if s.busy and burst is None:
                burst = s.since if s.since is not None else now
                done0, seconds0 = s.done, s.seconds
                where = f"; cached in {self.cache}" if self.cache is not None else ""
                self.say(f"compiling the numeric kernels (once per install{where}): "
                         f"{s.current}, {now - burst:.0f} s")
                next_at = now + self.every_s
            elif burst is not None and not s.busy and s.done > done0 and (
                    s.last_end is None or now - s.last_end >= self.settle_s):
                end = s.last_end if s.last_end is not None else now
                self.say(f"numeric kernels compiled: {s.done - done0} in {end - burst:.1f} s "
                         f"({s.seconds - seconds0:.1f} s compiling); later runs skip this")
                burst = None
            elif burst is not None and now >= next_at:  # also between two kernels of a burst
                what = s.current or ("between two" if s.done > done0 else "preparing")
                self.say(f"compiling the numeric kernels: {what} "
                         f"({s.done - done0} done, {now - burst:.0f} s)")
                next_at = now + self.every_s


_announced = False  # said once per process (``swarm demo`` runs ``simworld fleet`` inside)


def announce_if_cold(prog: str, cache: Path, stream: TextIO | None = None) -> bool:
    """When numba's kernel cache ``cache`` is empty, say at once that this first run compiles
    (a command calls it first thing, before it imports the kernels, which takes seconds on a
    loaded machine); True if it said so (now or earlier in this process)."""
    global _announced
    if _announced or not cold_cache(cache):
        return _announced
    _announced = True
    try:
        print(f"{prog}: first run with the kernel cache {cache}: the numeric kernels compile now "
              "(a minute or more, once); progress follows", file=stream or sys.stderr, flush=True)
    except (OSError, ValueError):
        pass
    return True


_running: ProgressLine | None = None  # the process's line (``swarm demo`` runs simworld's)


def start_progress(prog: str, cache: Path | None = None, stream: TextIO | None = None,
                   every_s: float = 5.0) -> ProgressLine:
    """Start the progress line of a command (``prog``: its name; one per process: a line already
    running is returned), naming numba's kernel cache ``cache``. Call it first thing: when
    ``cache`` is empty it says at once that this first run compiles, and reports the loading of
    numba and the kernel modules as an activity until ``loaded()``."""
    global _running
    if _running is not None and not _running.stopped:
        return _running
    line = ProgressLine(prog, stream, every_s=every_s, cache=cache)
    if cache is not None and announce_if_cold(prog, cache, stream):
        line.loading = _WATCH.begin_activity("loading numba and the kernel modules")
    _running = line.start()
    return line
