"""A fake Kobuki on a pseudo-terminal, for tests, benchmarks and fleet runs without robots.

``KobukiEmulator`` opens a pty (slave in raw mode), points a stable symlink at it (``path``: open
that, like /dev/kobuki) and runs a thread that streams a feedback packet every 20 ms of simulated
time (``time_scale`` simulated seconds per real second), executes BaseControl with the unicycle
model of ``model.py`` at the moment each command arrives, answers RequestExtra and
GetControllerGain in the next packet, and injects faults (``faults.py``) on a schedule or on
demand (``inject``). Commands are parsed with the same resynchronising finder as the bridge.
On device loss the pty is closed and the symlink removed; when it comes back a new pty is made
and the symlink points at it. While the device is lost or stalled the base keeps executing its
last command, as the real one may.

Driven by its owner instead of its thread (``simworld``'s world process, whose physics moves the
wheels): ``open()`` the pty, then ``poll()`` to take the commands waiting on it and
``send_feedback()`` to stream one packet of the model's state, with a ``model`` object of the
``KobukiModel`` interface that the owner keeps up to date.
"""

from __future__ import annotations

import errno
import os
import random
import select
import tempfile
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from .commands import CommandId, decode_commands
from .faults import DEFAULT_BITS, DEFAULT_DUR, EVENT_FAULTS, PACKET_FAULTS, FaultSpec
from .finder import PacketFinder
from .framing import frame, sub_payload
from .model import KobukiModel, ModelConfig, payload_of

PERIOD_S = 0.02
MAX_OUTBOX = 8192


@dataclass
class EmulatorStats:
    """Counters of a KobukiEmulator."""

    packets_sent: int = 0
    packets_unread: int = 0     # dropped because nobody read the pty
    packets_stalled: int = 0    # not sent during a stall or device loss
    faults: int = 0
    commands: int = 0
    command_problems: int = 0
    losses: int = 0


@dataclass(frozen=True)
class ReceivedCommand:
    """A command as the emulator received it: monotonic time (s), id, fields."""

    t: float
    id: int
    fields: dict


def wrap_config() -> ModelConfig:
    """Counters a little short of their wraparound (left encoder, timestamp, gyro)."""
    return ModelConfig(left_encoder=0xFFFF - 300, right_encoder=300, timestamp_ms=0xFFFF - 500,
                       angle_cdeg=17950)


class KobukiEmulator:
    """Emulated Kobuki on a pty; ``start()``, read ``path``, ``stop()`` (also a context manager)."""

    def __init__(self, link_path: str | os.PathLike | None = None, *,
                 faults: list[FaultSpec] | None = None, model: ModelConfig | None = None,
                 time_scale: float = 1.0, seed: int = 1,
                 clock: Callable[[], float] = time.monotonic,
                 base: KobukiModel | None = None) -> None:
        if not time_scale > 0:
            raise ValueError("time_scale must be > 0")
        faults = list(faults or [])
        if model is None and any(f.name == "wrap" for f in faults):
            model = wrap_config()
        self.model = base if base is not None else KobukiModel(model)
        self.time_scale = time_scale
        self.clock = clock
        self.rng = random.Random(seed)
        self.stats = EmulatorStats()
        self.finder = PacketFinder()
        self.commands: list[ReceivedCommand] = []
        self._own_dir: tempfile.TemporaryDirectory | None = None
        if link_path is None:
            self._own_dir = tempfile.TemporaryDirectory(prefix="kobuki-emu-")
            link_path = Path(self._own_dir.name) / "kobuki"
        self.path = str(link_path)
        self.pty_name: str | None = None
        self._master: int | None = None
        self._slave: int | None = None
        self._outbox = bytearray()
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._schedule = [(f.at, f) for f in faults if f.name not in ("wrap",)]
        self._pending_packet: list[str] = []       # packet faults for the next packet
        self._until: dict[str, float] = {}         # stall/loss/sensor end times (real s)
        self._sensor_bits: dict[str, int] = {}
        self._extra_flags = 0
        self._extra_gain = False
        self._t0 = 0.0
        self._next = 0.0
        self._k = 0

    # -- lifecycle ----------------------------------------------------------------------------
    def start(self) -> KobukiEmulator:
        """Open the pty and start streaming."""
        self._open_pty()
        self._t0 = self.clock()
        self._k = 0
        self._next = self._t0 + PERIOD_S / self.time_scale
        self._schedule = [(self._t0 + at, f) for at, f in self._schedule]
        self._thread = threading.Thread(target=self._run, name="kobuki-emulator", daemon=True)
        self._thread.start()
        return self

    def open(self) -> KobukiEmulator:
        """Open the pty without the streaming thread: the owner calls ``poll`` and
        ``send_feedback`` (faults are then only those injected with ``inject``)."""
        self._open_pty()
        self._t0 = self.clock()
        self._schedule = []
        return self

    def poll(self) -> int:
        """Driven mode: execute every command waiting on the pty now, end the injected faults
        that are over; returns the number of commands taken."""
        with self._cond:
            now = self.clock()
            self._expire(now)
            before = self.stats.commands
            while self._master is not None:
                try:
                    data = os.read(self._master, 4096)
                except OSError:  # EAGAIN: nothing waiting; EIO: the other side closed
                    break
                if not data:
                    break
                self._take(data, now)
            return self.stats.commands - before

    def send_feedback(self) -> bool:
        """Driven mode: one feedback packet of the model's state now (False while a stall or a
        loss holds it back)."""
        with self._cond:
            if self._master is None or "stall" in self._until:
                self.stats.packets_stalled += 1
                self._pending_packet.clear()
                return False
            self._send_packet()
            self._flush()
            return True

    def stop(self) -> None:
        """Stop streaming, close the pty, remove the symlink (and its temporary folder)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self._close_pty()
        if self._own_dir is not None:
            self._own_dir.cleanup()
            self._own_dir = None

    def __enter__(self) -> KobukiEmulator:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- test and benchmark API -------------------------------------------------------------
    def inject(self, name: str, dur: float | None = None, bits: int | None = None) -> None:
        """Inject a fault now (packet faults hit the next packet)."""
        with self._cond:
            self._apply_fault(FaultSpec(name, 0.0, None, DEFAULT_DUR.get(name, 0.0)
                                        if dur is None else dur,
                                        DEFAULT_BITS.get(name, 0) if bits is None else bits),
                              self.clock())

    def truth(self) -> tuple[float, float, float]:
        """Ground-truth pose (x m, y m, theta rad unwrapped), advanced to now."""
        with self._cond:
            self.model.advance_to(self._sim_time(self.clock()))
            return self.model.truth()

    def base_controls(self, since: float = -1e300) -> list[tuple[float, int, int]]:
        """BaseControl commands received after ``since``: (t monotonic s, speed, radius)."""
        with self._cond:
            return [(c.t, c.fields["speed_mm_s"], c.fields["radius_mm"]) for c in self.commands
                    if c.id == CommandId.BASE_CONTROL and c.t > since]

    def wait_command(self, pred: Callable[[ReceivedCommand], bool], timeout_s: float,
                     since: float = -1e300) -> ReceivedCommand | None:
        """First received command after ``since`` that satisfies ``pred``, waiting if needed."""
        deadline = self.clock() + timeout_s
        i = 0
        with self._cond:
            while True:
                while i < len(self.commands):
                    c = self.commands[i]
                    i += 1
                    if c.t > since and pred(c):
                        return c
                left = deadline - self.clock()
                if left <= 0:
                    return None
                self._cond.wait(min(left, 0.01))

    def wait_stop(self, timeout_s: float, since: float = -1e300) -> float | None:
        """Time (monotonic s) of the first BaseControl (0, *) received after ``since``."""
        c = self.wait_command(lambda c: c.id == CommandId.BASE_CONTROL
                              and c.fields["speed_mm_s"] == 0, timeout_s, since)
        return None if c is None else c.t

    @property
    def lost(self) -> bool:
        """True while the device is gone."""
        return self._master is None

    # -- pty ----------------------------------------------------------------------------------
    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.pty_name = os.ttyname(slave)
        tmp = f"{self.path}.tmp{os.getpid()}"
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        os.symlink(self.pty_name, tmp)
        os.replace(tmp, self.path)
        self.finder.reset()
        self._outbox.clear()

    def _close_pty(self) -> None:
        try:
            if os.path.islink(self.path):
                os.unlink(self.path)
        except OSError:
            pass
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None

    # -- thread -------------------------------------------------------------------------------
    def _sim_time(self, now: float) -> float:
        return max(self.model.t, (now - self._t0) * self.time_scale)

    def _run(self) -> None:
        while not self._stop.is_set():
            now = self.clock()
            with self._cond:
                self._run_schedule(now)
                if "loss" in self._until and self._master is not None:
                    self.stats.losses += 1
                    self._close_pty()
                self._expire(now)
            if self._master is None:
                self._stop.wait(max(0.0, min(self._next, self._until.get("loss", now)) - now))
                with self._cond:
                    self._packet_due(self.clock())
                continue
            timeout = max(0.0, self._next - now)
            try:
                want_w = [self._master] if self._outbox else []
                readable, writable, _ = select.select([self._master], want_w, [], timeout)
            except (OSError, ValueError):
                continue
            with self._cond:
                if readable and self._master is not None:
                    self._read(self.clock())
                if writable:
                    self._flush()
                self._packet_due(self.clock())

    def _read(self, now: float) -> None:
        if self._master is None:
            return
        try:
            data = os.read(self._master, 4096)
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EIO):
                return
            raise
        self._take(data, now)

    def _take(self, data: bytes, now: float) -> None:
        for payload in self.finder.feed(data):
            cmds, problems = decode_commands(payload)
            self.stats.command_problems += len(problems)
            for c in cmds:
                self._execute(c.id, c.fields, now)
        self._cond.notify_all()

    def _execute(self, cid: int, fields: dict, now: float) -> None:
        self.stats.commands += 1
        self.commands.append(ReceivedCommand(now, cid, fields))
        m = self.model
        if cid == CommandId.BASE_CONTROL:
            m.advance_to(self._sim_time(now))
            m.set_command(fields["speed_mm_s"], fields["radius_mm"])
        elif cid == CommandId.REQUEST_EXTRA:
            self._extra_flags |= fields["flags"]
        elif cid == CommandId.GET_CONTROLLER_GAIN:
            self._extra_gain = True
        elif cid == CommandId.SET_CONTROLLER_GAIN:
            m.gains = (fields["type"], fields["p"], fields["i"], fields["d"])
        elif cid == CommandId.GP_OUTPUT:
            m.gp_output = fields["word"]

    def _packet_due(self, now: float) -> None:
        if now < self._next:
            return
        self._k += 1
        sim_t = self._k * PERIOD_S
        self.model.advance_to(sim_t)
        if now - self._next > 0.2:  # far behind (suspended?): skip ahead instead of bursting
            skip = int((now - self._next) * self.time_scale / PERIOD_S)
            self._k += skip
        self._next = self._t0 + (self._k + 1) * PERIOD_S / self.time_scale
        if self._master is None or "stall" in self._until:
            self.stats.packets_stalled += 1
            self._pending_packet.clear()
            return
        self._send_packet()

    def _send_packet(self) -> None:
        m = self.model
        m.bumper = self._sensor_bits.get("bumper", 0)
        m.cliff = self._sensor_bits.get("cliff", 0)
        m.wheel_drop = self._sensor_bits.get("wheel_drop", 0)
        faults, self._pending_packet = self._pending_packet, []
        items = m.stream_items(aa55="aa55" in faults)
        items += m.extra_items(self._extra_flags, self._extra_gain)
        self._extra_flags, self._extra_gain = 0, False
        payload = payload_of(items)
        if "unknown_id" in faults:
            n = self.rng.randint(0, 12)
            junk = bytes(self.rng.randrange(256) for _ in range(n))
            cut = len(payload_of(items[:1]))
            payload = payload[:cut] + sub_payload(self.rng.choice((2, 7, 8, 30, 99, 200)), junk) \
                + payload[cut:]
        pkt = bytearray(frame(payload[:255]))
        if "bad_checksum" in faults:
            pkt[-1] ^= 0x5A
        if "truncate" in faults:
            pkt = pkt[:self.rng.randint(3, len(pkt) - 2)]
        if "garbage" in faults:
            g = bytes(self.rng.randrange(256) for _ in range(self.rng.randint(1, 20)))
            pkt = bytearray(g + b"\xaa\x55\x4d" + g[:5]) + pkt
        self._write(bytes(pkt))

    def _write(self, data: bytes) -> None:
        self._outbox += data
        if not self._flush() and len(self._outbox) > MAX_OUTBOX:
            self.stats.packets_unread += 1
            self._outbox.clear()
        else:
            self.stats.packets_sent += 1

    def _flush(self) -> bool:
        """Write what the pty takes; True when the outbox is empty."""
        while self._outbox and self._master is not None:
            try:
                n = os.write(self._master, self._outbox)
            except BlockingIOError:
                return False
            except OSError:
                return False
            del self._outbox[:n]
        return not self._outbox

    # -- faults -------------------------------------------------------------------------------
    def _run_schedule(self, now: float) -> None:
        keep = []
        for t, f in self._schedule:
            if t <= now:
                self._apply_fault(f, now)
                if f.every:
                    keep.append((t + f.every, f))
            else:
                keep.append((t, f))
        self._schedule = keep

    def _apply_fault(self, f: FaultSpec, now: float) -> None:
        self.stats.faults += 1
        if f.name in PACKET_FAULTS:
            self._pending_packet.append(f.name)
        elif f.name == "loss":
            self._until["loss"] = now + f.dur  # the emulator thread closes the pty (it owns it)
        elif f.name in EVENT_FAULTS:
            self._until[f.name] = now + f.dur
            if f.name != "stall":
                self._sensor_bits[f.name] = f.bits
        else:
            raise ValueError(f"fault {f.name!r} cannot be injected while running")

    def _expire(self, now: float) -> None:
        for name, t in list(self._until.items()):
            if now >= t:
                del self._until[name]
                self._sensor_bits.pop(name, None)
                if name == "loss" and self._master is None and not self._stop.is_set():
                    self._open_pty()
