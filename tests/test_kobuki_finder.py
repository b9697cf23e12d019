"""Stream packet finder: resynchronisation under every fault the emulator injects."""

import random

from hypothesis import given, settings
from hypothesis import strategies as st

from bridge.kobuki.finder import PacketFinder
from bridge.kobuki.framing import frame, sub_payload
from bridge.kobuki.model import KobukiModel, payload_of


def packets(n, aa55=False):
    m = KobukiModel()
    out = []
    for k in range(n):
        m.set_command(200, 0)
        m.advance_to((k + 1) * 0.02)
        out.append(payload_of(m.stream_items(aa55=aa55)))
    return out


def feed_all(finder, data, chunk=None):
    got = []
    if chunk is None:
        return finder.feed(data)
    for i in range(0, len(data), chunk):
        got += finder.feed(data[i:i + chunk])
    return got


def test_clean_stream_in_any_chunking():
    ps = packets(20)
    stream = b"".join(frame(p) for p in ps)
    for chunk in (None, 1, 2, 7, 64, 1000):
        f = PacketFinder()
        assert feed_all(f, stream, chunk) == ps
        assert f.stats.skipped_bytes == 0 and f.stats.bad_checksum == 0


def test_aa55_inside_payloads_is_payload():
    ps = packets(10, aa55=True)
    assert all(b"\xaa\x55\x03" in p for p in ps)
    stream = b"".join(frame(p) for p in ps)
    for chunk in (None, 1, 5):
        f = PacketFinder()
        assert feed_all(f, stream, chunk) == ps
        assert f.stats.bad_checksum == 0


def test_bad_checksum_costs_only_that_packet():
    ps = packets(6)
    frames = [bytearray(frame(p)) for p in ps]
    frames[2][-1] ^= 0x5A
    f = PacketFinder()
    assert f.feed(b"".join(frames)) == ps[:2] + ps[3:]
    assert f.stats.bad_checksum >= 1


def test_truncation_at_every_length_loses_only_the_truncated_packet():
    """The next packets may wait until the false candidate's LEN is covered (<= 255 bytes)."""
    ps = packets(3, aa55=True)
    whole = [frame(p) for p in ps]
    for cut in range(1, len(whole[1])):
        f = PacketFinder()
        got = f.feed(whole[0] + whole[1][:cut] + (whole[2] + whole[0]) * 3)
        assert got == [ps[0]] + [ps[2], ps[0]] * 3, cut
        assert f.pending == 0


def test_unknown_ids_pass_the_finder():
    p = sub_payload(99, b"\x01\x02\xaa\x55") + packets(1)[0]
    f = PacketFinder()
    assert f.feed(frame(p)) == [p]


def test_garbage_with_false_headers_between_packets():
    ps = packets(4)
    junk = b"\x00\xaa\xaa\x55\x4d\x01\x02\xaa\x55\x02\xaa\x55"
    stream = junk + frame(ps[0]) + junk + frame(ps[1]) + b"\xaa" + frame(ps[2]) + frame(ps[3])
    f = PacketFinder()
    assert f.feed(stream) == ps
    assert f.stats.skipped_bytes > 0


def test_length_out_of_range_and_wrong_structure_are_rejected():
    f = PacketFinder()
    # LEN 2 (< 3) and a checksum-valid packet whose sub-payloads do not tile
    body = bytes([5, 1, 9, 0, 0, 0])
    bad = b"\xaa\x55" + body + bytes([0])
    cs = 0
    for b in body:
        cs ^= b
    bad = b"\xaa\x55" + body + bytes([cs])
    good = frame(packets(1)[0])
    assert f.feed(b"\xaa\x55\x02\x00\x00\x02" + bad + good) == [packets(1)[0]]
    assert f.stats.bad_length == 1 and f.stats.malformed == 1


def test_a_trailing_aa_waits_for_its_55():
    p = packets(1)[0]
    pkt = frame(p)
    f = PacketFinder()
    assert f.feed(b"\x01\x02" + pkt[:1]) == []
    assert f.feed(pkt[1:]) == [p]


@settings(max_examples=80, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["ok", "bad_cs", "trunc", "junk", "aa55"]),
                          st.integers(0, 10_000)), min_size=1, max_size=30),
       st.integers(1, 97))
def test_random_faults_never_lose_clean_packets_far_from_damage(plan, chunk):
    """Every clean packet not right after damaged bytes is found; nothing false is accepted.

    Damage is never in two packets in a row: two truncations in a row can forge a packet that
    framing cannot tell from a real one (1 in 256 by the checksum), which the odometry's
    plausibility check is there to catch.
    """
    rng = random.Random(len(plan))
    base = packets(len(plan), aa55=True)
    stream = b""
    expected = []
    prev_damaged = False
    for (kind, r), p in zip(plan, base):
        if prev_damaged:  # junk after damage is damage in two packets in a row too
            kind = "ok"
        pkt = bytearray(frame(p))
        if kind == "bad_cs":
            pkt[-1] ^= 0xA5
        elif kind == "trunc":
            pkt = pkt[:3 + r % (len(pkt) - 4)]
        elif kind == "junk":
            pkt = bytearray(rng.randrange(256) for _ in range(r % 30)) + b"\xaa\x55" + pkt
        if kind in ("ok", "aa55", "junk"):
            expected.append((p, prev_damaged))
        prev_damaged = kind in ("trunc", "junk", "bad_cs")
        stream += bytes(pkt)
    tail = packets(4)
    stream += b"".join(frame(p) for p in tail)  # later packets cover any false candidate's LEN
    expected += [(p, False) for p in tail[1:]]
    base += tail
    f = PacketFinder()
    got = feed_all(f, stream, chunk)
    valid = {bytes(p) for p in base}
    assert all(g in valid for g in got)
    must = [p for p, after_damage in expected if not after_damage]
    it = iter(got)
    assert all(any(g == m for g in it) for m in must)
