"""Fault specifications for the emulator: ``name[:key=value...]`` items, comma separated.

Names (what happens):
  bad_checksum   the packet's checksum byte is corrupted
  truncate       only the first bytes of the packet are sent
  aa55           ``AA 55 03`` (a plausible header) appears inside the payload
  unknown_id     a sub-payload with an unknown id (and random length) is inserted
  garbage        random bytes (with ``AA 55``) between packets
  stall          no packet for ``dur`` s (default 0.3)
  loss           the device disappears for ``dur`` s (default 1.0), then comes back
  bumper / cliff / wheel_drop   the sensor is active for ``dur`` s (default 0.5), ``bits`` (default 2/2/3)
  wrap           start with encoders, timestamp and gyro just short of their wraparound
Keys: ``at`` (s after start, first occurrence), ``every`` (s, repeat period), ``dur`` (s), ``bits``.
Without ``at``/``every`` a packet fault hits once a second (every 50th packet), an event fault
happens once at 2 s.
Example: ``bad_checksum:every=1,truncate:every=1.3,stall:at=5,loss:at=8:dur=1.5,bumper:at=3``.
"""

from __future__ import annotations

from dataclasses import dataclass

PACKET_FAULTS = ("bad_checksum", "truncate", "aa55", "unknown_id", "garbage")
EVENT_FAULTS = ("stall", "loss", "bumper", "cliff", "wheel_drop")
START_FAULTS = ("wrap",)
ALL_FAULTS = PACKET_FAULTS + EVENT_FAULTS + START_FAULTS
DEFAULT_DUR = {"stall": 0.3, "loss": 1.0, "bumper": 0.5, "cliff": 0.5, "wheel_drop": 0.5}
DEFAULT_BITS = {"bumper": 2, "cliff": 2, "wheel_drop": 3}


@dataclass
class FaultSpec:
    """One scheduled fault: first at ``at`` s, then every ``every`` s (None = once)."""

    name: str
    at: float = 2.0
    every: float | None = None
    dur: float = 0.0
    bits: int = 0


def parse_faults(text: str) -> list[FaultSpec]:
    """Parse a fault list (see the module docstring); ValueError with the bad item named."""
    out: list[FaultSpec] = []
    for item in filter(None, (p.strip() for p in text.split(","))):
        name, *kvs = item.split(":")
        name = name.strip().replace("-", "_")
        if name not in ALL_FAULTS:
            raise ValueError(f"unknown fault {name!r} (known: {', '.join(ALL_FAULTS)})")
        spec = FaultSpec(name, dur=DEFAULT_DUR.get(name, 0.0), bits=DEFAULT_BITS.get(name, 0))
        if name in PACKET_FAULTS:
            spec.at, spec.every = 1.0, 1.0
        given = set()
        for kv in kvs:
            key, sep, value = kv.partition("=")
            key = key.strip()
            if not sep or key not in ("at", "every", "dur", "bits"):
                raise ValueError(f"fault {item!r}: expected at=S, every=S, dur=S or bits=N")
            try:
                num = float(value)
            except ValueError:
                raise ValueError(f"fault {item!r}: {key} must be a number") from None
            if num < 0 or (key == "every" and num <= 0):
                raise ValueError(f"fault {item!r}: {key} must be positive")
            given.add(key)
            if key == "bits":
                spec.bits = int(num)
            else:
                setattr(spec, key, num)
        if name in PACKET_FAULTS and "every" in given and "at" not in given \
                and spec.every is not None:
            spec.at = spec.every
        out.append(spec)
    return out
