"""Wire format: every kind round-trips; every kind of bad input is rejected with its reason;
keys, send times, rosters and the plausibility bounds on what a well-formed state says."""

import dataclasses
import math
import time

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm import keys, wire
from swarm.wire import WireError

H = wire.Header(id=3, epoch=1_700_000_000_000_000_000, seq=7, t=1765700000.25)
SAMPLES = [
    wire.State(H, (1.0, 2.0), 0.1, 0.5, -0.9, (1, 2, 4), (1.5, 2.5), (0.5, 0.5), 3.0, 3.1, 0.2),
    wire.Cmd(H, 0.3, -0.7),
    wire.Pose(H, 1.0, 2.0, 0.5, 0.2, 0.1, 0.12, 12.5, 40),
    wire.Fix(H, 1.0, 2.0, 0.5, 0.02),
    wire.Status(H, "agent", {"steps": 10, "latency_ms": 1.5}),
    wire.Event(H, "bumper", "left"),
]


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: m.KIND)
def test_round_trip(msg):
    data = wire.encode(msg)
    assert len(data) < wire.MAX_MESSAGE_BYTES
    assert wire.decode(data, msg.KIND, 3) == msg


def _raw(msg, **changes):
    d = wire.to_dict(msg)
    d.update(changes)
    return msgpack.packb(d, use_bin_type=True)


def _without(msg, key):
    d = wire.to_dict(msg)
    del d[key]
    return msgpack.packb(d, use_bin_type=True)


STATE = SAMPLES[0]
POSE = SAMPLES[2]


@pytest.mark.parametrize("payload, reason", [
    (b"\xc1", "msgpack"),
    (b"", "msgpack"),
    (msgpack.packb([1, 2, 3]), "structure"),
    (b"\x00" * (wire.MAX_MESSAGE_BYTES + 1), "size"),
    (_raw(STATE, schema=2), "version"),
    (_raw(STATE, schema="1"), "version"),
    (_raw(STATE, kind="teleport"), "kind"),
    (_without(STATE, "weight"), "fields"),
    (_raw(STATE, extra=1), "fields"),
    (_raw(STATE, weight="0.5"), "type"),
    (_raw(STATE, weight=True), "type"),
    (_raw(STATE, weight=float("nan")), "nonfinite"),
    (_raw(STATE, point=[float("inf"), 0.0]), "nonfinite"),
    (_raw(STATE, point=[1.0]), "type"),
    (_raw(STATE, radius=-0.1), "range"),
    (_raw(STATE, id=-1), "range"),
    (_raw(STATE, seq=1.5), "type"),
    (_raw(STATE, neighbours=[1, "2"]), "type"),
    (_raw(STATE, neighbours=list(range(300))), "msgpack"),
    (_raw(POSE, radius=-1.0), "range"),
    (_raw(POSE, cmd_seq=-3), "range"),
    (_raw(POSE, cmd_seq=1.0), "type"),
    (_raw(SAMPLES[4], values={"x": float("nan")}), "nonfinite"),
    (_raw(SAMPLES[4], values=[1]), "type"),
])
def test_bad_messages_are_rejected_with_their_reason(payload, reason):
    with pytest.raises(WireError) as exc:
        wire.decode(payload)
    assert exc.value.reason == reason


def test_kind_and_sender_must_match_the_key():
    data = wire.encode(STATE)
    with pytest.raises(WireError) as exc:
        wire.decode(data, "cmd", 3)
    assert exc.value.reason == "kind"
    with pytest.raises(WireError) as exc:
        wire.decode(data, "state", 4)
    assert exc.value.reason == "id_mismatch"


def test_encode_refuses_invalid_messages():
    with pytest.raises(WireError):
        wire.encode(wire.Cmd(H, math.nan, 0.0))


def test_non_bytes_payload_is_a_type_error():
    with pytest.raises(WireError) as exc:
        wire.decode("not bytes")
    assert exc.value.reason == "type"


def test_sequence_filter_rejects_replays_and_accepts_a_new_epoch():
    f = wire.SequenceFilter()
    m = lambda epoch, seq: wire.Cmd(wire.Header(3, epoch, seq, 0.0), 0.0, 0.0)  # noqa: E731
    assert f.accept(m(10, 0)) and f.accept(m(10, 1))
    assert not f.accept(m(10, 1))  # duplicate
    assert not f.accept(m(10, 0))  # replay / reordered
    assert f.accept(m(11, 0))  # restarted sender: new epoch, seq from 0
    assert not f.accept(m(10, 99))  # old epoch after the restart
    f.forget("cmd", 3)
    assert f.accept(m(10, 5))


def test_sequencer_numbers_increase():
    s = wire.Sequencer(5, 42, lambda: 1.0)
    a, b = s.next(), s.next()
    assert (a.id, a.epoch, a.seq, b.seq) == (5, 42, 0, 1)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600))
def test_random_bytes_never_crash_the_decoder(data):
    try:
        wire.decode(data)
    except WireError:
        pass


_values = st.one_of(st.none(), st.booleans(), st.integers(), st.floats(), st.text(max_size=8),
                    st.lists(st.floats(), max_size=3), st.binary(max_size=4))


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(SAMPLES), st.dictionaries(st.sampled_from(
    ["schema", "kind", "id", "epoch", "seq", "t", "point", "radius", "weight", "v", "omega",
     "values", "neighbours", "x", "stamp", "event"]), _values, max_size=4))
def test_near_valid_messages_never_crash_the_decoder(msg, changes):
    d = wire.to_dict(msg)
    d.update(changes)
    try:
        payload = msgpack.packb(d, use_bin_type=True)
    except (OverflowError, TypeError, ValueError):
        return  # not representable in msgpack: cannot be on the wire
    try:
        out = wire.decode(payload)
    except WireError:
        return
    # Accepted: every float field is finite.
    for name in out.__slots__:
        value = getattr(out, name)
        if isinstance(value, float):
            assert math.isfinite(value)


# -- semantic cases: keys, clocks, rosters, plausibility ------------------------------------

@pytest.mark.parametrize("key", [
    "swarm/lab/³/state",  # str.isdigit() is true, int() refuses it
    "swarm/lab/٣/state",  # Arabic-Indic three: int() would read 3
    "swarm/lab/３/state",  # fullwidth three
    "swarm/lab/03/state", "swarm/lab/-3/state", "swarm/lab/+3/state", "swarm/lab/ 3/state",
    "swarm/lab/3 /state", "swarm/lab\n/3/state", "swarm/lab/3\n/state", "swarm/lab/3/state\n",
    "swarm/lab/12345678901/state", "swarm/läb/3/state", "",
])
def test_keys_take_ascii_decimal_ids_only(key):
    assert keys.parse(key) is None


def test_keys_parse_plain_ids():
    assert keys.parse("swarm/lab/3/state") == ("lab", 3, "state")
    assert keys.parse("swarm/lab/0/alive/agent") == ("lab", 0, "alive/agent")
    with pytest.raises(ValueError):
        keys.check_fleet("lab\n")


@settings(max_examples=500, deadline=None)
@given(st.lists(st.text(max_size=12), min_size=1, max_size=6))
def test_keys_parse_never_raises(parts):
    out = keys.parse("/".join(["swarm", *parts]))
    if out is not None:
        fleet, robot, topic = out
        assert str(robot) == parts[1] and fleet == parts[0]


def _sample(msg):
    return keys.topic("lab", msg.header.id, msg.KIND), wire.encode(msg)


def _with_time(t):
    """STATE (robot 3) sent at ``t`` (s)."""
    return dataclasses.replace(STATE, header=wire.Header(3, 1, 0, t))


@pytest.mark.parametrize("skew, ok", [(0.0, True), (wire.CLOCK_SKEW_S - 1e-3, True),
                                      (-wire.CLOCK_SKEW_S + 1e-3, True),
                                      (wire.CLOCK_SKEW_S + 1e-3, False),
                                      (-wire.CLOCK_SKEW_S - 1e-3, False)])
def test_send_time_must_be_within_the_skew_window(skew, ok):
    now = 1_765_700_000.0
    key, data = _sample(_with_time(now + skew))
    if ok:
        assert wire.decode_sample(key, data, "lab", "state", now).header.t == now + skew
    else:
        with pytest.raises(WireError) as exc:
            wire.decode_sample(key, data, "lab", "state", now)
        assert exc.value.reason == "time_skew"


@pytest.mark.parametrize("t", [-1.7e308, 1.7e308, -1e300, 0.0, 5e-324])
def test_extreme_send_times_are_time_skew(t):
    key, data = _sample(_with_time(t))
    with pytest.raises(WireError) as exc:
        wire.decode_sample(key, data, "lab", "state", 1_765_700_000.0)
    assert exc.value.reason == "time_skew"


def test_a_robot_outside_the_roster_is_unknown_id_and_a_bad_key_stays_bad_key():
    now = time.time()
    key, data = _sample(_with_time(now))
    with pytest.raises(WireError) as exc:
        wire.decode_sample(key, data, "lab", "state", now, robots={1, 2})
    assert exc.value.reason == "unknown_id"
    with pytest.raises(WireError) as exc:
        wire.decode_sample("swarm/lab/٣/state", data, "lab", "state", now, robots={3})
    assert exc.value.reason == "bad_key"
    assert wire.decode_sample(key, data, "lab", "state", now, robots={3}).header.id == 3


_finite = st.floats(allow_nan=False, allow_infinity=False)


@settings(max_examples=400, deadline=None)
@given(point=st.tuples(_finite, _finite), radius=st.floats(0, 1e308), weight=_finite,
       delta=_finite, k_hat=st.tuples(_finite, _finite), t_off=_finite,
       neighbours=st.lists(st.integers(0, wire.MAX_ID), max_size=40),
       rid=st.integers(0, 40), area=st.floats(0, 1e308), cost=_finite)
def test_hostile_but_well_formed_states_never_crash_the_screen(point, radius, weight, delta,
                                                               k_hat, t_off, neighbours, rid,
                                                               area, cost):
    """What every receiver runs on a state (decode_sample, then the plausibility bounds) only
    ever accepts or names a reason, and what it accepts is within the bounds."""
    from swarm.agent import Agent
    from swarm.mission.build import agent_params_of, workspace_of
    from swarm.mission.scenario import load_scenario
    from swarm.plausibility import PeerBounds, state_rejection

    global _BOUNDS
    if _BOUNDS is None:
        sc = load_scenario("paper-15")
        _BOUNDS = PeerBounds.for_scenario(sc, Agent(1, agent_params_of(sc), workspace_of(sc)))
    b = _BOUNDS
    now = 1_765_700_000.0
    msg = wire.State(wire.Header(rid, 1, 0, now + t_off), point, radius, weight, delta,
                     tuple(neighbours), point, k_hat, area, area, cost)
    key, data = _sample(msg)
    try:
        got = wire.decode_sample(key, data, "lab", "state", now, robots=b.roster)
        reason = state_rejection(got, b)
    except WireError as exc:
        reason = exc.reason
    if reason is None:
        assert abs(got.header.t - now) <= wire.CLOCK_SKEW_S and got.header.id in b.roster
        assert got.radius <= b.r_max and b.outside(got.point) <= b.tolerance
        assert abs(got.weight) <= b.weight_span and abs(got.delta) <= b.delta_span
        assert max(map(abs, got.k_hat)) <= b.gain_max and got.area <= 1.01 * b.area_max
        assert len(got.neighbours) <= 14 and rid not in got.neighbours
    else:
        assert isinstance(reason, str) and reason


_BOUNDS = None
