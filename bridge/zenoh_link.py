"""The Zenoh implementation of ``DriveLink``: the bridge's side of robot N's keys.

Keys of robot N of fleet F (docs/protocol.md, ``swarm.keys``):

- subscribes ``swarm/F/N/cmd`` (wire.Cmd from the agent) and ``swarm/F/N/fix`` (wire.Fix from an
  external localisation; one sent, by its header's wall-clock ``t``, more than
  ``fix_max_age_s`` ago or ahead is rejected as ``stale_fix`` / ``future_fix``), each into a
  ``swarm.transport.Inbox`` (latest value per key; the
  callback only stores the sample and wakes the control thread, it never decodes nor blocks);
- watches ``swarm/F/N/alive/agent`` (``agent_alive()``) and declares ``swarm/F/N/alive/drive``;
- publishes ``swarm/F/N/pose`` (wire.Pose, after every odometry sample), ``swarm/F/N/event``
  (wire.Event) and, about ``status_hz`` times a second, ``swarm/F/N/drive_status`` (wire.Status
  role "drive": the backend's counters, the link's, and every rejection counted by reason).

Decoding and validation happen on the caller's thread, in ``latest_command`` and ``take_fix``
(the bridge's control loop): ``wire.decode`` with the kind and sender the key promises, then a
``wire.SequenceFilter`` against replays; every rejection is counted under its reason by a
``swarm.ratelog.RejectionLog``. A command's receive time is the moment its sample reached the
inbox (``time.monotonic()``), so transport queuing counts against the watchdog, not for it.

Threads: zenoh's callback thread (``put`` into inboxes, liveliness changes), the backend's
control thread (``wait_for_command``, ``latest_command``, ``agent_alive``, ``take_fix``), its
feedback thread (``publish_pose``, ``publish_event``) and the link's own status thread. Every
publisher drops instead of blocking when the network is congested.

``open_link(args)`` builds and opens the link of a ``swarm-bridge`` process from its config file
(``bridge.config.load_identity``); ``LinkUnavailable`` says why it cannot.
"""

from __future__ import annotations

import argparse
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import cast

from swarm import keys, wire
from swarm.ratelog import RejectionLog
from swarm.transport import Bus, Inbox, Liveliness, ZenohSettings

from .config import load_identity
from .link import AgentCommand, PositionFix

log = logging.getLogger(__name__)

#: Counters a drive_status message holds at most (wire.Status allows 48).
MAX_COUNTERS = 48


class _WakingInbox(Inbox):
    """An Inbox that also wakes the control thread when a sample arrives (callback thread)."""

    def __init__(self, wake: threading.Event, clock: Callable[[], float]) -> None:
        super().__init__(clock)
        self._wake = wake

    def put(self, key: str, payload: bytes) -> None:
        super().put(key, payload)
        self._wake.set()


class _WakingLiveliness(Liveliness):
    """Liveliness that wakes the control thread on a change, so an agent loss stops at once."""

    def __init__(self, wake: threading.Event, clock: Callable[[], float]) -> None:
        super().__init__(clock)
        self._wake = wake

    def changed(self, key: str, alive: bool) -> None:
        super().changed(key, alive)
        self._wake.set()


class ZenohLink:
    """DriveLink of robot ``robot`` of fleet ``fleet`` over Zenoh (see the module docstring).

    ``open()`` (or the constructor with ``bus`` given) declares everything; ``close()`` drops
    the token and closes the session. ``status_source()`` (set by the backend with
    ``set_status_source``) returns the backend's counters for drive_status.
    """

    def __init__(self, fleet: str, robot: int, settings: ZenohSettings | None = None, *,
                 status_hz: float = 1.0, clock: Callable[[], float] = time.monotonic,
                 wall_clock: Callable[[], float] = time.time, bus: Bus | None = None,
                 fix_max_age_s: float = 1.0) -> None:
        self.fleet = keys.check_fleet(fleet)
        self.robot = int(robot)
        self.settings = settings or ZenohSettings()
        self.status_hz = float(status_hz)
        self.fix_max_age_s = float(fix_max_age_s)
        self._clock = clock
        self._wall = wall_clock
        self._wake = threading.Event()
        self.commands = _WakingInbox(self._wake, clock)
        self.fixes = Inbox(clock)
        self.agents = _WakingLiveliness(self._wake, clock)
        self.rejections = RejectionLog(log)
        self._seq = wire.SequenceFilter()
        self._lock = threading.Lock()          # decoding state (control thread; tests)
        self._cmd: AgentCommand | None = None
        epoch = time.time_ns()
        # one sequencer and lock per published kind: poses, events and status come from
        # different threads, and each kind's sequence must increase strictly
        self._out = {kind: (wire.Sequencer(self.robot, epoch, wall_clock), threading.Lock())
                     for kind in ("pose", "event", "status")}
        self._keys = {name: keys.topic(self.fleet, self.robot, name)
                      for name in ("cmd", "fix", "pose", "event", "drive_status")}
        self._agent_key = keys.alive(self.fleet, self.robot, "agent")
        self._pubs: dict = {}
        self.counts = {"commands": 0, "fixes": 0, "poses": 0, "events": 0, "statuses": 0,
                       "publish_errors": 0, "agent_lost": 0}
        self._was_alive = False
        self._status_source: Callable[[], dict] | None = None
        self._stop = threading.Event()
        self._status_thread: threading.Thread | None = None
        self.bus: Bus | None = None
        self._own_bus = bus is None
        if bus is not None:
            self._declare(bus)

    # -- lifecycle ----------------------------------------------------------------------------
    def open(self) -> ZenohLink:
        """Open the session and declare subscribers, publishers and the drive token."""
        if self.bus is None:
            if not self.settings.connect and not self.settings.listen \
                    and not self.settings.multicast and self.settings.config_file is None:
                log.warning("zenoh: no listen or connect endpoint and multicast off: this bridge "
                            "can reach nobody (set [zenoh] in the config file)")
            self._declare(Bus.open(self.settings))
        return self

    def _declare(self, bus: Bus) -> None:
        self.bus = bus
        bus.subscribe(self._keys["cmd"], self.commands)
        bus.subscribe(self._keys["fix"], self.fixes)
        bus.watch(self._agent_key, self.agents)
        for name in ("pose", "drive_status"):
            self._pubs[name] = bus.publisher(self._keys[name])
        # Events (bumper, cliff, serial error...) are rare and must arrive: reliable, blocking.
        self._pubs["event"] = bus.publisher(self._keys["event"], realtime=False)
        bus.token(keys.alive(self.fleet, self.robot, "drive"))
        self._status_thread = threading.Thread(target=self._status_loop, name="bridge-status",
                                               daemon=True)
        self._status_thread.start()
        log.info("zenoh link of robot %d of fleet %s up", self.robot, self.fleet)

    def set_status_source(self, source: Callable[[], dict]) -> None:
        """The backend's counters (name -> int or float) for drive_status."""
        self._status_source = source

    def close(self) -> None:
        """Publish a last status, drop the token and close the session (idempotent)."""
        self._stop.set()
        if self._status_thread is not None:
            self._status_thread.join(2.0)
            self._status_thread = None
        if self.bus is not None:
            self.publish_status()
            if self._own_bus:
                self.bus.close()
            self.bus = None

    # -- DriveLink: the agent's side ----------------------------------------------------------
    def latest_command(self) -> AgentCommand | None:
        with self._lock:
            for key, payload, at in self.commands.take():
                try:
                    msg = cast(wire.Cmd, wire.decode(payload, "cmd", self.robot))
                except wire.WireError as exc:
                    self.rejections.reject(exc.reason, f"on {key[:80]}: {exc}")
                    continue
                if not self._seq.accept(msg):
                    self.rejections.reject("replay", f"cmd seq {msg.header.seq}")
                    continue
                self.counts["commands"] += 1
                self._cmd = AgentCommand(msg.v, msg.omega, float(at), msg.header.seq)
            return self._cmd

    def wait_for_command(self, timeout_s: float) -> bool:
        """True as soon as a command sample or a liveliness change arrived (possibly one that
        ``latest_command`` then rejects: waking early is harmless), False after ``timeout_s``."""
        if self._wake.wait(max(0.0, timeout_s)):
            self._wake.clear()
            return True
        return False

    def agent_alive(self) -> bool:
        alive = self.agents.is_alive(self._agent_key)
        if self._was_alive and not alive:
            self.counts["agent_lost"] += 1
            with self._lock:  # the next agent may start an older epoch (a clock set back)
                self._seq.forget("cmd", self.robot)
        self._was_alive = alive
        return alive

    def take_fix(self) -> PositionFix | None:
        fix = None
        with self._lock:
            for key, payload, _ in self.fixes.take():
                try:
                    msg = cast(wire.Fix, wire.decode(payload, "fix", self.robot))
                except wire.WireError as exc:
                    self.rejections.reject(exc.reason, f"on {key[:80]}: {exc}")
                    continue
                age = self._wall() - msg.header.t  # the sender's send time, wall clocks
                if abs(age) > self.fix_max_age_s:
                    reason = "stale_fix" if age > 0 else "future_fix"
                    self.rejections.reject(reason, f"fix sent {age:+.3f} s ago, limit "
                                                   f"{self.fix_max_age_s:g} s")
                    continue
                if not self._seq.accept(msg):
                    self.rejections.reject("replay", f"fix seq {msg.header.seq}")
                    continue
                self.counts["fixes"] += 1
                fix = PositionFix(msg.x, msg.y, msg.theta, msg.radius)
        return fix

    # -- DriveLink: publishing ----------------------------------------------------------------
    def _put(self, name: str, kind: str, build) -> bool:
        pub = self._pubs.get(name)
        if pub is None:
            return False
        seqr, lock = self._out[kind]
        try:
            with lock:
                pub.put(wire.encode(build(seqr.next())))
            return True
        except Exception as exc:  # noqa: BLE001 - a bad value or a closing session: count it
            self.counts["publish_errors"] += 1
            if self.counts["publish_errors"] in (1, 10, 100, 1000):
                log.warning("publishing %s failed (%d so far): %s", name,
                            self.counts["publish_errors"], exc)
            return False

    def publish_pose(self, x: float, y: float, theta: float, v: float, omega: float,
                     radius: float, stamp: float, cmd_seq: int = -1) -> None:
        if self._put("pose", "pose", lambda h: wire.Pose(
                h, float(x), float(y), float(theta), float(v), float(omega), float(radius),
                float(stamp), int(cmd_seq))):
            self.counts["poses"] += 1

    def publish_event(self, kind: str, detail: str) -> None:
        if self._put("event", "event", lambda h: wire.Event(h, str(kind)[:200],
                                                              str(detail)[:200])):
            self.counts["events"] += 1

    # -- drive_status -------------------------------------------------------------------------
    def status_values(self) -> dict[str, float | int]:
        """The counters of one drive_status message (at most 48)."""
        st = self.commands.stats
        vals: dict[str, float | int] = {f"link_{k}": v for k, v in self.counts.items()}
        vals["link_cmd_superseded"] = st.superseded
        vals["agent_alive"] = int(self.agents.is_alive(self._agent_key))
        vals["rejected"] = self.rejections.total
        for reason, n in sorted(self.rejections.counts.items())[:12]:
            vals[f"rej_{reason}"] = n
        if self._status_source is not None:
            try:
                extra = self._status_source()
            except Exception:  # noqa: BLE001 - diagnostics must never break the link
                log.exception("the backend's status source failed")
                extra = {}
            for k, v in extra.items():
                if len(vals) >= MAX_COUNTERS:
                    break
                if isinstance(v, bool):
                    v = int(v)
                if isinstance(v, int) or (isinstance(v, float) and math.isfinite(v)):
                    vals.setdefault(str(k)[:64], v)
        return vals

    def publish_status(self) -> None:
        """One drive_status message now."""
        values = self.status_values()
        if self._put("drive_status", "status", lambda h: wire.Status(h, "drive", values)):
            self.counts["statuses"] += 1

    def _status_loop(self) -> None:
        period = 1.0 / self.status_hz
        while not self._stop.wait(period):
            self.publish_status()


class LinkUnavailable(RuntimeError):
    """The requested agent link cannot be built (yet)."""


def open_link(args: argparse.Namespace) -> ZenohLink:
    """The Zenoh link of a ``swarm-bridge`` process, opened: fleet, robot and ``[zenoh]`` from the
    file ``args.config`` (``args.robot`` and ``args.fleet``, where given, override the file).
    Raises LinkUnavailable with the reason when the settings are wrong or no session opens."""
    try:
        ident = load_identity(getattr(args, "config", None), getattr(args, "robot", None),
                              getattr(args, "fleet", None))
    except (OSError, ValueError) as exc:
        raise LinkUnavailable(f"bad link settings: {exc}") from None
    link = ZenohLink(ident.fleet, ident.robot, ident.zenoh, status_hz=ident.status_hz,
                     fix_max_age_s=ident.fix_max_age_s)
    try:
        return link.open()
    except Exception as exc:  # noqa: BLE001 - zenoh raises its own error types
        raise LinkUnavailable(f"cannot open the Zenoh session: {exc}") from None
