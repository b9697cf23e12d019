"""Wire format of every message the fleet exchanges: msgpack maps with a schema version.

Every message is a msgpack map with the common header

    schema schema version (int, ``SCHEMA_VERSION``)
    kind   message kind (str: "state", "cmd", "pose", "fix", "status", "event", "beacon")
    id     sender's robot id (int, must equal the id in the key expression)
    epoch  sender's boot stamp (int, ns since the Unix epoch at process start): a restarted sender
           starts a new epoch, so its sequence numbers may start again from 0
    seq    sequence number within the epoch (int >= 0, strictly increasing)
    t      sender's wall-clock time of sending (float, s since the Unix epoch)

and the fields of its kind (all floats finite, units m, rad, s, m^2). ``decode`` validates every
field and raises ``WireError`` (with a short reason naming the field) for anything else: wrong
version, unknown kind, missing or extra fields, wrong types, NaN or infinity, negative radius,
oversized payloads. Replays are rejected by ``SequenceFilter``, which needs per-sender memory.
The layout is documented in docs/protocol.md.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any, ClassVar, Literal, overload

import msgpack

from .keys import parse as _parse_key  # at import: every receiver calls decode_sample per sample

SCHEMA_VERSION = 1
#: Largest payload accepted (bytes): a state message with 64 neighbour ids is about 600 bytes.
MAX_MESSAGE_BYTES = 4096
#: Largest number of neighbour ids in a state message.
MAX_NEIGHBOURS = 256
#: Robot ids are small non-negative integers (key expressions hold them in decimal).
MAX_ID = 2**31 - 1
#: The largest speed (m/s) and acceleration (m/s^2) bound a state may carry (``State``).
MAX_SPEED_BOUND = 10.0
MAX_ACCEL_BOUND = 100.0


class WireError(ValueError):
    """A message that does not decode or validate; ``reason`` is a short stable tag for counting."""

    def __init__(self, reason: str, detail: str = "", decoded: Message | None = None) -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason
        #: For the clock reasons (``CLOCK_REASONS``): the message, which decoded and validated
        #: in every other respect; None otherwise.
        self.decoded = decoded


@dataclass(frozen=True, slots=True)
class Header:
    """Fields common to every message (see the module docstring)."""

    id: int
    epoch: int
    seq: int
    t: float


@dataclass(frozen=True, slots=True)
class State:
    """Gossip of agent ``id`` to its peers, once per control step.

    point: generator point P = base + l (cos th, sin th) (m); radius: uncertainty radius r_i (m);
    weight: w_i (m^2); delta: w_i - f(K_hat_i) of eq. 30 (m^2); neighbours: ids bounding i's last
    cell (for the symmetric N_i of eq. 31). Diagnostics, used by recorders and not by the
    algorithm: target (the centroid C_i, m), k_hat (estimated gain per axis, 1/s), area (m^2),
    mass (under the density), cost (i's term of eq. 7). The sender's speed commitment
    (``swarm.safety.SpeedCommitment``): from the send time on, its P moves at no more than
    speed_bound + accel_bound (t - t_send) (m/s, m/s^2, each finite, >= 0 and at most
    ``MAX_SPEED_BOUND`` / ``MAX_ACCEL_BOUND``; those maxima, the defaults, promise nothing
    below the top speed).
    """

    KIND: ClassVar[str] = "state"
    header: Header
    point: tuple[float, float]
    radius: float
    weight: float
    delta: float
    neighbours: tuple[int, ...]
    target: tuple[float, float]
    k_hat: tuple[float, float]
    area: float
    mass: float
    cost: float
    speed_bound: float = MAX_SPEED_BOUND
    accel_bound: float = MAX_ACCEL_BOUND


@dataclass(frozen=True, slots=True)
class Cmd:
    """Agent ``id`` to its drive layer: linear v (m/s) and angular omega (rad/s) velocity."""

    KIND: ClassVar[str] = "cmd"
    header: Header
    v: float
    omega: float


@dataclass(frozen=True, slots=True)
class Pose:
    """Drive layer of robot ``id`` to its agent: measured base pose (x, y m, theta rad), the
    twist executed since the last pose (v m/s, omega rad/s), the uncertainty radius r_i (m),
    the measurement's time on the drive's clock (s; scenario time in simulation), and the
    sequence number of the command that twist was executed under, so that the agent pairs its
    estimator sample with the right command (-1: the drive does not know; -2: no command, the
    drive held the robot, e.g. its watchdog fired)."""

    KIND: ClassVar[str] = "pose"
    header: Header
    x: float
    y: float
    theta: float
    v: float
    omega: float
    radius: float
    stamp: float
    cmd_seq: int = -1


@dataclass(frozen=True, slots=True)
class Fix:
    """External position fix for robot ``id`` (a motion-capture or marker reading): resets the
    drive's odometry to (x, y m, theta rad) with uncertainty radius (m)."""

    KIND: ClassVar[str] = "fix"
    header: Header
    x: float
    y: float
    theta: float
    radius: float


@dataclass(frozen=True, slots=True)
class Status:
    """Diagnostics of a process (agent or drive) of robot ``id``: role ("agent", "drive",
    "world") and named counters and figures (str -> int or finite float)."""

    KIND: ClassVar[str] = "status"
    header: Header
    role: str
    values: dict[str, float | int]


@dataclass(frozen=True, slots=True)
class Event:
    """Something the drive layer of robot ``id`` saw: kind (e.g. "bumper", "cliff",
    "wheel_drop", "watchdog", "serial_error") and a short detail string."""

    KIND: ClassVar[str] = "event"
    header: Header
    event: str
    detail: str


@dataclass(frozen=True, slots=True)
class Beacon:
    """Agent ``id``'s slow fleet-wide beacon (about 1 Hz, local gossip): its generator point P
    (m), uncertainty radius r_i (m) and weight w_i (m^2). Every agent hears every beacon: they
    give the fleet-wide bounds of the locality certificate and a bound on where every robot
    can be (docs/fleet.md, "Local gossip")."""

    KIND: ClassVar[str] = "beacon"
    header: Header
    point: tuple[float, float]
    radius: float
    weight: float


Message = State | Cmd | Pose | Fix | Status | Event | Beacon
#: Message class by kind (the header's ``kind``).
MESSAGE_CLASSES: dict[str, type[Message]] = {c.KIND: c for c in (State, Cmd, Pose, Fix, Status,
                                                                   Event, Beacon)}
_HEADER_KEYS = ("schema", "kind", "id", "epoch", "seq", "t")
_BODY_KEYS = {c.KIND: tuple(f.name for f in fields(c) if f.name != "header") for c in MESSAGE_CLASSES.values()}


def encode(msg: Message) -> bytes:
    """The msgpack bytes of ``msg`` (validated first: the same checks as ``decode``)."""
    data = to_dict(msg)
    _validate(data)
    return msgpack.packb(data, use_bin_type=True)


def to_dict(msg: Message) -> dict[str, Any]:
    """The plain map that ``encode`` packs."""
    h = msg.header
    data: dict[str, Any] = {"schema": SCHEMA_VERSION, "kind": msg.KIND, "id": h.id, "epoch": h.epoch,
                            "seq": h.seq, "t": h.t}
    for name in _BODY_KEYS[msg.KIND]:
        value = getattr(msg, name)
        data[name] = list(value) if isinstance(value, tuple) else value
    return data


Payload = bytes | bytearray | memoryview


# The kind a key promises fixes the class decode and decode_sample return.
@overload
def decode(payload: Payload, kind: Literal["state"], sender: int | None = None) -> State: ...
@overload
def decode(payload: Payload, kind: Literal["cmd"], sender: int | None = None) -> Cmd: ...
@overload
def decode(payload: Payload, kind: Literal["pose"], sender: int | None = None) -> Pose: ...
@overload
def decode(payload: Payload, kind: Literal["fix"], sender: int | None = None) -> Fix: ...
@overload
def decode(payload: Payload, kind: Literal["status"], sender: int | None = None) -> Status: ...
@overload
def decode(payload: Payload, kind: Literal["event"], sender: int | None = None) -> Event: ...
@overload
def decode(payload: Payload, kind: Literal["beacon"], sender: int | None = None) -> Beacon: ...
@overload
def decode(payload: Payload, kind: str | None = None, sender: int | None = None) -> Message: ...
def decode(payload: Payload, kind: str | None = None, sender: int | None = None) -> Message:
    """Parse and validate one message.

    ``kind``: the kind the key expression promises (None: any); ``sender``: the robot id in the
    key expression (None: not checked). Raises ``WireError`` with a stable ``reason``.
    """
    if _memo is not None and kind in MEMO_KINDS and type(payload) is bytes:
        return _memo(payload, kind, sender)
    return _decode(payload, kind, sender)


#: The kinds whose decoded messages ``enable_decode_memo`` shares (immutable ones, that many
#: receivers of one process decode alike).
MEMO_KINDS = ("state", "beacon")
_memo: Callable[[bytes, str, int | None], Message] | None = None


def enable_decode_memo(size: int = 8192) -> None:
    """Decode each distinct state or beacon payload once per process, for the ``size`` newest:
    the agents of one host (``swarm.host``) each screen the same samples, and a message is a
    frozen value. A payload that does not decode is not remembered (each receiver counts its
    rejection)."""
    import functools

    global _memo
    _memo = functools.lru_cache(maxsize=size)(_decode)


def _decode(payload: Payload, kind: str | None, sender: int | None) -> Message:
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise WireError("type", f"payload must be bytes, got {type(payload).__name__}")
    if len(payload) > MAX_MESSAGE_BYTES:
        raise WireError("size", f"{len(payload)} bytes > {MAX_MESSAGE_BYTES}")
    try:
        data = msgpack.unpackb(bytes(payload), raw=False, strict_map_key=True, use_list=True,
                               max_array_len=MAX_NEIGHBOURS, max_map_len=64, max_str_len=256,
                               max_bin_len=0, max_ext_len=0)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise WireError("msgpack", type(exc).__name__) from None
    if not isinstance(data, dict):
        raise WireError("structure", "not a map")
    msg = _validate(data)
    if kind is not None and msg.KIND != kind:
        raise WireError("kind", f"{msg.KIND!r} on a {kind!r} key")
    if sender is not None and msg.header.id != sender:
        raise WireError("id_mismatch", f"id {msg.header.id} on robot {sender}'s key")
    return msg


def _validate(data: dict[str, Any]) -> Message:
    """The message of map ``data``, or WireError. (Hot: every receiver runs it on every
    sample, so the checks are specialised per kind and per field type.)"""
    v = data.get("schema")
    if type(v) is not int or v != SCHEMA_VERSION:
        raise WireError("version", f"schema version {v!r}, expected {SCHEMA_VERSION}")
    kind = data.get("kind")
    spec = _SPECS.get(kind) if type(kind) is str else None
    if spec is None:
        raise WireError("kind", f"unknown kind {kind!r}")
    cls, expected, checks = spec
    if data.keys() != expected:
        keys = set(data)
        missing, extra = sorted(expected - keys), sorted(map(str, keys - expected))
        raise WireError("fields", f"{kind}: missing {missing}, unexpected {extra}")
    header = Header(_int(data["id"], "id", 0, MAX_ID), _int(data["epoch"], "epoch", 0, _I63),
                    _int(data["seq"], "seq", 0, _I63), _float(data["t"], "t"))
    return cls(header, *[check(data[name], name) for name, check in checks])


_I63 = 2**63 - 1


def _int(value, name: str, lo: int, hi: int) -> int:
    if type(value) is not int:
        raise WireError("type", f"{name}: expected an integer, got {type(value).__name__}")
    if not lo <= value <= hi:
        raise WireError("range", f"{name}: {value} outside [{lo}, {hi}]")
    return value


def _float(value, name: str) -> float:
    t = type(value)
    if t is float:
        if value - value == 0.0:  # false for NaN and infinities
            return value
        raise WireError("nonfinite", f"{name}: {value}")
    if t is int:
        return _float(float(value), name)
    raise WireError("type", f"{name}: expected a number, got {t.__name__}")


def _nonneg(value, name: str) -> float:
    value = _float(value, name)
    if value < 0:
        raise WireError("range", f"{name}: {value} < 0")
    return value


def _pair(value, name: str) -> tuple[float, float]:
    if type(value) not in (list, tuple) or len(value) != 2:
        raise WireError("type", f"{name}: expected two numbers")
    return (_float(value[0], name), _float(value[1], name))


def _ids(value, name: str) -> tuple[int, ...]:
    if type(value) not in (list, tuple) or len(value) > MAX_NEIGHBOURS:
        raise WireError("type", f"{name}: expected a list of at most {MAX_NEIGHBOURS} ids")
    for x in value:
        if type(x) is not int or not 0 <= x <= MAX_ID:
            _int(x, name, 0, MAX_ID)  # raises with the reason
    return tuple(value)


def _bounded(hi: float) -> Callable[[Any, str], float]:
    """The check of a commitment bound: a finite number in [0, hi], else reason ``commitment``
    (NaN, infinite, negative or huge: a receiver would otherwise believe a robot pinned)."""
    def check(value, name: str) -> float:
        t = type(value)
        if t is int:
            value = float(value)
        elif t is not float:
            raise WireError("commitment", f"{name}: expected a number, got {t.__name__}")
        if not 0.0 <= value <= hi:  # false for NaN too
            raise WireError("commitment", f"{name}: {value} outside [0, {hi}]")
        return value
    return check


def _cmd_seq(value, name: str) -> int:
    return _int(value, name, -2, _I63)


def _text(value, name: str) -> str:
    if not isinstance(value, str) or len(value) > 200:
        raise WireError("type", f"{name}: expected a string of at most 200 characters")
    return value


def _counters(value, name: str) -> dict[str, float | int]:
    if not isinstance(value, dict) or len(value) > 48:
        raise WireError("type", f"{name}: expected a map of at most 48 counters")
    out: dict[str, float | int] = {}
    for k, x in value.items():
        if not isinstance(k, str) or len(k) > 64:
            raise WireError("type", f"{name}: counter names must be short strings")
        out[k] = x if type(x) is int else _float(x, f"{name}.{k}")
    return out


#: (kind, field) -> the check that validates and converts the field's value (WireError if bad).
_CHECKS: dict[tuple[str, str], Callable[[Any, str], Any]] = {
    ("state", "point"): _pair, ("state", "radius"): _nonneg, ("state", "weight"): _float,
    ("state", "delta"): _float, ("state", "neighbours"): _ids, ("state", "target"): _pair,
    ("state", "k_hat"): _pair, ("state", "area"): _nonneg, ("state", "mass"): _nonneg,
    ("state", "cost"): _float, ("state", "speed_bound"): _bounded(MAX_SPEED_BOUND),
    ("state", "accel_bound"): _bounded(MAX_ACCEL_BOUND),
    ("cmd", "v"): _float, ("cmd", "omega"): _float,
    ("pose", "x"): _float, ("pose", "y"): _float, ("pose", "theta"): _float,
    ("pose", "v"): _float, ("pose", "omega"): _float, ("pose", "radius"): _nonneg,
    ("pose", "stamp"): _float, ("pose", "cmd_seq"): _cmd_seq,
    ("fix", "x"): _float, ("fix", "y"): _float, ("fix", "theta"): _float,
    ("fix", "radius"): _nonneg,
    ("status", "role"): _text, ("status", "values"): _counters,
    ("event", "event"): _text, ("event", "detail"): _text,
    ("beacon", "point"): _pair, ("beacon", "radius"): _nonneg, ("beacon", "weight"): _float,
}
#: kind -> (class, the exact key set, ((field, check), ...) in field order).
_SPECS: dict[str, tuple[Callable[..., Message], frozenset[str],
                        tuple[tuple[str, Callable[[Any, str], Any]], ...]]]
_SPECS = {kind: (cls, frozenset(_HEADER_KEYS) | frozenset(_BODY_KEYS[kind]),
                 tuple((name, _CHECKS[(kind, name)]) for name in _BODY_KEYS[kind]))
          for kind, cls in MESSAGE_CLASSES.items()}


#: How far in the future (s) a sender's boot epoch may be before it is rejected: a far-future
#: epoch would make every later genuine message look like a replay.
EPOCH_FUTURE_S = 300.0
#: How far (s) a sender's send time ``t`` may be from the receiver's clock, either way. The
#: same window as the boot epoch's: a sender whose clock is off by more is rejected either way,
#: and a ``t`` of -1.7e308 (finite, so it decodes) must not reach the latency statistics.
CLOCK_SKEW_S = EPOCH_FUTURE_S


#: The rejections of a message that is valid but for its sender's clock (``WireError.decoded``
#: holds it): a robot whose clock is off still drives, and receivers keep it as an obstacle.
CLOCK_REASONS = frozenset({"epoch_future", "time_skew"})


def epoch_plausible(header: Header, wall_now_s: float) -> bool:
    """False for a boot epoch later than the receiver's clock plus ``EPOCH_FUTURE_S``."""
    return header.epoch <= (wall_now_s + EPOCH_FUTURE_S) * 1e9


def time_plausible(header: Header, wall_now_s: float) -> bool:
    """False for a send time more than ``CLOCK_SKEW_S`` from the receiver's clock (s)."""
    return abs(header.t - wall_now_s) <= CLOCK_SKEW_S


@overload
def decode_sample(key: str, payload, fleet: str, topic: Literal["state"], wall_now_s: float,
                  robots=None) -> State: ...
@overload
def decode_sample(key: str, payload, fleet: str, topic: Literal["cmd"], wall_now_s: float,
                  robots=None) -> Cmd: ...
@overload
def decode_sample(key: str, payload, fleet: str, topic: Literal["pose"], wall_now_s: float,
                  robots=None) -> Pose: ...
@overload
def decode_sample(key: str, payload, fleet: str, topic: Literal["fix"], wall_now_s: float,
                  robots=None) -> Fix: ...
@overload
def decode_sample(key: str, payload, fleet: str, topic: Literal["status"], wall_now_s: float,
                  robots=None) -> Status: ...
@overload
def decode_sample(key: str, payload, fleet: str, topic: Literal["event"], wall_now_s: float,
                  robots=None) -> Event: ...
@overload
def decode_sample(key: str, payload, fleet: str, topic: Literal["beacon"], wall_now_s: float,
                  robots=None) -> Beacon: ...
@overload
def decode_sample(key: str, payload, fleet: str, topic: str, wall_now_s: float,
                  robots=None) -> Message: ...
def decode_sample(key: str, payload, fleet: str, topic: str, wall_now_s: float,
                  robots=None) -> Message:
    """The validated message of a sample received on ``key``.

    The key must be topic ``topic`` of a robot of ``fleet`` (one of ``robots``, the fleet's
    roster, when given), the payload must decode to that kind with the key's robot id, and its
    boot epoch and send time must be plausible at ``wall_now_s`` (s since the Unix epoch).
    Raises WireError with reason ``bad_key``, ``unknown_id`` (a robot not in ``robots``),
    ``epoch_future``, ``time_skew`` (both with the message in ``WireError.decoded``) or a
    decoding reason. Every receiver (agent, world,
    recorder, viewer) screens samples with it.
    """
    parsed = _parse_key(key)
    if parsed is None or parsed[0] != fleet or parsed[2] != topic:
        raise WireError("bad_key", str(key)[:80])
    if robots is not None and parsed[1] not in robots:
        raise WireError("unknown_id", f"robot {parsed[1]} is not in the fleet's roster")
    msg = decode(payload, topic, parsed[1])
    if not epoch_plausible(msg.header, wall_now_s):
        raise WireError("epoch_future", f"robot {msg.header.id}", msg)
    if not time_plausible(msg.header, wall_now_s):
        raise WireError("time_skew", f"robot {msg.header.id}: t {msg.header.t!r} at "
                                     f"{wall_now_s!r}", msg)
    return msg


def decode_world_status(key: str, payload, fleet: str, wall_now_s: float) -> Status:
    """The validated status of the simulated world received on ``key``: the key must be
    ``keys.world_status(fleet)``, the payload a Status of header id ``keys.WORLD_ID`` and role
    "world", with a plausible epoch and send time at ``wall_now_s`` (s since the Unix epoch).
    Raises WireError: ``bad_key``, ``role``, ``epoch_future``, ``time_skew`` or a decoding
    reason."""
    from .keys import WORLD_ID, world_status

    if key != world_status(fleet):
        raise WireError("bad_key", str(key)[:80])
    msg = decode(payload, "status", WORLD_ID)
    if msg.role != "world":
        raise WireError("role", f"world status with role {msg.role!r}")
    if not epoch_plausible(msg.header, wall_now_s):
        raise WireError("epoch_future", "world", msg)
    if not time_plausible(msg.header, wall_now_s):
        raise WireError("time_skew", f"world: t {msg.header.t!r} at {wall_now_s!r}", msg)
    return msg


class SequenceFilter:
    """Rejects replays and reordered duplicates per sender: a message is new when its
    (epoch, seq) is greater than the last accepted one of the same sender and kind.

    With ``stale_s``, a sender's memory also expires after ``stale_s`` s without an accepted
    message: otherwise an impostor that sent one message with a newer epoch would lock the
    genuine sender out for good (its messages would all look like replays).
    """

    def __init__(self, stale_s: float | None = None) -> None:
        self.stale_s = stale_s
        self._last: dict[tuple[str, int], tuple[int, int, float]] = {}

    def accept(self, msg: Message, now: float = 0.0) -> bool:
        """True (and remembered) when ``msg`` is newer than everything accepted from its sender
        (or when that memory expired); ``now``: receiver time (s), used with ``stale_s``."""
        key = (msg.KIND, msg.header.id)
        mark = (msg.header.epoch, msg.header.seq)
        last = self._last.get(key)
        if last is not None and mark <= last[:2]:
            if self.stale_s is None or now - last[2] <= self.stale_s:
                return False
        self._last[key] = (mark[0], mark[1], now)
        return True

    def forget(self, kind: str, sender: int) -> None:
        """Drop the memory of a sender (for instance after its liveliness token went)."""
        self._last.pop((kind, sender), None)


class Sequencer:
    """Headers for one sender: a fixed epoch (ns at creation) and increasing sequence numbers."""

    def __init__(self, robot_id: int, epoch_ns: int, clock) -> None:
        self.id = int(robot_id)
        self.epoch = int(epoch_ns)
        self._clock = clock
        self._seq = 0

    def next(self) -> Header:
        """The header of the next message (clock(): wall time in s)."""
        h = Header(self.id, self.epoch, self._seq, float(self._clock()))
        self._seq += 1
        return h
