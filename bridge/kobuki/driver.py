"""Serial link to a Kobuki through pyserial: 115200 8N1, raw, no flow control.

``SerialDriver`` owns the port. Its reader thread opens the device (retrying every
``reconnect_interval_s`` while it is absent), reads, finds packets (``PacketFinder``) and calls
back, on that thread:

- ``on_packet(payload: bytes, t: float)`` for every valid packet (``t`` monotonic s on receipt);
- ``on_device(state: str, detail: str, t: float)`` with state ``connected`` (port opened),
  ``stall`` (no byte for ``stall_timeout_s``, default 0.1 s as kobuki_core), ``alive`` (bytes
  again after a stall) and ``error`` (a read or write failed; the port is closed and reopened).

``write(data)`` may be called from any thread; a failed write is reported through the reader
thread, which closes the port and starts reconnecting.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import serial

from .finder import PacketFinder

BAUDRATE = 115200
log = logging.getLogger(__name__)


@dataclass
class DriverStats:
    """Counters of a SerialDriver."""

    opens: int = 0
    open_failures: int = 0
    errors: int = 0
    stalls: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    writes: int = 0
    write_failures: int = 0
    callback_errors: int = 0


class SerialDriver:
    """Reader thread plus thread-safe writer on a Kobuki serial device (see the module docstring)."""

    def __init__(self, device: str, on_packet: Callable[[bytes, float], None],
                 on_device: Callable[[str, str, float], None], *, baudrate: int = BAUDRATE,
                 stall_timeout_s: float = 0.1, reconnect_interval_s: float = 1.0,
                 read_timeout_s: float = 0.005, write_timeout_s: float = 0.05,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.device = device
        self.baudrate = baudrate
        self.on_packet = on_packet
        self.on_device = on_device
        self.stall_timeout_s = stall_timeout_s
        self.reconnect_interval_s = reconnect_interval_s
        self.read_timeout_s = read_timeout_s
        self.write_timeout_s = write_timeout_s
        self.clock = clock
        self.finder = PacketFinder()
        self.stats = DriverStats()
        self.last_error: str | None = None
        self._ser: serial.Serial | None = None
        self._wlock = threading.Lock()
        self._broken: str | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.write_tap: Callable[[bytes, float], None] | None = None  # benchmarks: (data, t)

    @property
    def connected(self) -> bool:
        """True while the port is open."""
        return self._ser is not None

    def start(self) -> None:
        """Start the reader thread."""
        if self._thread is not None:
            raise RuntimeError("driver already started")
        self._thread = threading.Thread(target=self._run, name=f"kobuki-serial:{self.device}",
                                        daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the reader thread and close the port (send the final stop before this)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)
        self._close()

    def write(self, data: bytes) -> bool:
        """Write a whole packet; False (and the port marked broken) if it could not be written."""
        with self._wlock:
            ser = self._ser
            if ser is None or self._broken is not None:
                return False
            try:
                ser.write(data)
            except (serial.SerialException, OSError, ValueError) as exc:
                self.stats.write_failures += 1
                self._broken = f"write failed: {exc}"
                return False
            self.stats.writes += 1
            self.stats.bytes_out += len(data)
            if self.write_tap is not None:
                self.write_tap(data, self.clock())
            return True

    # -- reader thread --------------------------------------------------------------------
    def _open(self) -> bool:
        ser = serial.Serial()
        ser.port = self.device
        ser.baudrate = self.baudrate
        ser.bytesize = serial.EIGHTBITS
        ser.parity = serial.PARITY_NONE
        ser.stopbits = serial.STOPBITS_ONE
        ser.xonxoff = ser.rtscts = ser.dsrdtr = False
        ser.timeout = self.read_timeout_s
        ser.write_timeout = self.write_timeout_s
        ser.exclusive = True
        try:
            ser.open()
            ser.reset_input_buffer()
        except (serial.SerialException, OSError, ValueError) as exc:
            self.stats.open_failures += 1
            msg = f"cannot open {self.device}: {exc}"
            if msg != self.last_error:
                self.last_error = msg
            try:
                ser.close()
            except Exception:  # noqa: BLE001 - best effort on a half-open port
                pass
            return False
        with self._wlock:
            self._ser = ser
            self._broken = None
        self.finder.reset()
        self.stats.opens += 1
        return True

    def _close(self) -> None:
        with self._wlock:
            ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except Exception:  # noqa: BLE001 - closing a vanished device may fail
                pass

    def _fail(self, detail: str) -> None:
        self.stats.errors += 1
        self.last_error = detail
        self._close()
        self._device("error", detail, self.clock())

    def _device(self, state: str, detail: str, t: float) -> None:
        try:
            self.on_device(state, detail, t)
        except Exception:  # noqa: BLE001 - a callback bug must not kill the reader
            self.stats.callback_errors += 1
            log.exception("on_device(%s) failed", state)

    def _run(self) -> None:
        last_rx = 0.0
        stalled = False
        while not self._stop.is_set():
            if self._ser is None:
                if not self._open():
                    self._stop.wait(self.reconnect_interval_s)
                    continue
                last_rx = self.clock()
                stalled = False
                self._device("connected", f"{self.device} open at {self.baudrate} 8N1", last_rx)
                continue
            if self._broken is not None:
                self._fail(self._broken)
                continue
            ser = self._ser
            try:
                n = ser.in_waiting
                data = ser.read(n if n else 1)
                if len(data) == 1:
                    n = ser.in_waiting
                    if n:
                        data += ser.read(n)
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                # TypeError/AttributeError: pyserial internals when the port closes under us
                if self._stop.is_set():
                    break
                self._fail(f"read failed: {exc}")
                continue
            now = self.clock()
            if data:
                self.stats.bytes_in += len(data)
                last_rx = now
                if stalled:
                    stalled = False
                    self._device("alive", "bytes flowing again", now)
                for payload in self.finder.feed(data):
                    try:
                        self.on_packet(payload, now)
                    except Exception:  # noqa: BLE001 - bad input never kills the reader
                        self.stats.callback_errors += 1
                        log.exception("on_packet failed")
            elif not stalled and now - last_rx > self.stall_timeout_s:
                stalled = True
                self.stats.stalls += 1
                self._device("stall", f"no byte for {now - last_rx:.3f} s", now)
