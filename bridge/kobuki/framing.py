"""Kobuki packet framing: ``AA 55 LEN PAYLOAD CS``.

LEN is the number of payload bytes (3..255); CS is the XOR of LEN and every payload byte, so the
XOR of all bytes from LEN to CS inclusive is 0 for a valid packet. The payload is a run of
sub-payloads ``[id][len][data...]`` (``len`` counts the data bytes only).
"""

from __future__ import annotations

from collections.abc import Iterator

HEADER = b"\xaa\x55"
MIN_PAYLOAD = 3
MAX_PAYLOAD = 255


def checksum(data: bytes | bytearray | memoryview) -> int:
    """XOR of every byte of ``data`` (use LEN + payload to get the CS byte)."""
    cs = 0
    for b in data:
        cs ^= b
    return cs


def frame(payload: bytes) -> bytes:
    """A whole packet around ``payload`` (MIN_PAYLOAD..MAX_PAYLOAD bytes)."""
    n = len(payload)
    if not MIN_PAYLOAD <= n <= MAX_PAYLOAD:
        raise ValueError(f"payload of {n} bytes: a Kobuki packet carries {MIN_PAYLOAD}..{MAX_PAYLOAD}")
    body = bytes([n]) + payload
    return HEADER + body + bytes([checksum(body)])


def sub_payload(sub_id: int, data: bytes) -> bytes:
    """One sub-payload ``[id][len][data]``."""
    if not 0 <= sub_id <= 255 or len(data) > 253:
        raise ValueError(f"sub-payload id {sub_id} with {len(data)} data bytes is out of range")
    return bytes([sub_id, len(data)]) + data


def split_sub_payloads(payload: bytes) -> Iterator[tuple[int, bytes]]:
    """Yield ``(id, data)`` for each sub-payload; raises ValueError on a truncated one.

    Ids are not interpreted here: callers skip the ones they do not know, using the length.
    """
    i, n = 0, len(payload)
    while i < n:
        if n - i < 2:
            raise ValueError(f"{n - i} stray byte(s) at the end of the payload")
        sub_id, length = payload[i], payload[i + 1]
        end = i + 2 + length
        if end > n:
            raise ValueError(f"sub-payload id {sub_id} claims {length} bytes, {n - i - 2} left")
        yield sub_id, payload[i + 2:end]
        i = end


def tiles(payload: bytes) -> bool:
    """True when the sub-payload lengths tile the payload exactly (a structural sanity check)."""
    i, n = 0, len(payload)
    while i < n:
        if n - i < 2:
            return False
        i += 2 + payload[i + 1]
    return i == n
