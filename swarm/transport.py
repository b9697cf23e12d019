"""Zenoh transport of one process: opening the session, publishing, and receiving into an inbox.

One clear way, as in zenoh-python's examples: ``Bus.open(settings)``, declare publishers,
subscribers and liveliness tokens on it, and ``close()`` it in a ``finally`` (a process with a
callback subscriber and an unclosed session hangs at exit). Subscriber callbacks never block and
never call zenoh: they only put the sample into an ``Inbox``, which keeps the newest sample per
key ("latest value", never a growing queue) or, when the network is emulated, holds samples in a
bounded delay queue until their delivery time. The control loop drains the inbox once per step
and decodes there, so a slow consumer can never stall the session.
"""

from __future__ import annotations

import faulthandler
import heapq
import itertools
import json
import logging
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

log = logging.getLogger(__name__)

#: Distinct keys an inbox holds at most (a flood of random keys cannot grow memory).
MAX_KEYS = 4096
#: Samples the delay queue holds at most (the oldest are dropped, counted, beyond).
MAX_DELAYED = 65536
#: Seconds ``Bus.close`` waits for zenoh's undeclares and close (within the fleet launcher's
#: 10 s grace after SIGTERM).
CLOSE_TIMEOUT_S = 3.0


@dataclass(frozen=True)
class ZenohSettings:
    """How a process joins the fleet's Zenoh network.

    mode: "peer" (default) or "client"; listen / connect: endpoints such as "tcp/127.0.0.1:7447";
    multicast: multicast scouting on or off (off by default: tests and many Wi-Fi networks need
    static endpoints), multicast_interface: "auto" or an interface name; lease_ms: the transport
    lease (a frozen or unplugged peer is declared gone after it, so it is short); config_file: a
    Zenoh JSON5 file loaded first (the keys above, where given, override it); extra: more
    Zenoh config keys (path -> JSON value).
    """

    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast: bool = False
    multicast_interface: str = "auto"
    lease_ms: int = 2000
    config_file: str | None = None
    extra: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client", "router"):
            raise ValueError(f"zenoh.mode: must be peer, client or router, got {self.mode!r}")
        for name in ("listen", "connect"):
            for ep in getattr(self, name):
                if not isinstance(ep, str) or "/" not in ep:
                    raise ValueError(f"zenoh.{name}: {ep!r} is not an endpoint like "
                                     "'tcp/127.0.0.1:7447'")
        if not (isinstance(self.lease_ms, int) and 100 <= self.lease_ms <= 600000):
            raise ValueError(f"zenoh.lease_ms: must be an integer in [100, 600000], "
                             f"got {self.lease_ms!r}")

    def config(self):
        """The ``zenoh.Config`` of these settings."""
        import zenoh

        if self.config_file is not None:
            path = Path(self.config_file)
            if not path.is_file():
                raise ValueError(f"zenoh.config_file: {path} does not exist")
            conf = zenoh.Config.from_file(str(path))
        else:
            conf = zenoh.Config()
        entries: list[tuple[str, Any]] = [("mode", self.mode)]
        if self.config_file is None or self.listen:
            entries.append(("listen/endpoints", list(self.listen)))
        if self.config_file is None or self.connect:
            entries.append(("connect/endpoints", list(self.connect)))
        if self.config_file is None:
            entries += [("scouting/multicast/enabled", bool(self.multicast)),
                        ("scouting/multicast/interface", self.multicast_interface),
                        ("transport/link/tx/lease", int(self.lease_ms)),
                        ("transport/link/tx/keep_alive", 4)]
        entries += list(self.extra)
        for key, value in entries:
            conf.insert_json5(key, json.dumps(value))
        return conf


class SampleSink(Protocol):
    """What ``Bus.subscribe`` feeds: an ``Inbox``, or anything with its ``put``."""

    def put(self, key: str, payload: bytes) -> None: ...


@dataclass
class InboxStats:
    """Counters of an inbox (all since it was made)."""

    received: int = 0
    superseded: int = 0  # replaced by a newer sample of the same key before being read
    key_limit: int = 0  # dropped: too many distinct keys
    queue_limit: int = 0  # dropped: delay queue full
    impaired_drop: int = 0  # dropped by the emulated network
    screened: int = 0  # rejected by the screen before storing
    errors: int = 0  # dropped because the delay or the screen raised (a bug: never silent)


class Inbox:
    """Thread-safe store of received samples: the newest per key, optionally behind a delay.

    ``put`` is called from zenoh's callback thread, ``take`` from the control loop. ``delay``
    (optional) maps (key, payload, now) to the list of delivery delays of the emulated network
    (s; [] drops the sample); it runs on the callback thread and must be cheap. ``screen``
    (optional) validates a sample before it may replace the newest one of its key: it returns
    what to store (typically the decoded message) or None to reject it (the screen counts its
    own rejections). Without it, a flood of garbage on a key would supersede the genuine
    samples before the loop reads them.
    """

    def __init__(self, clock: Callable[[], float] = time.monotonic,
                 delay: Callable[[str, bytes, float], list[float]] | None = None,
                 screen: Callable[[str, bytes], Any] | None = None) -> None:
        self._clock = clock
        self._delay = delay
        self._screen = screen
        self._lock = threading.Lock()
        self._latest: dict[str, tuple[Any, float]] = {}
        self._heap: list[tuple[float, int, str, Any]] = []
        self._order = itertools.count()
        self.stats = InboxStats()

    def put(self, key: str, payload: bytes) -> None:
        """Store one received sample (callback thread). Never raises: a delay or screen that
        does is counted in ``stats.errors`` and the sample dropped (an exception would only
        reach zenoh's callback thread, one traceback per sample and nothing counted)."""
        now = self._clock()
        try:
            delays = [0.0] if self._delay is None else self._delay(key, payload, now)
            if delays and self._screen is not None:
                payload = self._screen(key, payload)
        except Exception as exc:
            with self._lock:
                self.stats.received += 1
                self.stats.errors += 1
                first = self.stats.errors == 1
            if first:
                log.error("inbox: dropping a sample on %r: %s: %s", str(key)[:80],
                          type(exc).__name__, exc)
            return
        with self._lock:
            self.stats.received += 1
            if not delays:
                self.stats.impaired_drop += 1
                return
            if payload is None:
                self.stats.screened += 1
                return
            for d in delays:
                if d <= 0:
                    self._store(key, payload, now)
                elif len(self._heap) >= MAX_DELAYED:
                    self.stats.queue_limit += 1
                else:
                    heapq.heappush(self._heap, (now + d, next(self._order), key, payload))

    def _store(self, key: str, payload: Any, at: float) -> None:
        if key in self._latest:
            self.stats.superseded += 1
        elif len(self._latest) >= MAX_KEYS:
            self.stats.key_limit += 1
            return
        self._latest[key] = (payload, at)

    def peek(self) -> list[tuple[str, Any, float]]:
        """The newest sample stored per key, as ``take`` gives them, left in the inbox (the
        delayed ones not yet due are not included)."""
        with self._lock:
            items = [(k, p, at) for k, (p, at) in self._latest.items()]
        return sorted(items, key=lambda item: item[2])

    def take(self) -> list[tuple[str, Any, float]]:
        """Everything delivered by now, as (key, payload, delivery time), oldest first; the
        inbox is empty of them afterwards."""
        now = self._clock()
        with self._lock:
            heap = self._heap
            while heap and heap[0][0] <= now:
                at, _, key, payload = heapq.heappop(heap)
                self._store(key, payload, at)
            items = sorted(((k, p, at) for k, (p, at) in self._latest.items()),
                           key=lambda item: item[2])
            self._latest = {}
        return items


class Liveliness:
    """The set of live tokens under a key expression, kept by a liveliness subscriber."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        self._alive: dict[str, float] = {}
        self._gone: dict[str, float] = {}
        #: Changes recorded so far: what was read of the tokens holds while it is unchanged.
        self.version = 0

    def changed(self, key: str, alive: bool) -> None:
        """Record a token appearing (alive) or disappearing (callback thread)."""
        now = self._clock()
        with self._lock:
            if alive:
                self._alive[key] = now
                self._gone.pop(key, None)
            else:
                self._alive.pop(key, None)
                self._gone[key] = now
            self.version += 1

    def alive(self) -> set[str]:
        """Keys of the tokens alive now."""
        with self._lock:
            return set(self._alive)

    def is_alive(self, key: str) -> bool:
        with self._lock:
            return key in self._alive

    def gone_since(self, key: str) -> float | None:
        """When the token ``key`` disappeared (clock time), or None if it did not."""
        with self._lock:
            return self._gone.get(key)

    def gone(self) -> dict[str, float]:
        """When each token that disappeared (and did not come back) did (clock time), now."""
        with self._lock:
            return dict(self._gone)


@dataclass
class Bus:
    """One open Zenoh session and what was declared on it (closed together by ``close``)."""

    session: Any
    _declared: list = field(default_factory=list)
    _publishers: dict = field(default_factory=dict)
    #: Real-time messages are sent at once, each on its own (zenoh's ``express``): what one
    #: robot's agent wants. A host of many agents batches them (``SharedBus``).
    EXPRESS = True

    @classmethod
    def open(cls, settings: ZenohSettings) -> Bus:
        """Open a session with ``settings``."""
        import zenoh

        zenoh.init_log_from_env_or("error")
        return cls(zenoh.open(settings.config()))

    def publisher(self, key: str, realtime: bool = True):
        """A publisher on ``key``. Real-time (default): drops instead of blocking when the
        network is congested, since state, commands and poses are superseded every step and a
        late one is worthless. ``realtime=False``: reliable delivery that waits for the
        congestion to clear, for rare messages that must not be lost (events)."""
        import zenoh

        if realtime:
            pub = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.REAL_TIME, express=self.EXPRESS)
        else:
            pub = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK,
                priority=zenoh.Priority.INTERACTIVE_HIGH,
                reliability=zenoh.Reliability.RELIABLE)
        self._declared.append(pub)
        return pub

    def put(self, key: str, data: bytes, declare: bool = True) -> None:
        """Publish ``data`` on ``key`` with a real-time publisher declared on first use, or
        (``declare=False``: keys that change, such as a tiled state's) with the session's own
        put and the same QoS, declaring nothing."""
        if not declare:
            import zenoh

            self.session.put(key, data, congestion_control=zenoh.CongestionControl.DROP,
                             priority=zenoh.Priority.REAL_TIME, express=self.EXPRESS)
            return
        pub = self._publishers.get(key)
        if pub is None:
            pub = self._publishers[key] = self.publisher(key)
        pub.put(data)

    def prepare(self, key: str) -> None:
        """Declare the real-time publisher of ``key`` now rather than at its first put."""
        if key not in self._publishers:
            self._publishers[key] = self.publisher(key)

    def subscribe(self, key_expr: str, inbox: SampleSink):
        """Feed every sample matching ``key_expr`` into ``inbox``; returns the subscriber (for
        ``unsubscribe``)."""
        def on_sample(sample, put=inbox.put) -> None:
            put(str(sample.key_expr), sample.payload.to_bytes())

        sub = self.session.declare_subscriber(key_expr, on_sample)
        self._declared.append(sub)
        return sub

    def unsubscribe(self, sub) -> None:
        """Undeclare a subscriber of ``subscribe`` (local gossip's tiles follow the robot).
        Since zenoh 1.8 the undeclare waits for a callback under way; ours never blocks."""
        try:
            self._declared.remove(sub)
        except ValueError:
            return
        sub.undeclare()

    def token(self, key: str) -> None:
        """Declare a liveliness token (dropped at close, or by the peers after the lease)."""
        self._declared.append(self.session.liveliness().declare_token(key))

    def watch(self, key_expr: str, live: Liveliness) -> None:
        """Keep ``live`` up to date with the tokens matching ``key_expr`` (history included)."""
        import zenoh

        def on_change(sample, changed=live.changed) -> None:
            changed(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        self._declared.append(self.session.liveliness().declare_subscriber(
            key_expr, on_change, history=True))

    def close(self, timeout_s: float = CLOSE_TIMEOUT_S) -> bool:
        """Undeclare everything and close the session (idempotent), waiting at most
        ``timeout_s``; False when that did not finish in time.

        The undeclares and the close run on a thread of their own: a callback subscriber's
        undeclare can deadlock inside zenoh (eclipse-zenoh/zenoh-python#434), and a close can
        hang under load, and a process that is leaving must not hang with them. On a timeout
        the stacks of every thread are written to stderr (the process's log) for diagnosis,
        and the caller ends the process without waiting for zenoh (``swarm.runtime``).
        """
        declared, self._declared = list(reversed(self._declared)), []
        self._publishers.clear()
        session, self.session = self.session, None
        if session is None and not declared:
            return True
        done = threading.Event()

        def close_all() -> None:
            for obj in declared:
                try:
                    obj.undeclare()
                except Exception:  # already undeclared or session gone: closing anyway
                    pass
            try:
                if session is not None:
                    session.close()
            except Exception as exc:  # zenoh's close can time out under load: we are leaving
                log.warning("the Zenoh session did not close cleanly: %s", exc)
            finally:
                done.set()

        threading.Thread(target=close_all, name="zenoh-close", daemon=True).start()
        if done.wait(timeout_s):
            return True
        log.warning("the Zenoh session did not close within %.1f s; the stacks:", timeout_s)
        write_stacks()
        return False


#: Samples a shared subscriber keeps between two ``SharedBus.pump`` calls (the oldest go first
#: beyond it: states and poses are superseded every period anyway).
SHARED_RING = 4096
#: Token changes a shared liveliness subscriber keeps between two pumps (none is dropped: a
#: full channel holds zenoh back instead; the host pumps every few ms).
SHARED_LIVELINESS_FIFO = 65536


class _Fanout:
    """The sinks of one shared subscriber: each sample goes to every one, in turn."""

    def __init__(self) -> None:
        self.sinks: tuple[SampleSink, ...] = ()  # replaced whole, never changed in place

    def put(self, key: str, payload: bytes) -> None:
        for sink in self.sinks:
            sink.put(key, payload)


class SharedBus(Bus):
    """A ``Bus`` for several agents on one session (``swarm.host``): one zenoh subscriber per
    key expression, whoever asks for it, its samples handed to every inbox that asked, on the
    caller's thread (``pump``).

    zenoh-python runs each callback subscriber on a Python thread of its own, so K agents with
    their own subscribers (every state, beacon and token, each agent's pose and tiles) would
    start hundreds of threads per process, all contending for the interpreter with the control
    loop. Here a subscriber is a channel (``RingChannel``; a ``FifoChannel`` for liveliness,
    which must lose nothing) that ``pump`` drains: no thread, and the samples are screened by
    the thread that then runs the agents' steps. A subscription stays declared while one inbox
    still wants it. ``watch`` on a key expression already watched passes its live tokens to the
    new watcher first (history, as zenoh gives it). Subscriptions may come and go from other
    threads (the agents' ``Declarer``).

    Its real-time messages are not ``express``: zenoh batches what the agents put in one
    period's burst into few link writes (sent by its own threads), where an express put makes
    the caller write to every link at once. Measured on loopback with 3 peers: 3-5 us of the
    caller's CPU per put against 21-26 us (docs/fleet.md, "What the agents of a host share").
    """

    EXPRESS = False

    def __init__(self, session: Any) -> None:
        super().__init__(session)
        self._fans: dict[str, tuple[Any, _Fanout]] = {}
        self._lives: dict[str, tuple[Any, Liveliness, list[Liveliness]]] = {}
        self._lives_drained: tuple[tuple[Any, Liveliness, list[Liveliness]], ...] = ()
        self._lock = threading.Lock()
        self._drained: tuple[tuple[Any, _Fanout], ...] = ()
        self.pump_errors = 0  # drains of a subscriber that raised (undeclared meanwhile)

    @property
    def shared_keys(self) -> int:
        """Sample subscribers declared on the session now (each a key expression)."""
        return len(self._fans)

    def subscribe(self, key_expr: str, inbox: SampleSink):
        """Feed every sample of ``key_expr`` into ``inbox`` too (at each ``pump``); the handle
        for ``unsubscribe``."""
        import zenoh

        with self._lock:
            entry = self._fans.get(key_expr)
            if entry is not None:
                entry[1].sinks = (*entry[1].sinks, inbox)
                return (key_expr, inbox)
        # Declared outside the lock: a declaration can take long under load (zenoh routes it to
        # every peer), and ``pump`` or the other declarers must not wait for it.
        sub = self.session.declare_subscriber(key_expr, zenoh.handlers.RingChannel(SHARED_RING))
        with self._lock:
            entry = self._fans.get(key_expr)
            spare = entry is not None  # another thread declared the same key meanwhile
            if entry is None:
                self._declared.append(sub)
                entry = self._fans[key_expr] = (sub, _Fanout())
                self._drained = (*self._drained, entry)
            entry[1].sinks = (*entry[1].sinks, inbox)
        if spare:
            sub.undeclare()
        return (key_expr, inbox)

    def unsubscribe(self, sub) -> None:
        """Stop feeding ``sub``'s inbox; undeclare the subscriber when no inbox is left."""
        key_expr, inbox = sub
        with self._lock:
            entry = self._fans.get(key_expr)
            if entry is None:
                return
            sinks = list(entry[1].sinks)
            if inbox in sinks:
                sinks.remove(inbox)
            entry[1].sinks = tuple(sinks)
            if sinks:
                return
            del self._fans[key_expr]
            self._drained = tuple(e for e in self._drained if e is not entry)
        super().unsubscribe(entry[0])

    def watch(self, key_expr: str, live: Liveliness) -> None:
        """Keep ``live`` up to date with the tokens of ``key_expr`` (at each ``pump``; the live
        ones known now first). Called from the thread that pumps (the agents' ``declare``)."""
        import zenoh

        with self._lock:
            entry = self._lives.get(key_expr)
            if entry is None:
                sub = self.session.liveliness().declare_subscriber(
                    key_expr, zenoh.handlers.FifoChannel(SHARED_LIVELINESS_FIFO), history=True)
                self._declared.append(sub)
                entry = self._lives[key_expr] = (sub, Liveliness(), [])
                self._lives_drained = (*self._lives_drained, entry)
            for key in sorted(entry[1].alive()):
                live.changed(key, True)
            entry[2].append(live)

    def pump(self) -> int:
        """Hand every sample and token change received since the last call to the inboxes and
        watchers that want it (this thread runs their screens); how many samples."""
        import zenoh

        n = 0
        for sub, master, watchers in self._lives_drained:  # read whole: no lock to wait for
            for change in self._drain(sub):
                key, alive = str(change.key_expr), change.kind == zenoh.SampleKind.PUT
                master.changed(key, alive)
                for w in watchers:
                    w.changed(key, alive)
        for sub, fan in self._drained:
            for sample in self._drain(sub):
                fan.put(str(sample.key_expr), sample.payload.to_bytes())
                n += 1
        return n

    def _drain(self, sub) -> list:
        out = []
        try:
            while (sample := sub.try_recv()) is not None:
                out.append(sample)
        except Exception:  # undeclared meanwhile (a tile left): what it had is dropped
            self.pump_errors += 1
        return out


def write_stacks() -> None:
    """The stacks of every thread, to stderr (faulthandler's form where stderr is a file)."""
    try:
        faulthandler.dump_traceback(sys.stderr, all_threads=True)
    except (AttributeError, ValueError, OSError):  # no file descriptor (a captured stderr)
        for ident, frame in sys._current_frames().items():
            print(f"Thread {ident:#x}:\n{''.join(traceback.format_stack(frame))}",
                  file=sys.stderr)


def free_ports(n: int, host: str = "127.0.0.1") -> list[int]:
    """``n`` distinct TCP ports free on ``host`` now (for loopback fleets and tests)."""
    import socket

    socks, ports = [], []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.bind((host, 0))
            socks.append(s)
            ports.append(s.getsockname()[1])
    finally:
        for s in socks:
            s.close()
    return ports


def endpoints(ports: Iterable[int], host: str = "127.0.0.1") -> list[str]:
    """TCP endpoints on ``host`` for ``ports``."""
    return [f"tcp/{host}:{int(p)}" for p in ports]

