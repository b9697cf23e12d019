"""Stream packet finder: turns a byte stream into validated payloads, resynchronising on errors.

A candidate starts at every ``AA 55``; it is accepted only when its LEN is in range, all its bytes
have arrived, the checksum is right and (optionally) its sub-payloads tile the payload. A rejected
candidate costs one byte: scanning restarts just after its ``AA``, so a real packet hidden behind a
truncated one, or behind a false header inside a payload, is still found. A valid-looking
candidate that is not followed by a header and holds a plausible header whose packet would run
past its end is taken for a truncated packet completed by the next one's bytes, and rejected;
when the bytes after it have not arrived yet, the decision waits for them (in a clean stream only
packets holding such a header wait, for one period). After a truncation the following packets
may wait until the false candidate's LEN is covered (at most 255 bytes, about three packets),
but none is lost. The stream is never split on ``AA 55``: once in sync, whole packets are
consumed, and ``AA 55`` inside them is payload.
"""

from __future__ import annotations

from dataclasses import dataclass

from .framing import HEADER, MAX_PAYLOAD, MIN_PAYLOAD, tiles


@dataclass
class FinderStats:
    """Counters of a PacketFinder (bytes and packets since creation)."""

    packets: int = 0          # payloads accepted
    bad_checksum: int = 0     # candidates rejected for their checksum
    bad_length: int = 0       # candidates rejected for LEN out of range
    malformed: int = 0        # checksum right but sub-payloads do not tile the payload
    skipped_bytes: int = 0    # bytes discarded while looking for a header
    overlapped: int = 0       # valid-looking candidates overruled by a packet starting inside


class PacketFinder:
    """Incremental packet finder: ``feed(data)`` returns the payloads completed by ``data``."""

    def __init__(self, check_structure: bool = True, max_buffer: int = 4096) -> None:
        self.stats = FinderStats()
        self.check_structure = check_structure
        self._buf = bytearray()
        self._max_buffer = max(max_buffer, 2 * (MAX_PAYLOAD + 4))

    def reset(self) -> None:
        """Drop any partial packet (e.g. after the device was reopened)."""
        self._buf.clear()

    @property
    def pending(self) -> int:
        """Bytes held waiting for the rest of a candidate packet."""
        return len(self._buf)

    def feed(self, data: bytes) -> list[bytes]:
        """Add ``data`` to the stream; return every payload it completes, in order."""
        buf = self._buf
        buf += data
        out: list[bytes] = []
        st = self.stats
        i = 0
        n = len(buf)
        while True:
            j = buf.find(HEADER, i)
            if j < 0:
                # keep a trailing AA (it may be the first half of a header)
                keep = 1 if n > i and buf[-1] == HEADER[0] else 0
                st.skipped_bytes += n - i - keep
                i = n - keep
                break
            st.skipped_bytes += j - i
            i = j
            if n - i < 3:
                break  # LEN not here yet
            length = buf[i + 2]
            if length < MIN_PAYLOAD:
                st.bad_length += 1
                i += 1
                continue
            end = i + 3 + length + 1
            if end > n:
                break  # wait for the rest
            cs = 0
            for b in buf[i + 2:end]:
                cs ^= b
            if cs:
                st.bad_checksum += 1
                i += 1
                continue
            payload = bytes(buf[i + 3:end - 1])
            if self.check_structure and not tiles(payload):
                st.malformed += 1
                i += 1
                continue
            after = bytes(buf[end:end + 2])
            if after != HEADER and self._crossing(buf, i, end, n):
                # A header inside this packet runs past its end and no header follows it: this
                # is likely a truncated packet completed by the next one's bytes.
                if after == HEADER[:len(after)]:
                    break  # the next bytes decide: wait for them
                st.overlapped += 1
                i += 1
                continue
            st.packets += 1
            out.append(payload)
            i = end
        del buf[:i]
        if len(buf) > self._max_buffer:  # cannot happen with LEN <= 255, kept as a guard
            st.skipped_bytes += len(buf)
            buf.clear()
        return out

    @staticmethod
    def _crossing(buf: bytearray, start: int, end: int, n: int) -> bool:
        """Is there a plausible header inside (start, end) whose packet would run past ``end``?"""
        j = buf.find(HEADER, start + 1, end)
        while j >= 0:
            if j + 2 >= n:
                return True
            length = buf[j + 2]
            if length >= MIN_PAYLOAD and j + 3 + length + 1 > end:
                return True
            j = buf.find(HEADER, j + 1, end)
        return False
