"""Emulated network impairment: rates, delays, windows, partitions, determinism, parsing."""

import numpy as np
import pytest

from swarm.impairment import Impairment, LinkSpec, NetworkSpec, Partition, Window
from swarm.mission.faults import parse_faults, parse_network


def test_clean_network_delivers_everything_at_once():
    imp = Impairment(NetworkSpec(), seed=1, receiver=2)
    assert imp.is_clean
    assert all(imp.deliveries("gossip", 1, 2, t) == [0.0] for t in np.linspace(0, 10, 50))


def test_loss_duplication_and_latency_rates():
    spec = NetworkSpec(links={"gossip": LinkSpec(loss=0.3, latency_s=0.1, jitter_s=0.05,
                                                  duplicate=0.1)})
    imp = Impairment(spec, seed=7, receiver=2)
    out = [imp.deliveries("gossip", 1, 2, 0.0) for _ in range(20000)]
    lost = sum(1 for d in out if not d) / len(out)
    dup = sum(1 for d in out if len(d) == 2) / len(out)
    delays = np.concatenate([d for d in out if d])
    assert abs(lost - 0.3) < 0.02
    assert abs(dup - 0.07) < 0.01  # 10% of the 70% delivered
    assert delays.min() >= 0.1 and delays.max() <= 0.15 + 1e-12
    assert abs(delays.mean() - 0.125) < 0.002
    assert imp.dropped == sum(1 for d in out if not d)


def test_same_seed_same_decisions():
    spec = NetworkSpec(links={"cmd": LinkSpec(loss=0.5, jitter_s=0.1, reorder=0.2)})
    a, b = Impairment(spec, 3, 1), Impairment(spec, 3, 1)
    assert [a.deliveries("cmd", 1, 1, 0.0) for _ in range(200)] == \
           [b.deliveries("cmd", 1, 1, 0.0) for _ in range(200)]


def test_window_applies_only_inside_its_time_and_robots():
    w = Window(5.0, 2.0, LinkSpec(loss=1.0), links=("gossip",), robots=frozenset({3}))
    imp = Impairment(NetworkSpec(windows=(w,)), 1, 2)
    assert imp.deliveries("gossip", 3, 2, 4.9) == [0.0]
    assert imp.deliveries("gossip", 3, 2, 5.5) == []
    assert imp.deliveries("gossip", 1, 2, 5.5) == [0.0]  # neither end is robot 3
    assert imp.deliveries("pose", 3, 3, 5.5) == [0.0]  # other link
    assert imp.deliveries("gossip", 3, 2, 7.0) == [0.0]  # window over


def test_partition_separates_groups_during_its_window():
    p = Partition(2.0, 3.0, (frozenset({1, 2}), frozenset({3})))
    imp = Impairment(NetworkSpec(partitions=(p,)), 1, 1)
    assert imp.deliveries("gossip", 3, 1, 2.5) == []
    assert imp.deliveries("gossip", 2, 1, 2.5) == [0.0]
    assert imp.deliveries("gossip", 4, 3, 2.5) == []  # 4 is in the rest group, 3 is not
    assert imp.deliveries("gossip", 3, 1, 5.0) == [0.0]  # healed
    assert imp.deliveries("pose", 3, 3, 2.5) == [0.0]  # drive links stay on the robot


def test_parse_network_and_faults():
    net = parse_network({"loss": 0.1, "latency_s": 0.05, "gossip": {"loss": 0.2}})
    assert net.links["gossip"] == LinkSpec(loss=0.2, latency_s=0.05)
    assert net.links["cmd"] == LinkSpec(loss=0.1, latency_s=0.05)
    procs, net2 = parse_faults([
        {"kind": "kill", "at_s": 5.0, "robot": 2},
        {"kind": "freeze", "at_s": 1.0, "robot": 1, "duration_s": 3.0},
        {"kind": "partition", "at_s": 2.0, "duration_s": 4.0, "groups": [[1], [2, 3]]},
        {"kind": "network", "at_s": 3.0, "duration_s": 1.0, "loss": 0.5, "robots": [3]},
    ], [1, 2, 3], net)
    assert [p.kind for p in procs] == ["freeze", "kill"]
    assert len(net2.windows) == 1 and len(net2.partitions) == 1
    assert net2.spec_at(3.5, "cmd", 3, 3).loss == 0.5


@pytest.mark.parametrize("faults, message", [
    ([{"kind": "melt", "at_s": 1}], "faults[0].kind"),
    ([{"kind": "kill", "robot": 1}], "faults[0].at_s: missing"),
    ([{"kind": "kill", "at_s": 1, "robot": 9}], "faults[0].robot"),
    ([{"kind": "freeze", "at_s": 1, "robot": 1}], "faults[0].duration_s"),
    ([{"kind": "kill", "at_s": -1, "robot": 1}], "faults[0].at_s"),
    ([{"kind": "kill", "at_s": 1, "robot": 1, "colour": 2}], "faults[0].colour"),
    ([{"kind": "partition", "at_s": 1, "groups": [[1], [1, 2]]}], "groups"),
    ([{"kind": "network", "at_s": 1, "loss": 2.0}], "loss"),
    ([{"kind": "network", "at_s": 1, "links": ["radio"]}], "faults[0].links"),
])
def test_bad_faults_name_the_key(faults, message):
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
        parse_faults(faults, [1, 2, 3], NetworkSpec())


def test_bad_network_keys_are_errors():
    with pytest.raises(ValueError, match="network.lossy"):
        parse_network({"lossy": 0.1})
    with pytest.raises(ValueError, match="latency_s"):
        parse_network({"latency_s": -1})


def test_link_spec_reads_with_the_bounds_of_link_spec_itself():
    from swarm.impairment import link_spec

    assert set(LinkSpec.__dataclass_fields__) == {"loss", "latency_s", "jitter_s", "duplicate", "reorder",
                                                  "reorder_s"}
    for key in LinkSpec.__dataclass_fields__:
        for value in (-1.0, -1e-9, 0.0, 0.5, 1.0, 1.5, 10.0):
            try:
                direct = LinkSpec(**{key: value})
            except ValueError:
                direct = None
            try:
                read = link_spec({key: value}, "network")
            except ValueError:
                read = None
            assert read == direct, (key, value)
    with pytest.raises(ValueError, match=r"^network\.loss: must be a finite number, got nan$"):
        link_spec({"loss": float("nan")})
