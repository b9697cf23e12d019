"""The bridge's side of the agent link: a small interface and an in-memory implementation.

A backend (``swarm-bridge kobuki``, ``swarm-bridge ros2``) talks to its agent only through a
``DriveLink``. Contract, all times on this process's ``time.monotonic()`` clock (s):

- ``latest_command() -> AgentCommand | None``: the newest velocity command (v m/s, omega rad/s,
  received_monotonic_s = when this process received it), or None before the first one. Must be
  cheap and non-blocking; the bridge polls it every 10 ms and on every feedback packet.
- ``wait_for_command(timeout_s) -> bool``: block up to ``timeout_s`` until a command newer than
  the one last returned by ``latest_command`` arrives (True) or the timeout passes (False). This
  is what keeps agent command -> serial write under 5 ms; wake early rather than late (waking on
  a liveliness change too makes that stop immediate; otherwise it waits for the 10 ms tick).
- ``agent_alive() -> bool``: False once the agent's liveliness is gone (e.g. its Zenoh liveliness
  token was deleted). The bridge stops the robot while it is False.
- ``take_fix() -> PositionFix | None``: an external position fix (x, y m; theta rad or NaN for
  "keep the heading"; radius m), returned once, then None until the next one.
- ``publish_pose(x, y, theta, v, omega, radius, stamp)``: the base's pose in the bridge frame
  (m, rad), its measured twist (m/s, rad/s), the uncertainty radius r_i (m) and the monotonic
  receive time of the feedback packet it comes from (s). Called at the feedback rate (~50 Hz) from
  the serial thread: must not block (drop or keep only the newest if the transport is slow).
- ``publish_event(kind, detail)``: a safety or device event, both strings (kinds in
  ``bridge.core.EVENT_KINDS``). Same threading rule as publish_pose.
- ``close()``: release the transport. Called once at shutdown, after the final stop was sent.

Implementations: ``LoopbackLink`` (in memory, for tests and benchmarks) and the Zenoh link
(``bridge.zenoh_link.ZenohLink``, built from the config file by ``bridge.zenoh_link.open_link``).
A link may also offer ``set_status_source(callable)``: the backend then hands it its counters
for the drive's status messages.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from typing import NamedTuple, Protocol, runtime_checkable


class AgentCommand(NamedTuple):
    """A velocity command: v (m/s), omega (rad/s), received_monotonic_s (s), and the agent's
    sequence number of it (``wire.Cmd``'s header; -1 when the link has none)."""

    v: float
    omega: float
    received: float
    seq: int = -1


class PositionFix(NamedTuple):
    """An external position fix: x, y (m), theta (rad, NaN = keep heading), radius (m)."""

    x: float
    y: float
    theta: float
    radius: float


class BasePose(NamedTuple):
    """The base's pose as published: x, y (m), theta (rad) in the bridge frame, the measured
    v (m/s) and omega (rad/s), the uncertainty radius (m) and the stamp (monotonic s); cmd_seq:
    the sequence number of the agent's command the base was driving under when the twist was
    measured, -2 when the bridge held the robot stopped (``wire.Pose.cmd_seq``)."""

    x: float
    y: float
    theta: float
    v: float
    omega: float
    radius: float
    stamp: float
    cmd_seq: int = -1


@runtime_checkable
class DriveLink(Protocol):
    """What a bridge backend needs from the agent link (see the module docstring)."""

    def latest_command(self) -> AgentCommand | None: ...

    def wait_for_command(self, timeout_s: float) -> bool: ...

    def agent_alive(self) -> bool: ...

    def take_fix(self) -> PositionFix | None: ...

    def publish_pose(self, x: float, y: float, theta: float, v: float, omega: float,
                     radius: float, stamp: float, cmd_seq: int = -1) -> None: ...

    def publish_event(self, kind: str, detail: str) -> None: ...

    def close(self) -> None: ...


class LoopbackLink:
    """In-memory DriveLink: the test or benchmark plays the agent through its extra methods."""

    def __init__(self, alive: bool = True, keep_poses: int = 100_000,
                 clock=time.monotonic) -> None:
        self._clock = clock
        self._cond = threading.Condition()
        self._cmd: AgentCommand | None = None
        self._seq = 0
        self._seen = 0
        self._alive = alive
        self._fix: PositionFix | None = None
        self.poses: deque[BasePose] = deque(maxlen=keep_poses)
        self.events: deque[tuple[float, str, str]] = deque(maxlen=10_000)
        self.closed = False

    # -- the agent's side -------------------------------------------------------------------
    def send_command(self, v: float, omega: float, received: float | None = None) -> float:
        """Deliver a command as if it arrived now (or at ``received``); returns its stamp (s)."""
        t = self._clock() if received is None else received
        with self._cond:
            self._cmd = AgentCommand(float(v), float(omega), t)
            self._seq += 1
            self._cond.notify_all()
        return t

    def set_alive(self, alive: bool) -> None:
        """Set the agent's liveliness."""
        with self._cond:
            if alive != self._alive:
                self._alive = alive
                self._seq += 1  # wakes wait_for_command: the bridge re-reads the link now
            self._cond.notify_all()

    def give_fix(self, x: float, y: float, theta: float = math.nan, radius: float = 0.0) -> None:
        """Deliver an external position fix (m, rad, m)."""
        with self._cond:
            self._fix = PositionFix(x, y, theta, radius)

    def latest_pose(self) -> BasePose | None:
        """The newest published pose, if any."""
        return self.poses[-1] if self.poses else None

    def wait_event(self, kind: str, timeout_s: float, after: float = -math.inf
                   ) -> tuple[float, str, str] | None:
        """Wait until an event of ``kind`` published after ``after`` (monotonic s) is seen."""
        deadline = self._clock() + timeout_s
        while True:
            with self._cond:
                for ev in list(self.events):
                    if ev[1] == kind and ev[0] > after:
                        return ev
                left = deadline - self._clock()
                if left <= 0:
                    return None
                self._cond.wait(min(left, 0.01))

    # -- the bridge's side (DriveLink) ------------------------------------------------------
    def latest_command(self) -> AgentCommand | None:
        with self._cond:
            self._seen = self._seq
            return self._cmd

    def wait_for_command(self, timeout_s: float) -> bool:
        with self._cond:
            if self._seq != self._seen:
                return True
            self._cond.wait_for(lambda: self._seq != self._seen, timeout=max(0.0, timeout_s))
            return self._seq != self._seen

    def agent_alive(self) -> bool:
        return self._alive

    def take_fix(self) -> PositionFix | None:
        with self._cond:
            fix, self._fix = self._fix, None
            return fix

    def publish_pose(self, x: float, y: float, theta: float, v: float, omega: float,
                     radius: float, stamp: float, cmd_seq: int = -1) -> None:
        self.poses.append(BasePose(x, y, theta, v, omega, radius, stamp, cmd_seq))

    def publish_event(self, kind: str, detail: str) -> None:
        with self._cond:
            self.events.append((self._clock(), kind, detail))
            self._cond.notify_all()

    def close(self) -> None:
        self.closed = True
