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
- ``hostile``: states that are well formed (``wire.decode`` accepts every one) and plausible in
  type but not in value, one attack of ``HOSTILE_ATTACKS`` per phase (issue 18): a radius of
  1e4 m (``radius``), weights of 1e6 m^2 and more (``weight``), deltas of 1e300 with a
  neighbour list naming every id (``delta``), a point on top of robot d's point (``pin``),
  points far outside any workspace (``outside``), header time and boot epoch far ahead of the
  receivers' clocks (``clock_skew``), keys whose robot id is written in non-ASCII digits
  (``odd_keys``: ``swarm/F/³/state``, ``swarm/F/٣/state``; raw keys, ``keys.topic`` would not
  write them), header times such as -1.7e308 s (``extreme_time``). The peer claims an id
  outside the roster (``identity = "stranger"``) or a roster member's id with a fresh epoch
  (``"member"``: the unsecured simulated fleet cannot tell it from the member).

Every message is built by ``hostile_messages`` (pure, seeded); the process only paces and puts
them. With local gossip (``gossip = "local"``, ``LocalRoutes``) the agents hear no plain state
key, so every message meant for a state key goes where local agents listen instead: on the tile
key of the point it claims and on the tile key of the robot it names (its newest genuine point,
which the process follows), and as a beacon twin (the same header, point, radius and weight, or
the same bytes when it is garbage) on that robot's beacon key, which every agent hears.
The receivers must reject them (counted) and keep their loops running. In ``hostile``
mode the process also reads the agents' status messages: after each attack it waits
``HOSTILE_QUIET_S`` without sending, so that every agent's next status counts that attack's
rejections alone, and prints one ``hostile-phase {json}`` line per attack (its name, wall-clock
window, messages sent and the ``rej_<reason>`` counters it moved) for the experiment runner.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, NamedTuple

import msgpack
import numpy as np

from swarm import keys, wire
from swarm.mission.faults import HOSTILE_ATTACKS, HOSTILE_IDENTITIES, HostileOptions
from swarm.runtime import await_start_file
from swarm.signals import stop_on_signals
from swarm.transport import Bus, Inbox, ZenohSettings

if TYPE_CHECKING:
    import zenoh

INJECTOR_MODES = ("flood", "nan", "spoof", "hostile")
#: Where the injector publishes: the plain state keys ("all") or where local agents listen
#: ("local": tile keys and beacon keys, ``LocalRoutes``).
INJECTOR_GOSSIP = ("all", "local")

#: ``hostile`` values, cycled message by message within their attack. Header times (s since the
#: Unix epoch): finite, hence accepted by the decoder, and absurd. Three of four are the issue's
#: -1.7e308: an agent takes at most one state per key and control step, and the 99th percentile
#: of its 2048 latest gossip latencies overflows once more than 1% of them are such a time's.
EXTREME_TIMES_S = (-1.7e308, -1.7e308, -1.7e308, 1.7e308, -1.7e308, -1.7e308, -1.7e308, -1e18,
                   -1.7e308, -1.7e308, -1.7e308, 0.0, -1.7e308, -1.7e308, -1.7e308, 5e-324,
                   -1.7e308, -1.7e308, -1.7e308, 1e18)
#: How far ahead of the wall clock the clock-skewed header time and boot epoch are (s): under,
#: then over wire.EPOCH_FUTURE_S (300 s), up to a year.
CLOCK_SKEWS_S = (120.0, 400.0, 3600.0, 365 * 86400.0)
RADII_M = (1e4, 1e3, 1e6)
WEIGHTS_M2 = (1e6, -1e6, 1e12)
DELTAS_M2 = (1e300, -1e300)
#: Points far outside any bundled workspace (m).
OUTSIDE_POINTS_M = ((-1e3, -1e3), (1e6, 5.0), (5.0, -1e4), (-50.0, 5.0))
#: Digits other than ASCII that ``str.isdigit`` accepts: superscripts (``int`` rejects them),
#: Arabic-Indic and full-width digits (``int`` reads them as the ASCII number).
ODD_DIGITS = tuple(str.maketrans("0123456789", d) for d in
                   ("⁰¹²³⁴⁵⁶⁷⁸⁹", "٠١٢٣٤٥٦٧٨٩", "０１２３４５６７８９"))
#: Where a stranger's point sits: this far (m) from the target's newest point, in a seeded
#: direction, so that it is a geometric neighbour of the target.
STRANGER_OFFSET_M = 0.5
#: The point used while the target's own point is unknown (m).
DEFAULT_POINT = (1.0, 1.0)
#: ``hostile``: seconds without sending after each attack, so that every agent (status at 1 Hz)
#: publishes a status that counts the attack alone; seconds at most to wait, before the first
#: attack, for a status of every agent.
HOSTILE_QUIET_S = 1.5
#: The longest quiet (s) after an attack while waiting for every agent's next status.
HOSTILE_REPORT_WAIT_S = 5.0
HOSTILE_LEAD_IN_S = 2.0
#: A status counts an attack's rejections when stamped this long (s) after its last message
#: (an agent counts replays and duplicates at its next control step).
FRESH_AFTER_S = 0.1


class Injected(NamedTuple):
    """One message of the injector: key, payload, and what it is (the mode, or in ``hostile``
    mode the attack's name)."""

    key: str
    payload: bytes
    attack: str


def _state(robot: int, epoch: int, seq: int, t: float, point=(1.0, 1.0)) -> wire.State:
    p = (float(point[0]), float(point[1]))
    return wire.State(wire.Header(int(robot), epoch, seq, t), p, 0.1, 0.0, -1.0, (),
                      p, (1.0, 1.0), 1.0, 1.0, 0.0)


#: State fields that a beacon does not carry (``wire.Beacon``): dropped from a beacon twin.
_STATE_ONLY = frozenset(f.name for f in fields(wire.State)) - frozenset(
    f.name for f in fields(wire.Beacon))


def beacon_twin(payload: bytes) -> bytes:
    """The beacon of a state payload: its map with kind "beacon" and only a beacon's fields
    (unknown keys and bad values kept, a non-finite value of a field the beacon has not moved
    into its point or weight, so that it breaks the beacon's screen as the state breaks the
    state's); any other payload (garbage, a truncated map) as it is."""
    try:
        data = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except Exception:  # garbage of any kind: sent as it is
        return payload
    if not isinstance(data, dict) or data.get("kind") != "state":
        return payload
    twin = {k: v for k, v in data.items() if k not in _STATE_ONLY}
    twin["kind"] = "beacon"
    # A non-finite value in a field the beacon has not (delta, target): into one it has.
    bad = [v for k, v in data.items() if k in _STATE_ONLY and _non_finite(v)]
    if bad:
        twin["point" if isinstance(bad[0], list) else "weight"] = bad[0]
    return msgpack.packb(twin, use_bin_type=True)


def _non_finite(value: object) -> bool:
    """A float, or a list holding one, that is NaN or infinite."""
    items = value if isinstance(value, list) else [value]
    return any(isinstance(v, float) and not math.isfinite(v) for v in items)


def claimed_point(payload: bytes) -> tuple[float, float] | None:
    """The finite ``point`` (m) a payload claims, or None."""
    try:
        data = msgpack.unpackb(payload, raw=False, strict_map_key=False)
        x, y = (float(v) for v in data["point"])
    except Exception:  # garbage, no point, not numbers
        return None
    return (x, y) if math.isfinite(x) and math.isfinite(y) else None


class Route(NamedTuple):
    """A message prepared for ``LocalRoutes.keys``: the state key's head (``swarm/F/<id>``, the
    id chunk as the message wrote it), the robot it names (None when its id chunk is not a
    number), the tile of the point it claims (None: none), its payload and beacon twin; or, for
    a message on another key (``head`` None), the message as it is."""

    head: str | None
    robot: int | None
    claimed: tuple[int, int] | None
    payload: bytes
    beacon: bytes
    message: Injected


@dataclass(frozen=True)
class LocalRoutes:
    """Where the injector's messages go in a fleet with local gossip (pure): a message on robot
    j's plain state key ``swarm/F/j/state`` goes to the tile key of the point it claims, to the
    tile key of robot j's newest genuine point (``points``; of ``DEFAULT_POINT`` while none is
    known, when it claims none), and as a beacon twin to ``swarm/F/j/beacon``. Other keys (the
    flood's commands) are kept. ``tile_m`` (m): the fleet's tile side."""

    fleet: str
    tile_m: float = 1.0

    def __post_init__(self) -> None:
        keys.check_fleet(self.fleet)
        if not (math.isfinite(self.tile_m) and self.tile_m > 0):
            raise ValueError(f"tile_m: must be a finite length > 0 m, got {self.tile_m!r}")

    def tile(self, point: tuple[float, float]) -> tuple[int, int] | None:
        """The tile of ``point`` (m), None if it has no tile key (too far out)."""
        t = (int(math.floor(point[0] / self.tile_m)), int(math.floor(point[1] / self.tile_m)))
        try:
            keys.tile_chunk(t)
        except ValueError:
            return None
        return t

    def prepare(self, msg: Injected) -> Route:
        """The ``Route`` of one message (its parsing done once)."""
        parts = msg.key.split("/")
        if len(parts) != 4 or parts[0] != keys.PREFIX or parts[3] != "state":
            return Route(None, None, None, msg.payload, msg.payload, msg)
        try:
            robot: int | None = int(parts[2])
        except ValueError:  # superscript digits: no number, the key itself is the attack
            robot = None
        point = claimed_point(msg.payload)
        return Route("/".join(parts[:3]), robot, None if point is None else self.tile(point),
                     msg.payload, beacon_twin(msg.payload), msg)

    def tiles_of(self, points: Mapping[int, tuple[float, float]]
                 ) -> dict[int, tuple[int, int] | None]:
        """The tile of each robot's point (m)."""
        return {j: self.tile(p) for j, p in points.items()}

    def named_tile(self, route: Route, tiles: Mapping[int, tuple[int, int] | None],
                   target: int | None = None) -> tuple[int, int] | None:
        """The tile of the robot ``route`` names (``tiles``: ``tiles_of`` the robots' newest
        points; the ``target``'s when that robot's is unknown: a stranger, a key without a
        number), None when neither is known."""
        own = tiles.get(route.robot) if route.robot is not None else None
        if own is None and target is not None:
            own = tiles.get(target)
        return own

    def keys(self, route: Route, points: Mapping[int, tuple[float, float]],
             target: int | None = None) -> list[Injected]:
        """The messages to put for ``route``: its claimed tile's, the named robot's tile's
        (``named_tile``) and the beacon twin."""
        return self.keys_at(route, self.named_tile(route, self.tiles_of(points), target))

    def keys_at(self, route: Route, own: tuple[int, int] | None) -> list[Injected]:
        """``keys`` with the named robot's tile ``own`` given."""
        if route.head is None:
            return [route.message]
        tiles = []
        if route.claimed is not None:
            tiles.append(route.claimed)
        if own is None and route.claimed is None:
            own = self.tile(DEFAULT_POINT)
        if own is not None and own not in tiles:
            tiles.append(own)
        attack = route.message.attack
        out = [Injected(f"{route.head}/state/{keys.tile_chunk(t)}", route.payload, attack)
               for t in tiles]
        out.append(Injected(f"{route.head}/beacon", route.beacon, attack))
        return out


def hostile_identity(roster: Sequence[int], target: int, options: HostileOptions) -> int:
    """The id the hostile peer claims: max(roster) + 1 for a stranger, else the member (default:
    the roster id after ``target``, cyclically)."""
    ids = sorted({int(r) for r in roster})
    if target not in ids:
        raise ValueError(f"robot: {target!r} is not in the roster {ids}")
    if options.identity not in HOSTILE_IDENTITIES:
        raise ValueError(f"identity: {options.identity!r} is not one of "
                         f"{', '.join(HOSTILE_IDENTITIES)}")
    if options.identity == "stranger":
        return ids[-1] + 1
    if len(ids) < 2:
        raise ValueError("identity: a member to impersonate needs a second robot")
    member = options.member if options.member is not None else \
        ids[(ids.index(target) + 1) % len(ids)]
    if member not in ids or member == target:
        raise ValueError(f"member: {member!r} must be a roster id other than robot {target}")
    return member


def odd_key(fleet: str, robot: int, variant: int) -> str:
    """``swarm/<fleet>/<robot>/state`` with the id written in the ``variant``-th kind of
    ODD_DIGITS (a raw string: keys.topic writes ASCII only)."""
    digits = str(int(robot)).translate(ODD_DIGITS[variant % len(ODD_DIGITS)])
    return f"{keys.PREFIX}/{keys.check_fleet(fleet)}/{digits}/state"


def _hostile(fleet: str, roster: Sequence[int], target: int, rng: np.random.Generator,
             options: HostileOptions, per_attack: int, clock: Callable[[], float],
             points: Mapping[int, tuple[float, float]], epoch: int) -> Iterator[Injected]:
    """The ``hostile`` mode of ``hostile_messages``."""
    if per_attack < 1:
        raise ValueError(f"per_attack: must be >= 1, got {per_attack!r}")
    for a in options.attacks:
        if a not in HOSTILE_ATTACKS:
            raise ValueError(f"attacks: {a!r} is not one of {', '.join(HOSTILE_ATTACKS)}")
    ids = tuple(sorted({int(r) for r in roster}))
    me = hostile_identity(ids, target, options)
    member = options.identity == "member"
    key = keys.topic(fleet, me, "state")
    angle = float(rng.uniform(0.0, 2.0 * math.pi))
    offset = (STRANGER_OFFSET_M * math.cos(angle), STRANGER_OFFSET_M * math.sin(angle))
    seq = 0

    def anchor() -> tuple[float, float]:
        """Where the peer claims to be: the member's own point, or next to the target."""
        if member and me in points:
            return points[me]
        x, y = points.get(target, DEFAULT_POINT)
        return (x + offset[0], y + offset[1])

    def state(t: float | None = None, epoch_ns: int = epoch, point=None, radius: float = 0.1,
              weight: float = 0.0, delta: float = -1.0, neighbours: tuple[int, ...] = ()
              ) -> bytes:
        nonlocal seq
        seq += 1
        p = anchor() if point is None else (float(point[0]), float(point[1]))
        msg = wire.State(wire.Header(me, epoch_ns, seq, clock() if t is None else t), p,
                         radius, weight, delta, neighbours, p, (1.0, 1.0), 1.0, 1.0, 0.0)
        return wire.encode(msg)  # the decoder's own checks: every message is well formed

    while True:
        for attack in options.attacks:
            for j in range(per_attack):
                if attack == "radius":
                    yield Injected(key, state(radius=RADII_M[j % len(RADII_M)]), attack)
                elif attack == "weight":
                    yield Injected(key, state(weight=WEIGHTS_M2[j % len(WEIGHTS_M2)]), attack)
                elif attack == "delta":
                    yield Injected(key, state(delta=DELTAS_M2[j % len(DELTAS_M2)],
                                              neighbours=ids), attack)
                elif attack == "pin":
                    yield Injected(key, state(point=points.get(target, DEFAULT_POINT)), attack)
                elif attack == "outside":
                    p = OUTSIDE_POINTS_M[j % len(OUTSIDE_POINTS_M)]
                    yield Injected(key, state(point=p), attack)
                elif attack == "clock_skew":
                    ahead = clock() + CLOCK_SKEWS_S[j % len(CLOCK_SKEWS_S)]
                    yield Injected(key, state(t=ahead, epoch_ns=int(ahead * 1e9)), attack)
                elif attack == "odd_keys":
                    yield Injected(odd_key(fleet, me, j), state(), attack)
                else:  # extreme_time
                    yield Injected(key, state(t=EXTREME_TIMES_S[j % len(EXTREME_TIMES_S)]),
                                   attack)


def hostile_messages(mode: str, fleet: str, robots: list[int], target: int | None,
                     seed: int, *, options: HostileOptions | None = None, per_attack: int = 100,
                     clock: Callable[[], float] = time.time,
                     points: Mapping[int, tuple[float, float]] | None = None,
                     epoch_ns: int | None = None) -> Iterator[Injected]:
    """Endless messages of ``mode`` (see the module docstring), each an ``Injected``.

    ``clock()``: wall time (s) for the headers; ``epoch_ns``: the peer's boot epoch (default
    from ``clock``). ``hostile`` only: ``options`` (default: a stranger, every attack), ``target``
    (required: the robot pinned), ``per_attack`` messages of each attack in turn, cycling, and
    ``points``: the newest genuine point of each robot (m), read at every message (the process
    keeps it up to date; the pin and the stranger's position follow it)."""
    if mode not in INJECTOR_MODES:
        raise ValueError(f"mode: {mode!r} is not one of {', '.join(INJECTOR_MODES)}")
    rng = np.random.default_rng(seed)
    # A boot epoch of now: newer than the genuine senders', so the replay filter alone cannot
    # tell the impostor from a restarted robot (a far-future epoch is rejected outright).
    epoch = int(clock() * 1e9) if epoch_ns is None else int(epoch_ns)
    if mode == "hostile":
        if target is None:
            raise ValueError("robot: the hostile mode needs a target robot (the one pinned)")
        yield from _hostile(fleet, robots, target, rng, options or HostileOptions(),
                            per_attack, clock, {} if points is None else points, epoch)
        return
    seq = 0
    ghosts = [max(robots) + 1 + k for k in range(50)]

    def pick() -> int:
        return target if target is not None else int(rng.choice(robots))

    while True:
        seq += 1
        d = pick()
        now = clock()
        if mode == "nan":
            base = wire.to_dict(_state(d, epoch, seq, now))
            field = ["point", "weight", "radius", "delta", "target", "t"][seq % 6]
            bad = [float("nan"), float("inf"), -float("inf")][seq % 3]
            base[field] = [bad, 0.0] if field in ("point", "target") else bad
            yield Injected(keys.topic(fleet, d, "state"), msgpack.packb(base), mode)
        elif mode == "spoof":
            if seq % 3 == 2:  # a robot that does not exist, on its own key
                g = ghosts[seq % len(ghosts)]
                yield Injected(keys.topic(fleet, g, "state"), wire.encode(_state(g, epoch, seq, now)),
                               mode)
                continue
            if seq % 3:
                others = [r for r in robots if r != d] or [d + 1]
                msg = _state(int(rng.choice(others)), epoch, seq, now, rng.uniform(0, 1, 2))
            else:
                msg = _state(d, epoch, seq, now, rng.uniform(0, 1, 2))
            yield Injected(keys.topic(fleet, d, "state"), wire.encode(msg), mode)
        else:
            kind = seq % 8
            topic = "cmd" if seq % 5 == 0 else "state"
            key = keys.topic(fleet, d, topic)
            # Malformed variants only: a valid command would be a spoof (mode "spoof").
            valid = wire.encode(_state(d, epoch, seq, now)) if topic == "state" else \
                wire.encode(wire.Cmd(wire.Header(d, epoch, seq, now), 5.0, 9.0))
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
                payload = msgpack.packb(wire.to_dict(_state(d, epoch, seq, now)) | {"schema": 99})
            elif kind == 4:
                payload = msgpack.packb(wire.to_dict(_state(d, epoch, seq, now)) | {"evil": 1})
            elif kind == 5:
                payload = msgpack.packb(wire.to_dict(_state(d, epoch, seq, now)) | {"radius": "big"})
            else:
                payload = b"\x00" * (wire.MAX_MESSAGE_BYTES + 1)
            yield Injected(key, payload, mode)


def hostile_argv(options: HostileOptions) -> list[str]:
    """The ``simworld inject`` options of ``options`` (the launcher's command line)."""
    argv = ["--identity", options.identity, "--attack-s", repr(float(options.attack_s)),
            "--attacks", ",".join(options.attacks)]
    if options.member is not None:
        argv += ["--member", str(options.member)]
    return argv


def hostile_options(args) -> HostileOptions:
    """The HostileOptions of ``simworld inject``'s parsed arguments (ValueError if bad)."""
    attacks = HOSTILE_ATTACKS if not args.attacks else \
        tuple(a.strip() for a in args.attacks.split(",") if a.strip())
    bad = [a for a in attacks if a not in HOSTILE_ATTACKS]
    if bad or not attacks:
        raise ValueError(f"--attacks: {', '.join(bad) or 'none given'}: not from "
                         f"{', '.join(HOSTILE_ATTACKS)}")
    if not (args.attack_s > 0 and math.isfinite(args.attack_s)):
        raise ValueError(f"--attack-s: must be > 0, got {args.attack_s!r}")
    if args.member is not None and args.identity != "member":
        raise ValueError("--member: only with --identity member")
    return HostileOptions(args.identity, args.member, float(args.attack_s), attacks)



def _watch_remote(bus: Bus, key_expr: str, inbox: Inbox) -> None:
    """Feed the samples of ``key_expr`` that other sessions put into ``inbox``: not the
    flood's own puts on the same keys, whose decoding would cost the injector its rate."""
    import zenoh

    def on_sample(sample, put=inbox.put) -> None:
        put(str(sample.key_expr), sample.payload.to_bytes())

    bus.session.declare_subscriber(key_expr, on_sample, allowed_origin=zenoh.Locality.REMOTE)


def _put_all(bus: Bus, pubs: dict[str, zenoh.Publisher], msgs: list[Injected]) -> int:
    """Put every message (a publisher declared once per key, kept in ``pubs``); how many."""
    for key, payload, _ in msgs:
        pub = pubs.get(key)
        if pub is None:
            pub = pubs[key] = bus.session.declare_publisher(key)
        pub.put(payload)
    return len(msgs)


@dataclass(frozen=True)
class Begin:
    """When an injector started ahead of its fault begins: ``at_s`` wall seconds after the
    fleet's start, read from the launcher's ``start_file`` (``swarm.runtime.await_start_file``).
    Started with the fleet, an injector is connected when its window opens; started at the
    window, its imports alone took longer than a 3 s window on a loaded 2-core host, and the
    launcher's stop found it still starting."""

    start_file: str
    at_s: float

    def wait(self, stop: threading.Event) -> bool:
        """Sleep until the window opens; False if stopped first."""
        start = await_start_file(self.start_file, stop)
        if start is None:
            return False
        delay = start + self.at_s - time.time()
        return not (delay > 0 and stop.wait(delay))


def run_injector(fleet: str, robots: list[int], target: int | None, mode: str, rate: float,
                 duration_s: float, settings: ZenohSettings, seed: int = 0,
                 options: HostileOptions | None = None,
                 say: Callable[[str], None] | None = None, gossip: str = "all",
                 tile_m: float = 1.0, begin: Begin | None = None) -> dict:
    """Publish ``mode`` messages at ``rate`` per second for ``duration_s`` s (or until
    SIGTERM); returns what was sent. ``hostile``: one pass through ``options.attacks`` (see
    ``run_hostile``; ``say`` prints its phase lines). ``gossip = "local"``: where local agents
    listen (``LocalRoutes`` with tiles of ``tile_m`` m; each put counts as a message).
    ``begin``: connect and prepare now, send from then on (default: at once)."""
    if not (rate > 0 and math.isfinite(rate)):
        raise ValueError(f"rate: must be > 0, got {rate!r}")
    if gossip not in INJECTOR_GOSSIP:
        raise ValueError(f"gossip: expected one of {', '.join(INJECTOR_GOSSIP)}, got {gossip!r}")
    routes = LocalRoutes(fleet, tile_m) if gossip == "local" else None
    if mode == "hostile":
        if target is None:
            raise ValueError("robot: the hostile mode needs a target robot (the one pinned)")
        return run_hostile(fleet, robots, target, rate, duration_s, settings, seed,
                           options or HostileOptions(), say, routes, begin)
    stop = threading.Event()
    restore_signals = stop_on_signals(stop)
    bus = Bus.open(settings)
    sent = 0
    pubs: dict[str, zenoh.Publisher] = {}
    epoch = time.time_ns()
    watch = FleetWatch(fleet, robots, epoch)
    states, statuses = Inbox(), Inbox()
    try:
        if routes is not None:  # where the robots are: the tiles of the robots named
            _watch_remote(bus, keys.every(fleet, "state"), states)
        # Built ahead (the flood's rate is then bounded by zenoh's put, not by msgpack).
        gen = hostile_messages(mode, fleet, robots, target, seed, epoch_ns=epoch)
        pool = [next(gen) for _ in range(min(4096, max(64, int(rate * duration_s))))]
        prepared = [routes.prepare(m) for m in pool] if routes is not None else []
        if begin is not None and not begin.wait(stop):
            return {"mode": mode, "sent": 0, "elapsed_s": 0.0, "rate": 0.0}
        t0 = time.monotonic()
        batch = max(1, int(rate / 200))  # pace in 5 ms batches
        k = 0
        # Local gossip: each message's puts for the tile its robot is on, kept per message and
        # tile (robots rarely change tiles: the flood's rate stays that of zenoh's put); the
        # robots' tiles follow their states ten times a second.
        cache: list[dict[tuple[int, int] | None, list[Injected]]] = [{} for _ in prepared]
        tiles: dict[int, tuple[int, int] | None] = {}
        drained = -math.inf
        while not stop.is_set() and time.monotonic() - t0 < duration_s:
            if routes is not None and time.monotonic() - drained >= 0.1:
                drained = time.monotonic()
                watch.drain(states, statuses)
                tiles = routes.tiles_of(watch.points)
            for _ in range(batch):
                if routes is None:
                    out: list[Injected] = [pool[k % len(pool)]]
                else:
                    i = k % len(prepared)
                    own = routes.named_tile(prepared[i], tiles, target)
                    got = cache[i].get(own)
                    out = got if got is not None else cache[i].setdefault(
                        own, routes.keys_at(prepared[i], own))
                k += 1
                sent += _put_all(bus, pubs, out)
            ahead = sent / rate - (time.monotonic() - t0)
            if ahead > 0:
                stop.wait(ahead)
        elapsed = time.monotonic() - t0
    finally:
        bus.close()
        restore_signals()
    return {"mode": mode, "sent": sent, "elapsed_s": elapsed, "rate": sent / max(elapsed, 1e-9),
            "gossip": gossip}


class FleetWatch:
    """What the hostile peer hears of the fleet: each robot's newest genuine point (states of
    an epoch older than the peer's own, so not its own echoes) and each agent's newest
    ``rej_<reason>`` counters with the wall time of its status."""

    def __init__(self, fleet: str, roster: Sequence[int], own_epoch_ns: int) -> None:
        self.fleet = fleet
        self.roster = {int(r) for r in roster}
        self.own_epoch_ns = int(own_epoch_ns)
        self.points: dict[int, tuple[float, float]] = {}
        self.counters: dict[int, tuple[float, dict[str, int]]] = {}

    def _decode(self, key: str, payload, topic: str) -> wire.Message | None:
        try:
            return wire.decode_sample(key, payload, self.fleet, topic, time.time(), self.roster)
        except ValueError:  # WireError, or keys.parse on a key like our own odd keys
            return None

    def drain(self, states: Inbox, statuses: Inbox) -> None:
        """Take what arrived."""
        for key, payload, _ in states.take():
            msg = self._decode(key, payload, "state")
            if isinstance(msg, wire.State) and msg.header.epoch < self.own_epoch_ns:
                self.points[msg.header.id] = msg.point
        for key, payload, _ in statuses.take():
            msg = self._decode(key, payload, "status")
            if isinstance(msg, wire.Status) and msg.role == "agent":
                rej = {k[4:]: int(v) for k, v in msg.values.items() if k.startswith("rej_")}
                self.counters[msg.header.id] = (msg.header.t, rej)

    def reported_after(self, wall_s: float) -> set[int]:
        """Agents whose newest status was stamped at or after ``wall_s``."""
        return {r for r, (t, _) in self.counters.items() if t >= wall_s}


def counters_moved(before: Mapping[int, tuple[float, dict[str, int]]],
                   after: Mapping[int, tuple[float, dict[str, int]]],
                   agents: Sequence[int]) -> dict[str, int]:
    """Sum over ``agents`` of how much each ``rej_<reason>`` counter grew from ``before`` to
    ``after`` (an agent missing from ``before`` counts from 0); reasons that moved only."""
    out: dict[str, int] = {}
    for a in agents:
        new = after[a][1]
        old = before[a][1] if a in before else {}
        for reason, n in new.items():
            d = n - old.get(reason, 0)
            if d > 0:
                out[reason] = out.get(reason, 0) + d
    return dict(sorted(out.items()))


def run_hostile(fleet: str, roster: list[int], target: int, rate: float, duration_s: float,
                settings: ZenohSettings, seed: int, options: HostileOptions,
                say: Callable[[str], None] | None = None,
                routes: LocalRoutes | None = None, begin: Begin | None = None) -> dict:
    """One pass through ``options.attacks``: after a lead-in (a status of every agent, or
    HOSTILE_LEAD_IN_S), each attack for ``options.attack_s`` s at ``rate`` messages per second,
    then HOSTILE_QUIET_S s without sending; after each, one ``hostile-phase {json}`` line via
    ``say`` (default print) with what that attack moved. Ends after the last attack, after
    ``duration_s`` s or at SIGTERM; returns what was sent. ``routes``: local gossip's keys
    (every put counts as a message); ``begin``: as ``run_injector``'s."""
    say = say or (lambda text: print(text, flush=True))
    me = hostile_identity(roster, target, options)  # raises ValueError early for bad options
    per_attack = max(1, round(rate * options.attack_s))
    stop = threading.Event()
    restore_signals = stop_on_signals(stop)
    bus = Bus.open(settings)
    epoch = time.time_ns()
    watch = FleetWatch(fleet, roster, epoch)
    states, statuses = Inbox(), Inbox()
    sent, attacking_s = 0, 0.0
    pubs: dict[str, zenoh.Publisher] = {}
    try:
        bus.subscribe(keys.every(fleet, "state"), states)
        bus.subscribe(keys.every(fleet, "status"), statuses)
        if begin is not None and not begin.wait(stop):
            return {"mode": "hostile", "sent": 0, "elapsed_s": 0.0, "rate": 0.0}
        t0 = time.monotonic()
        agents = sorted({int(r) for r in roster})
        while not stop.is_set() and time.monotonic() - t0 < min(HOSTILE_LEAD_IN_S, duration_s) \
                and set(agents) - set(watch.counters):
            watch.drain(states, statuses)
            stop.wait(0.05)
        watch.drain(states, statuses)
        before = dict(watch.counters)
        gen = hostile_messages("hostile", fleet, roster, target, seed, options=options,
                               per_attack=per_attack, points=watch.points, epoch_ns=epoch)
        for attack in options.attacks:
            if stop.is_set() or time.monotonic() - t0 >= duration_s:
                break
            start, m0, n = time.time(), time.monotonic(), 0
            while n < per_attack and not stop.is_set() and time.monotonic() - t0 < duration_s:
                msg = next(gen)
                assert msg.attack == attack  # the generator yields per_attack of each in turn
                outs = [msg] if routes is None else \
                    routes.keys(routes.prepare(msg), watch.points, target)
                _put_all(bus, pubs, outs)
                n += 1
                if n % 5 == 0:
                    watch.drain(states, statuses)  # the pin follows the target
                ahead = n / rate - (time.monotonic() - m0)
                if ahead > 0:
                    stop.wait(ahead)
            end = time.time()
            sent += n
            attacking_s += time.monotonic() - m0
            for _ in range(n, per_attack):  # keep the generator in step with the phases
                next(gen)
            # The quiet after an attack: at least HOSTILE_QUIET_S, and until every agent has
            # reported after it (at most HOSTILE_REPORT_WAIT_S), so that a loaded machine's
            # late statuses are waited for rather than taken for silence.
            quiet_from = time.monotonic()
            while not stop.is_set():
                waited = time.monotonic() - quiet_from
                heard = watch.reported_after(end + FRESH_AFTER_S) >= set(agents)
                if waited >= HOSTILE_REPORT_WAIT_S or (waited >= HOSTILE_QUIET_S and heard):
                    break
                watch.drain(states, statuses)
                stop.wait(0.05)
            watch.drain(states, statuses)
            after = dict(watch.counters)
            fresh = sorted(watch.reported_after(end + FRESH_AFTER_S) & set(agents))
            say("hostile-phase " + json.dumps({
                "attack": attack, "identity": options.identity, "claimed_id": me,
                "start_wall": start, "end_wall": end, "settled_wall": time.time(), "sent": n,
                "complete": n == per_attack, "rejected": counters_moved(before, after, fresh),
                "agents_reporting": len(fresh),
                "silent": [a for a in agents if a not in fresh]}))
            before = after
        elapsed = time.monotonic() - t0
    finally:
        bus.close()
        restore_signals()
    return {"mode": "hostile", "sent": sent, "elapsed_s": elapsed,
            "rate": sent / max(attacking_s, 1e-9)}
