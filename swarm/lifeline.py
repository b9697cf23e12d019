"""Children that die with their launcher: every process that ``simworld fleet``, ``swarm-bridge
fleet`` and the serial fault rig start runs through this module,
``python -m swarm.lifeline ROLE MODULE ARGS...``. (It lives on the robot side, next to the
agent, so that the bridge's rehearsal fleet can use it without the simulator.)

Before it runs ``MODULE`` (``swarm.cli``, ``simworld.cli``) as ``__main__`` with ``ARGS``, in the
same interpreter, it ties the process to the launcher whose PID is in ``SIMWORLD_LAUNCHER_PID``:

- On Linux, ``prctl(PR_SET_PDEATHSIG, sig)``: the kernel sends ``sig`` when the launcher dies,
  even by SIGKILL. The world gets SIGHUP, which this module handles: it notes the orphaning
  (``parent_gone``) and raises SIGTERM, whose handler stops the world's loop; the world then
  writes its outputs marked cut short. (The note cannot wait for ``os.getppid()`` to change: a
  multi-threaded launcher's threads die one by one, and the signal comes with the death of the
  forking thread, while ``getppid`` still names the dying process.) Every other role (agent,
  impostor, injector, viewer) gets SIGKILL: they hold nothing to save, and SIGKILL also ends an
  agent the launcher had frozen with SIGSTOP, which no catchable signal would.
- If the launcher is already gone when this runs (it died between fork and prctl), the process
  sends itself that signal at once.
- A watchdog thread polls ``os.getppid()`` every ``POLL_S``. When the launcher is gone it sends
  the signal to the main thread itself unless the handler already ran (where there is no prctl,
  or where the kernel's signal landed on another thread); it then gives the process ``GRACE_S`` to end and ends
  it with ``os._exit(ORPHAN_EXIT)`` if it has not, so that a slow write cannot keep an orphan
  alive.

The parent-death signal fires when the parent *thread* that started the child ends, not only
the process. The launcher therefore starts every child from the one thread that runs the fleet
and stops them all before that thread leaves ``Fleet.run`` (``simworld.fleet.launcher``).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import faulthandler
import os
import runpy
import signal
import sys
import threading
import time

#: The launcher's PID, in each child's environment.
PARENT_ENV = "SIMWORLD_LAUNCHER_PID"
#: Seconds between two looks at the parent PID (the watchdog thread).
POLL_S = 0.1
#: Seconds an orphan has to end after its launcher died before it is ended with os._exit.
GRACE_S = 2.5
#: Exit code of an orphan ended by the watchdog.
ORPHAN_EXIT = 3
#: The parent-death signal of each role; roles not listed get SIGKILL. SIGHUP is handled here
#: (``_on_parent_death``): noted, then turned into SIGTERM.
DEATH_SIGNALS = {"world": signal.SIGHUP}
_PR_SET_PDEATHSIG = 1
_orphaned = threading.Event()
_handled = threading.Event()

#: The signal on which a child writes the stacks of all its threads to its log (stderr): the
#: launcher sends it to a child that did not end within its grace, before the SIGKILL.
STACKS_SIGNAL = signal.SIGUSR1

#: What the world's summary lists under ``missing`` until the launcher has added its part.
LAUNCHER_SECTION = "the launcher's statistics (fleet.processes, crashes, exits)"


def child_argv(role: str, module: str, args: list[str]) -> list[str]:
    """The command line that runs ``python -m module args`` as a child of role ``role`` that
    dies with this process (the environment must carry ``parent_env()``)."""
    return [sys.executable, "-m", "swarm.lifeline", role, module, *args]


def parent_env() -> dict[str, str]:
    """The environment entries a child needs to know its launcher: this process's PID."""
    return {PARENT_ENV: str(os.getpid())}


def launcher_pid() -> int | None:
    """The launcher's PID from the environment, or None when not started by a launcher."""
    text = os.environ.get(PARENT_ENV, "")
    return int(text) if text.isdigit() else None


def parent_gone() -> bool:
    """True when this process was started by a launcher that died: the parent-death signal
    came, or the process was re-parented."""
    pid = launcher_pid()
    return _orphaned.is_set() or (pid is not None and os.getppid() != pid)


def _on_parent_death(signum, frame) -> None:
    """SIGHUP handler (main thread): note the orphaning, then ask for the ordinary stop, once
    (the kernel's signal and the watchdog's may both arrive)."""
    _orphaned.set()
    if _handled.is_set():
        return
    _handled.set()
    signal.raise_signal(signal.SIGTERM)  # to this (the main) thread, whose handler stops the loop


def _set_pdeathsig(sig: int) -> bool:
    """Ask Linux for ``sig`` on the parent's death; False where that is not available."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch(parent: int, sig: int, main_thread: int) -> None:
    """Watchdog thread: when the parent is gone, signal the main thread (unless its handler
    already ran), then end the process after ``GRACE_S``.

    The signal goes to the main thread by ``pthread_kill``, not to the process: a signal sent to
    the process may be delivered to any thread (to this one, when the kernel has no prctl or
    picks it), and then Python's handler waits until the main thread next runs bytecode, which
    a main thread blocked in a sleep or a join does not."""
    while os.getppid() == parent:
        time.sleep(POLL_S)
    _orphaned.set()
    print(f"lifeline: launcher {parent} gone; ending (signal {signal.Signals(sig).name})",
          file=sys.stderr, flush=True)
    if not _handled.is_set():
        signal.pthread_kill(main_thread, sig)
    time.sleep(GRACE_S)
    print(f"lifeline: still running {GRACE_S:g} s after the launcher died; exiting here:",
          file=sys.stderr, flush=True)
    faulthandler.dump_traceback(sys.stderr, all_threads=True)
    os._exit(ORPHAN_EXIT)


def hold(role: str, parent: int) -> None:
    """Tie this process to ``parent``: the parent-death signal of ``role`` and the watchdog."""
    sig = DEATH_SIGNALS.get(role, signal.SIGKILL)
    faulthandler.register(STACKS_SIGNAL, file=sys.stderr, all_threads=True)
    if sig == signal.SIGHUP:
        signal.signal(signal.SIGHUP, _on_parent_death)
    _set_pdeathsig(sig)  # where it is missing, the watchdog's signal is the only one
    if os.getppid() != parent:  # the launcher died before prctl took effect
        signal.raise_signal(sig)
    threading.Thread(target=_watch, args=(parent, sig, threading.get_ident()), name="lifeline",
                     daemon=True).start()


def main(argv: list[str] | None = None) -> None:
    """``ROLE MODULE ARGS...``: hold, then run MODULE as ``__main__`` with ARGS."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) < 2:
        sys.exit("usage: python -m swarm.lifeline ROLE MODULE [ARGS...]")
    role, module, rest = args[0], args[1], args[2:]
    parent = launcher_pid()
    if parent is not None:
        hold(role, parent)
    sys.argv = [module, *rest]
    runpy.run_module(module, run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    # The imported module's main, not this __main__ copy's: the flag that the handler sets must
    # be the one that ``swarm.lifeline.parent_gone`` reads in the child.
    from swarm import lifeline as _module

    _module.main()
