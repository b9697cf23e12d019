"""Inbox semantics, and real Zenoh sessions on loopback: pub/sub, liveliness, close."""

import time

import pytest

from swarm import keys
from swarm.transport import MAX_KEYS, Bus, Inbox, Liveliness, ZenohSettings, endpoints, free_ports


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_inbox_keeps_only_the_newest_sample_per_key():
    clock = FakeClock()
    box = Inbox(clock)
    for k in range(100):
        box.put("a", bytes([k]))
    box.put("b", b"x")
    items = box.take()
    assert [(k, p) for k, p, _ in items] == [("a", bytes([99])), ("b", b"x")]
    assert box.stats.received == 101 and box.stats.superseded == 99
    assert box.take() == []


def test_inbox_delays_and_drops_as_told():
    clock = FakeClock()
    plan = {"late": [0.5], "lost": [], "twice": [0.0, 0.2]}
    box = Inbox(clock, delay=lambda key, payload, now: plan[key])
    for key in plan:
        box.put(key, b"1")
    assert [k for k, _, _ in box.take()] == ["twice"]
    clock.t = 0.3
    assert [k for k, _, _ in box.take()] == ["twice"]  # the duplicate
    clock.t = 0.6
    items = box.take()
    assert [k for k, _, _ in items] == ["late"] and items[0][2] == pytest.approx(0.5)
    assert box.stats.impaired_drop == 1


def test_inbox_bounds_the_number_of_keys():
    box = Inbox(FakeClock())
    for k in range(MAX_KEYS + 10):
        box.put(f"k{k}", b"")
    assert len(box.take()) == MAX_KEYS and box.stats.key_limit == 10


def test_settings_reject_bad_values():
    with pytest.raises(ValueError, match="zenoh.mode"):
        ZenohSettings(mode="satellite")
    with pytest.raises(ValueError, match="zenoh.listen"):
        ZenohSettings(listen=("127.0.0.1:7447",))
    with pytest.raises(ValueError, match="lease_ms"):
        ZenohSettings(lease_ms=5)
    with pytest.raises(ValueError, match="config_file"):
        ZenohSettings(config_file="/nonexistent/zenoh.json5").config()


def _wait(pred, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return False


def test_two_peers_on_loopback_exchange_samples_and_see_liveliness():
    (port,) = free_ports(1)
    ep = endpoints([port])
    a = Bus.open(ZenohSettings(listen=tuple(ep), lease_ms=1000))
    b = Bus.open(ZenohSettings(connect=tuple(ep), lease_ms=1000))
    try:
        box, live = Inbox(), Liveliness()
        b.subscribe(keys.every("t", "state"), box)
        b.watch(keys.every_alive("t", "agent"), live)
        a.token(keys.alive("t", 1, "agent"))
        pub = a.publisher(keys.topic("t", 1, "state"))
        got = []

        def received():
            pub.put(b"hello")
            got.extend(box.take())
            return bool(got)

        assert _wait(received)
        assert got[0][0] == "swarm/t/1/state" and got[0][1] == b"hello"
        assert _wait(lambda: live.is_alive("swarm/t/1/alive/agent"))
        a.close()
        assert _wait(lambda: not live.is_alive("swarm/t/1/alive/agent"))
        assert live.gone_since("swarm/t/1/alive/agent") is not None
    finally:
        a.close()
        b.close()


def test_a_session_close_that_times_out_is_logged_not_raised(caplog):
    class Stuck:
        def close(self):
            raise RuntimeError("close operation timed out!")

    class Declared:
        undeclared = False

        def undeclare(self):
            self.undeclared = True

    d = Declared()
    bus = Bus(Stuck(), [d])
    with caplog.at_level("WARNING", logger="swarm.transport"):
        bus.close()
    assert d.undeclared and bus.session is None
    assert "did not close cleanly" in caplog.text
    bus.close()  # idempotent


def test_a_close_that_hangs_is_abandoned_after_its_timeout_with_the_stacks(caplog, capsys):
    """A callback subscriber's undeclare can deadlock in zenoh (zenoh-python#434): the process
    that is leaving waits at most the timeout and writes every thread's stack."""
    import threading

    release = threading.Event()

    class Hangs:
        def undeclare(self):
            release.wait(30)

    bus = Bus(None, [Hangs()])
    t0 = time.monotonic()
    with caplog.at_level("WARNING", logger="swarm.transport"):
        assert bus.close(timeout_s=0.3) is False
    assert 0.3 <= time.monotonic() - t0 < 2.0
    assert "did not close within 0.3 s" in caplog.text
    assert "undeclare" in capsys.readouterr().err  # the stuck thread's stack names where
    release.set()
    assert bus.close() is True  # nothing left to close


def test_inbox_counts_a_raising_screen_and_never_raises():
    def screen(key, payload):
        if payload == b"bad":
            raise ValueError("bug in a screen")
        return payload

    box = Inbox(FakeClock(), screen=screen)
    box.put("a", b"bad")
    box.put("b", b"good")
    assert [(k, p) for k, p, _ in box.take()] == [("b", b"good")]
    assert box.stats.errors == 1 and box.stats.received == 2


def test_network_delays_take_any_key():
    from swarm.impairment import Impairment
    from swarm.mission.faults import parse_network
    from swarm.runtime import network_delays

    gossip_delay, _ = network_delays(Impairment(parse_network({"gossip": {"loss": 0.0}}), 1, 2),
                                     2)
    for key in ("swarm/t/³/state", "swarm/t/٣/state", "garbage", "swarm/t/1/state"):
        assert isinstance(gossip_delay(key, b"", 0.0), list)
