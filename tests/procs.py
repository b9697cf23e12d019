"""Helpers for tests that start processes: waiting, and checking that a PID is gone."""

from __future__ import annotations

import os
import time


def gone(pid: int) -> bool:
    """True when process ``pid`` no longer exists (or is a reaped zombie of ours)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    try:
        return os.waitpid(pid, os.WNOHANG)[0] == pid
    except ChildProcessError:
        return True


def wait_for(pred, timeout: float, poll_s: float = 0.02) -> bool:
    """Poll ``pred()`` until it is true or ``timeout`` s passed; its last value."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(poll_s)
    return bool(pred())


def twist_moving(v: float, omega: float) -> bool:
    """A base command (m/s, rad/s) that drives."""
    return abs(v) + abs(omega) > 0


def twist_stopped(v: float, omega: float) -> bool:
    """A base command (m/s, rad/s) that stops."""
    return v == 0.0 and omega == 0.0


def processes_mentioning(marker: str) -> list[int]:
    """PIDs of the processes now running (not zombies) whose command line contains ``marker``
    (e.g. a test's temporary folder, which every process it started has in its arguments)."""
    me, found = os.getpid(), []
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == me:
            continue
        try:
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                cmd = f.read().replace(b"\0", b" ").decode(errors="replace")
            with open(f"/proc/{entry}/stat") as f:
                state = f.read().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if marker in cmd and state != "Z":
            found.append(int(entry))
    return found


def stop(p) -> int | None:
    """End a subprocess.Popen the test started: SIGTERM, then SIGKILL after 15 s; its return
    code."""
    import signal
    import subprocess

    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)
    return p.returncode
