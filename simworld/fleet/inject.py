"""``simworld inject``: a hostile peer, as a separate process, for fault experiments.

Modes (all publish on robot ``robot``'s keys of fleet F, or on random robots' keys with
``robot = None``):

- ``flood``: at least ``rate`` messages per second, a mix of random bytes, truncated and bit-
  flipped copies of valid messages, messages with a wrong schema version, unknown fields, wrong
  types, and valid-looking states on keys of robots that do not exist. Goes to state and cmd keys.
- ``nan``: states that are valid except for NaN or infinite fields (point, weight, radius...).
- ``spoof``: well-formed states on robot d's key that claim to be another robot (id mismatch),
  states that claim to be d itself from a foreign epoch (impersonation; robot d's agent counts
  them as ``duplicate_id``, its peers cannot tell them from d's), and states of robots that do
  not exist (phantoms). Only authentication stops the last two: on robots, deploy's mTLS and
  access-control policy (docs/deploy.md) keep a foreign process off another robot's keys.

Every message is built by ``hostile_messages`` (pure, seeded); the process only paces and puts
them. The receivers must reject them (counted) and keep their loops running.
"""

from __future__ import annotations

import math
import signal
import threading
import time
from collections.abc import Iterator
from typing import TYPE_CHECKING

import msgpack
import numpy as np

from swarm import keys, wire
from swarm.transport import Bus, ZenohSettings

if TYPE_CHECKING:
    import zenoh

INJECTOR_MODES = ("flood", "nan", "spoof")


def _state(robot: int, epoch: int, seq: int, point=(1.0, 1.0)) -> wire.State:
    p = (float(point[0]), float(point[1]))
    return wire.State(wire.Header(int(robot), epoch, seq, time.time()), p, 0.1, 0.0, -1.0, (),
                      p, (1.0, 1.0), 1.0, 1.0, 0.0)


def hostile_messages(mode: str, fleet: str, robots: list[int], target: int | None,
                     seed: int) -> Iterator[tuple[str, bytes]]:
    """Endless (key, payload) pairs of ``mode`` (see the module docstring)."""
    if mode not in INJECTOR_MODES:
        raise ValueError(f"mode: {mode!r} is not one of {', '.join(INJECTOR_MODES)}")
    rng = np.random.default_rng(seed)
    # A boot epoch of now: newer than the genuine senders', so the replay filter alone cannot
    # tell the impostor from a restarted robot (a far-future epoch is rejected outright).
    epoch = time.time_ns()
    seq = 0
    ghosts = [max(robots) + 1 + k for k in range(50)]

    def pick() -> int:
        return target if target is not None else int(rng.choice(robots))

    while True:
        seq += 1
        d = pick()
        if mode == "nan":
            base = wire.to_dict(_state(d, epoch, seq))
            field = ["point", "weight", "radius", "delta", "target", "t"][seq % 6]
            bad = [float("nan"), float("inf"), -float("inf")][seq % 3]
            base[field] = [bad, 0.0] if field in ("point", "target") else bad
            yield keys.topic(fleet, d, "state"), msgpack.packb(base)
        elif mode == "spoof":
            if seq % 3 == 2:  # a robot that does not exist, on its own key
                g = ghosts[seq % len(ghosts)]
                yield keys.topic(fleet, g, "state"), wire.encode(_state(g, epoch, seq))
                continue
            if seq % 3:
                others = [r for r in robots if r != d] or [d + 1]
                msg = _state(int(rng.choice(others)), epoch, seq, rng.uniform(0, 1, 2))
            else:
                msg = _state(d, epoch, seq, rng.uniform(0, 1, 2))
            yield keys.topic(fleet, d, "state"), wire.encode(msg)
        else:
            kind = seq % 8
            topic = "cmd" if seq % 5 == 0 else "state"
            key = keys.topic(fleet, d, topic)
            # Malformed variants only: a valid command would be a spoof (mode "spoof").
            valid = wire.encode(_state(d, epoch, seq)) if topic == "state" else \
                wire.encode(wire.Cmd(wire.Header(d, epoch, seq, time.time()), 5.0, 9.0))
            if kind == 6:  # (valid states of robots that do not exist belong to "spoof")
                kind = 0
            if kind == 0:
                payload = rng.bytes(int(rng.integers(0, 300)))
            elif kind == 1:
                payload = valid[: int(rng.integers(0, len(valid)))]
            elif kind == 2:
                b = bytearray(valid)
                for _ in range(3):
                    b[int(rng.integers(0, len(b)))] ^= 1 << int(rng.integers(0, 8))
                payload = bytes(b)
                try:  # a flip that still decodes would be a valid message: keep only garbage
                    wire.decode(payload)
                    payload = payload[:-1]
                except wire.WireError:
                    pass
            elif kind == 3:
                payload = msgpack.packb(wire.to_dict(_state(d, epoch, seq)) | {"schema": 99})
            elif kind == 4:
                payload = msgpack.packb(wire.to_dict(_state(d, epoch, seq)) | {"evil": 1})
            elif kind == 5:
                payload = msgpack.packb(wire.to_dict(_state(d, epoch, seq)) | {"radius": "big"})
            else:
                payload = b"\x00" * (wire.MAX_MESSAGE_BYTES + 1)
            yield key, payload


def run_injector(fleet: str, robots: list[int], target: int | None, mode: str, rate: float,
                 duration_s: float, settings: ZenohSettings, seed: int = 0) -> dict:
    """Publish ``mode`` messages at ``rate`` per second for ``duration_s`` s (or until
    SIGTERM); returns what was sent."""
    if not (rate > 0 and math.isfinite(rate)):
        raise ValueError(f"rate: must be > 0, got {rate!r}")
    stop = threading.Event()
    old = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    bus = Bus.open(settings)
    sent = 0
    pubs: dict[str, zenoh.Publisher] = {}
    try:
        # Built ahead (the flood's rate is then bounded by zenoh's put, not by msgpack).
        gen = hostile_messages(mode, fleet, robots, target, seed)
        pool = [next(gen) for _ in range(min(4096, max(64, int(rate * duration_s))))]
        t0 = time.monotonic()
        batch = max(1, int(rate / 200))  # pace in 5 ms batches
        while not stop.is_set() and time.monotonic() - t0 < duration_s:
            for _ in range(batch):
                key, payload = pool[sent % len(pool)]
                pub = pubs.get(key)
                if pub is None:
                    pub = pubs[key] = bus.session.declare_publisher(key)
                pub.put(payload)
                sent += 1
            ahead = sent / rate - (time.monotonic() - t0)
            if ahead > 0:
                stop.wait(ahead)
        elapsed = time.monotonic() - t0
    finally:
        bus.close()
        for s, h in old.items():
            signal.signal(s, h)
    return {"mode": mode, "sent": sent, "elapsed_s": elapsed, "rate": sent / max(elapsed, 1e-9)}
