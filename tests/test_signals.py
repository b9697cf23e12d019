"""Stop signals set the loop's event from a thread of their own: a signal that lands while the
main thread holds the event's lock (inside ``stop.wait``) ends the process instead of hanging
it in the handler."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time

from swarm.signals import stop_on_signals

#: A main thread that waits on the event in short slices (the agents' period loop), many
#: SIGTERMs arriving while it waits, as a launcher's stop does.
_LOOP = textwrap.dedent("""
    import sys, threading, time
    from swarm.signals import stop_on_signals
    stop = threading.Event()
    restore = stop_on_signals(stop)
    print("ready", flush=True)
    n = 0
    while not stop.is_set():
        stop.wait(0.0005)
        n += 1
    restore()
    print("stopped", n, flush=True)
""")


#: The deadlock made certain: the signal arrives while the main thread holds the event's own
#: lock (CPython's ``Event._cond``), as it does for an instant inside ``Event.wait``. A handler
#: that calls ``stop.set()`` blocks on that lock in the main thread for ever; ``HANDLER`` picks
#: the handler under test.
_HELD = textwrap.dedent("""
    import os, signal, sys, threading, time
    from swarm.signals import stop_on_signals
    stop = threading.Event()
    if sys.argv[1] == "ours":
        stop_on_signals(stop)
    else:
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with stop._cond:
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.2)
    print("stopped", stop.wait(5.0), flush=True)
""")


def test_a_signal_while_the_event_lock_is_held_stops_instead_of_hanging():
    ours = subprocess.run([sys.executable, "-c", _HELD, "ours"], capture_output=True,
                          text=True, timeout=30)
    assert ours.returncode == 0 and ours.stdout.strip() == "stopped True", ours.stderr
    naive = subprocess.Popen([sys.executable, "-c", _HELD, "naive"], stdout=subprocess.PIPE)
    try:  # the handler that sets the event itself: hung (what this module exists to avoid)
        naive.wait(3.0)
        hung = False
    except subprocess.TimeoutExpired:
        hung = True
    finally:
        naive.kill()
        naive.wait()
    assert hung


def test_sigterm_while_the_main_thread_waits_on_the_event_ends_the_process():
    for _ in range(20):
        p = subprocess.Popen([sys.executable, "-c", _LOOP], stdout=subprocess.PIPE, text=True)
        try:
            assert p.stdout.readline().strip() == "ready"
            time.sleep(0.05)
            p.send_signal(signal.SIGTERM)
            out, _ = p.communicate(timeout=10)
            assert p.returncode == 0 and out.startswith("stopped")
        finally:
            if p.poll() is None:
                p.kill()
                p.wait()


def test_restore_puts_the_old_handlers_back_and_ends_the_watcher():
    before = signal.getsignal(signal.SIGUSR1)
    stop = threading.Event()
    restore = stop_on_signals(stop, (signal.SIGUSR1,))
    assert signal.getsignal(signal.SIGUSR1) is not before
    os.kill(os.getpid(), signal.SIGUSR1)
    assert stop.wait(5.0)
    restore()
    assert signal.getsignal(signal.SIGUSR1) is before
    deadline = time.monotonic() + 5.0
    while any(t.name == "stop-signals" for t in threading.enumerate()):
        assert time.monotonic() < deadline, "the watcher thread did not end"
        time.sleep(0.01)
