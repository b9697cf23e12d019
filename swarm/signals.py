"""Stop on SIGINT/SIGTERM without a deadlock: the signal sets a ``threading.Event`` from a
thread of its own, never from the handler.

Python runs a signal handler in the main thread, between two bytecodes of whatever that thread
was doing. Calling ``Event.set()`` there takes the event's lock; if the main thread was inside
``Event.wait()`` on the same event (the control loops sleep in ``stop.wait(timeout)`` between
periods), it may be re-taking that very lock, which is not reentrant: the process hangs at
shutdown until it is SIGKILLed (seen in a 15-agent fleet under load: the agent's stack ended in
``wait`` -> ``_acquire_restore`` -> the handler -> ``set`` -> ``__enter__``). Here the handler
only writes a byte to a pipe (``os.write`` takes no Python lock), and a daemon thread that
reads the pipe sets the event.
"""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Callable, Iterable

#: The signals that ask a process of ours to stop cleanly.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def stop_on_signals(stop: threading.Event,
                    signals: Iterable[signal.Signals] = STOP_SIGNALS) -> Callable[[], None]:
    """Set ``stop`` when one of ``signals`` arrives (call from the main thread); returns the
    function that puts the previous handlers back (and ends the watcher thread)."""
    read_fd, write_fd = os.pipe()

    def handler(signum, frame) -> None:
        try:
            os.write(write_fd, b"\0")
        except OSError:  # the pipe is closed already (restored): nothing left to stop
            pass

    def watch() -> None:
        try:
            while os.read(read_fd, 1):
                stop.set()
        except OSError:
            pass
        finally:
            os.close(read_fd)

    threading.Thread(target=watch, name="stop-signals", daemon=True).start()
    old = {s: signal.signal(s, handler) for s in signals}

    def restore() -> None:
        for s, h in old.items():
            signal.signal(s, h)
        os.close(write_fd)  # the watcher reads end-of-file and ends

    return restore
