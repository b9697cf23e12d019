"""The hostile peer of issue 18 without processes: its messages (well formed, plausible in type,
one attack per phase, seeded), the scenario's ``hostile`` fault, the injector's options and the
safety metrics measured on the world's true poses."""

import itertools
import math

import numpy as np
import pytest

from simworld.cli import build_parser
from simworld.fleet.fault_metrics import (
    body_clearance,
    cells_cover,
    hostile_outcomes,
    path_length,
    true_coverage_cost,
)
from simworld.fleet.inject import (
    Injected,
    counters_moved,
    hostile_argv,
    hostile_identity,
    hostile_messages,
    hostile_options,
    odd_key,
)
from swarm import keys, wire
from swarm.impairment import NetworkSpec
from swarm.mission.faults import HOSTILE_ATTACKS, HostileOptions, parse_faults
from swarm.validation import ScenarioError

ROSTER = list(range(1, 16))
NOW = 1.8e9  # s since the Unix epoch


def _take(n_per_attack=6, passes=1, seed=0, points=None, **options) -> list[Injected]:
    opts = HostileOptions(**options)
    gen = hostile_messages("hostile", "lab", ROSTER, 7, seed, options=opts,
                           per_attack=n_per_attack, clock=lambda: NOW,
                           points={7: (2.0, 3.0), 8: (4.0, 4.5)} if points is None else points)
    return list(itertools.islice(gen, n_per_attack * len(opts.attacks) * passes))


@pytest.mark.parametrize("identity", ["stranger", "member"])
def test_every_attack_in_turn_well_formed_and_decodable_today(identity):
    msgs = _take(identity=identity, passes=2)
    # one attack per phase, in the default order, cycling
    phases = [a for a, _ in itertools.groupby(m.attack for m in msgs)]
    assert phases == list(HOSTILE_ATTACKS) * 2
    claimed = 16 if identity == "stranger" else 8
    for m in msgs:
        msg = wire.decode(m.payload)  # the decoder accepts every message as it is today
        assert isinstance(msg, wire.State) and msg.header.id == claimed
        assert all(math.isfinite(v) for v in (msg.header.t, msg.radius, msg.weight, msg.delta,
                                               *msg.point, *msg.target))
        if m.attack == "odd_keys":
            digits = m.key.split("/")[2]
            assert digits.isdigit() and not digits.isascii()  # no keys.topic could write it
            assert m.key.startswith("swarm/lab/") and m.key.endswith("/state")
        else:
            assert m.key == keys.topic("lab", claimed, "state")
            in_window = (wire.epoch_plausible(msg.header, NOW)
                         and wire.time_plausible(msg.header, NOW))
            assert in_window or m.attack in ("clock_skew", "extreme_time")
            if in_window:
                wire.decode_sample(m.key, m.payload, "lab", "state", NOW)
            else:  # outside the receivers' clock window: rejected as such
                with pytest.raises(wire.WireError) as caught:
                    wire.decode_sample(m.key, m.payload, "lab", "state", NOW)
                assert caught.value.reason in ("epoch_future", "time_skew")


def _by_attack(msgs):
    out = {}
    for m in msgs:
        out.setdefault(m.attack, []).append((m.key, wire.decode(m.payload)))
    return out


def test_each_attack_carries_the_issues_values():
    got = _by_attack(_take(n_per_attack=12))
    assert {s.radius for _, s in got["radius"]} >= {1e4}
    assert {s.weight for _, s in got["weight"]} >= {1e6}
    deltas = {s.delta for _, s in got["delta"]}
    assert 1e300 in deltas and all(s.neighbours == tuple(ROSTER) for _, s in got["delta"])
    assert all(s.point == (2.0, 3.0) for _, s in got["pin"])  # on top of robot 7's point
    for _, s in got["outside"]:
        assert max(abs(s.point[0] - 5.0), abs(s.point[1] - 5.0)) >= 50.0
    for _, s in got["clock_skew"]:
        ahead = s.header.t - NOW
        assert ahead >= 120.0 and s.header.epoch == int(s.header.t * 1e9)
    assert any(s.header.t - NOW > wire.EPOCH_FUTURE_S for _, s in got["clock_skew"])
    assert -1.7e308 in {s.header.t for _, s in got["extreme_time"]}
    odd = {k.split("/")[2] for k, _ in got["odd_keys"]}
    assert odd == {"¹⁶", "١٦", "１６"}
    # the plain attacks sit next to the pinned robot (a geometric neighbour), not on it
    x, y = got["radius"][0][1].point
    assert math.hypot(x - 2.0, y - 3.0) == pytest.approx(0.5)


def test_odd_keys_of_the_issue():
    assert odd_key("lab", 3, 0) == "swarm/lab/³/state"
    assert odd_key("lab", 3, 1) == "swarm/lab/٣/state"
    with pytest.raises(ValueError):  # what keys.parse meets today in a subscriber callback
        int("³")
    assert int("٣") == 3 and int("３") == 3  # ... and what it reads as robot 3


def test_the_pin_follows_the_target_and_the_member_claims_its_own_point():
    points = {7: (2.0, 3.0), 8: (4.0, 4.5)}
    opts = HostileOptions("member", attacks=("radius", "pin"))
    gen = hostile_messages("hostile", "lab", ROSTER, 7, 0, options=opts, per_attack=3,
                           clock=lambda: NOW, points=points)
    first = [wire.decode(next(gen).payload) for _ in range(3)]
    assert all(s.point == (4.0, 4.5) for s in first)  # the member where the member is
    points[7] = (2.5, 3.5)  # the process updates the mapping as states arrive
    assert all(wire.decode(next(gen).payload).point == (2.5, 3.5) for _ in range(3))


def test_identity_and_epoch():
    assert hostile_identity(ROSTER, 7, HostileOptions()) == 16
    assert hostile_identity(ROSTER, 7, HostileOptions("member")) == 8
    assert hostile_identity(ROSTER, 15, HostileOptions("member")) == 1  # cyclic
    assert hostile_identity(ROSTER, 7, HostileOptions("member", member=3)) == 3
    for bad in (HostileOptions("member", member=7), HostileOptions("member", member=99),
                HostileOptions("ghost")):
        with pytest.raises(ValueError):
            hostile_identity(ROSTER, 7, bad)
    with pytest.raises(ValueError, match="not in the roster"):
        hostile_identity(ROSTER, 42, HostileOptions())
    s = wire.decode(_take(attacks=("weight",))[0].payload)
    assert s.header.epoch == int(NOW * 1e9)  # a fresh epoch: newer than the genuine senders'


def test_deterministic_per_seed():
    a, b = _take(seed=3), _take(seed=3)
    assert [(m.key, m.payload, m.attack) for m in a] == [(m.key, m.payload, m.attack) for m in b]
    c = _take(seed=4)
    assert [m.payload for m in a] != [m.payload for m in c]  # the stranger sits elsewhere


def test_bad_requests_raise():
    with pytest.raises(ValueError, match="target robot"):
        next(hostile_messages("hostile", "lab", ROSTER, None, 0))
    with pytest.raises(ValueError, match="attacks"):
        next(hostile_messages("hostile", "lab", ROSTER, 7, 0,
                              options=HostileOptions(attacks=("meteor",))))
    with pytest.raises(ValueError, match="per_attack"):
        next(hostile_messages("hostile", "lab", ROSTER, 7, 0, per_attack=0))
    with pytest.raises(ValueError, match="mode"):
        next(hostile_messages("chaos", "lab", ROSTER, 7, 0))


def test_other_modes_still_yield_their_messages():
    for mode in ("flood", "nan", "spoof"):
        m = next(hostile_messages(mode, "lab", [1, 2], 2, 0, clock=lambda: NOW))
        assert isinstance(m, Injected) and m.attack == mode and m.key.startswith("swarm/lab/")


def test_cli_options_round_trip():
    opts = HostileOptions("member", 8, 1.5, ("pin", "odd_keys"))
    args = build_parser().parse_args(["inject", "--fleet", "lab", "--mode", "hostile",
                                      "--robots", "1,2,7,8", "--robot", "7", "--duration", "9",
                                      *hostile_argv(opts)])
    assert hostile_options(args) == opts
    defaults = build_parser().parse_args(["inject", "--fleet", "lab", "--mode", "hostile",
                                          "--robots", "1,2", "--robot", "1", "--duration", "9"])
    assert hostile_options(defaults) == HostileOptions()
    for bad, match in ((["--attacks", "pin,meteor"], "--attacks"), (["--attack-s", "0"],
                       "--attack-s"), (["--member", "2"], "--member")):
        args = build_parser().parse_args(["inject", "--fleet", "lab", "--mode", "hostile",
                                          "--robots", "1,2", "--robot", "1", "--duration", "9",
                                          *bad])
        with pytest.raises(ValueError, match=match):
            hostile_options(args)


def test_counters_moved_sums_the_growth_of_the_reporting_agents():
    before = {1: (10.0, {"radius": 2, "replay": 1}), 2: (10.0, {"radius": 1})}
    after = {1: (12.0, {"radius": 5, "replay": 1}), 2: (12.0, {"radius": 4, "weight": 2}),
             3: (12.0, {"bad_key": 7})}
    assert counters_moved(before, after, [1, 2, 3]) == {"bad_key": 7, "radius": 6, "weight": 2}
    assert counters_moved(before, after, [1]) == {"radius": 3}


def _faults(entry, ids=(1, 2, 7, 8)):
    return parse_faults([{"kind": "hostile", "at_s": 6.0, "duration_s": 30.0, **entry}], ids,
                        NetworkSpec())[0]


def test_the_scenario_fault():
    (f,) = _faults({"robot": 7})
    assert f.kind == "hostile" and f.rate == 50.0 and f.hostile == HostileOptions()
    (f,) = _faults({"robot": 7, "identity": "member", "member": 8, "attack_s": 1.0,
                    "attacks": ["pin"], "rate": 20.0})
    assert f.hostile == HostileOptions("member", 8, 1.0, ("pin",)) and f.rate == 20.0


@pytest.mark.parametrize("entry, key", [
    ({}, "faults[0].robot"),
    ({"robot": 7, "member": 8}, "faults[0].member"),  # a member needs identity "member"
    ({"robot": 7, "identity": "member", "member": 7}, "faults[0].member"),
    ({"robot": 7, "identity": "member", "member": 99}, "faults[0].member"),
    ({"robot": 7, "identity": "ghost"}, "faults[0].identity"),
    ({"robot": 7, "attack_s": 0.0}, "faults[0].attack_s"),
    ({"robot": 7, "attacks": []}, "faults[0].attacks"),
    ({"robot": 7, "attacks": ["pin", "meteor"]}, "faults[0].attacks[1]"),
    ({"robot": 7, "colour": 1}, "faults[0].colour"),
])
def test_the_scenario_fault_rejects_bad_keys(entry, key):
    with pytest.raises(ScenarioError) as exc:
        _faults(entry)
    assert str(exc.value).startswith(key + ":"), str(exc.value)


def test_hostile_keys_only_for_the_hostile_kind():
    with pytest.raises(ScenarioError, match="faults\\[0\\].identity"):
        parse_faults([{"kind": "spoof", "at_s": 1.0, "duration_s": 2.0, "robot": 1,
                       "identity": "member"}], [1, 2], NetworkSpec())


def test_body_clearance_from_true_poses():
    square = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    poses = np.array([[[1.0, 1.0, 0.0], [1.5, 1.0, 0.3], [5.0, 5.0, 0.0]],    # 0.5 m apart
                      [[0.05, 5.0, 0.0], [1.2, 1.0, 0.0], [5.0, 5.0, 0.0]],   # 0.2 m apart
                      [[-0.3, 5.0, 0.0], [9.0, 9.0, 0.0], [9.1, 9.0, 0.0]]])  # touching
    gap, outside = body_clearance(poses, 0.11, square)
    assert gap[0] == pytest.approx(0.28) and gap[2] == pytest.approx(-0.12)
    assert outside[0] == pytest.approx(-0.89)  # the body nearest a wall: 1 m - r
    assert outside[1] == pytest.approx(0.06)   # 0.05 m from x = 0: 0.06 m of it beyond
    assert outside[2] == pytest.approx(0.41)   # centre 0.3 m outside
    one = body_clearance(poses[:, :1], 0.11, square)[0]
    assert np.all(np.isinf(one))


def test_cover_and_phase_outcomes():
    t = np.arange(0.0, 10.0, 0.5)
    areas = np.full((len(t), 3), 20.0)
    areas[(t >= 4) & (t <= 5), :] = 0.0  # every cell emptied for a second
    live = np.ones_like(areas, dtype=bool)
    cover = cells_cover(areas, live, 100.0)
    assert cover[0] == pytest.approx(0.6) and cover[t == 4.5][0] == 0.0
    assert cells_cover(areas, live, 100.0, exclude=1)[0] == pytest.approx(0.4)
    poses = np.zeros((len(t), 3, 3))
    poses[:, 0, 0] = t * 0.1  # robot column 0 drives 0.1 m per s
    poses[:, 1, 0] = 5.0
    poses[:, :2, 1] = 5.0
    poses[:, 2, :2] = 9.0
    gap, outside = body_clearance(poses, 0.11, np.array([[0, 0], [10, 0], [10, 10], [0, 10.0]]))
    phase = {"attack": "weight", "start_wall": 1003.0, "end_wall": 1005.0,
             "settled_wall": 1006.5, "sent": 100, "complete": True, "rejected": {"weight": 30},
             "agents_reporting": 3, "silent": [], "claimed_id": 16}
    (row,) = hostile_outcomes([phase], 1000.0, 1.0, t, poses, gap, outside, 0, cover)
    assert (row["at_s"], row["end_s"], row["settled_s"]) == (3.0, 5.0, 6.5)
    assert row["rejected"] == {"weight": 30} and row["cover_min"] == 0.0
    assert row["cover_max"] == pytest.approx(0.6)
    assert row["target_moved_m"] == pytest.approx(0.35)  # 3.0 s to 6.5 s at 0.1 m/s
    assert row["min_gap_m"] == pytest.approx(5.0 - 0.65 - 0.22)  # robot 0 at 0.65 m at 6.5 s
    assert path_length(t, poses, 1, 0.0, 9.5) == 0.0


def test_true_coverage_cost_of_the_true_points():
    from swarm.geometry import Workspace

    ws = Workspace.rectangle(0.0, 0.0, 10.0, 10.0)
    # one robot whose point (0.1 m ahead of its axle, heading +x) is the square's centre:
    # int |q - c|^2 over the square = 100 m^2 x 2 x 100 / 12 m^2
    one = np.array([[4.9, 5.0, 0.0]])
    assert true_coverage_cost(one, 0.1, ws) == pytest.approx(100 * 2 * 100 / 12)
    # two points at x = 2.5 and 7.5 (headings +y and -y): two 5 x 10 strips
    two = np.array([[2.5, 4.9, math.pi / 2], [7.5, 5.1, -math.pi / 2]])
    strip = 50 * (25 / 12 + 100 / 12)
    assert true_coverage_cost(two, 0.1, ws) == pytest.approx(2 * strip)
