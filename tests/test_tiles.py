"""Local gossip in the process fleet: tile keys, subscriptions with hysteresis, the beacon and
the certificate (swarm.tiles, swarm.gossip), and tile routing over Zenoh on loopback."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from procs import wait_for

from swarm import keys, wire
from swarm.agent import Agent, AgentParams, Neighbour
from swarm.geometry import Workspace
from swarm.gossip import GossipParams, TileGossip
from swarm.node import AgentNode
from swarm.plausibility import PeerBounds
from swarm.tiles import ALL, TileGrid, TileSubscriptions
from swarm.transport import Bus, Inbox, Liveliness, ZenohSettings, endpoints, free_ports

FLEET = "tl"
SIDE = 20.0


def _agent(robot: int = 1) -> Agent:
    ws = Workspace([[0, 0], [SIDE, 0], [SIDE, SIDE], [0, SIDE]])
    return Agent(robot, AgentParams(period_s=0.05), ws)


def _node(robot: int = 1) -> AgentNode:
    clock = time.time
    return AgentNode(FLEET, _agent(robot), neighbour_timeout_s=1.0, pose_timeout_s=0.5,
                     epoch_ns=time.time_ns(), wall_clock=clock, wall_of=lambda t: clock(),
                     bounds=PeerBounds.for_agent(_agent(robot), ids=range(1, 11),
                                                 radii=[0.1] * 10))


def _gossip(node: AgentNode, **kw) -> TileGossip:
    return TileGossip(FLEET, node.agent, node.bounds, node.rejections, GossipParams(**kw))


def _state(robot: int, point, seq: int = 0, epoch: int | None = None) -> wire.State:
    h = wire.Header(robot, epoch or time.time_ns(), seq, time.time())
    return wire.State(h, point=tuple(point), radius=0.1, weight=0.0, delta=0.0, neighbours=(),
                      target=tuple(point), k_hat=(0.0, 0.0), area=0.0, mass=0.0, cost=0.0)


# -- keys ---------------------------------------------------------------------------------------

def test_tiled_state_keys_parse_and_bad_tile_chunks_do_not():
    assert keys.state_key("lab", 3, (2, -1)) == "swarm/lab/3/state/2_-1"
    assert keys.parse("swarm/lab/3/state/2_-1") == ("lab", 3, "state")
    assert keys.state_tile("swarm/lab/3/state/-12_4") == (-12, 4)
    assert keys.tile_states("lab", (0, 5)) == "swarm/lab/*/state/0_5"
    assert keys.every("lab", "state") == "swarm/lab/*/state/**"
    for bad in ("swarm/lab/3/state/02_1", "swarm/lab/3/state/-0_1", "swarm/lab/3/state/1_",
                "swarm/lab/3/state/1_2_3", "swarm/lab/3/state/a_b", "swarm/lab/3/state/1_2/x",
                "swarm/lab/3/state/12345678_0", "swarm/lab/3/cmd/1_2"):
        assert keys.parse(bad) is None, bad
    with pytest.raises(ValueError):
        keys.tile_chunk((10**8, 0))


# -- subscriptions --------------------------------------------------------------------------------

def test_tiles_near_a_disk_cover_it():
    g = TileGrid(1.0, (0.0, 0.0, 10.0, 10.0))
    rng = np.random.default_rng(3)
    for _ in range(200):
        p, r = rng.uniform(0, 10, 2), rng.uniform(0.1, 4)
        tiles = g.tiles_near(p, r)
        assert g.covered_radius(p, tiles) >= r
        a = rng.uniform(0, 2 * math.pi)
        q = p + r * 0.999 * np.array([math.cos(a), math.sin(a)])
        if 0 <= q[0] <= 10 and 0 <= q[1] <= 10:
            assert g.tile_of(q) in tiles


def _jitter(subs: TileSubscriptions, steps: int = 400) -> tuple[int, int]:
    """A robot on a tile border (x = 5 m), 1 cm either side, its radius jittering by 5 %."""
    rng = np.random.default_rng(1)
    for k in range(steps):
        x = 5.0 + (0.01 if k % 2 else -0.01)
        subs.update(k * 0.05, (x, 5.0 + 0.003 * rng.standard_normal()),
                    3.0 * (1.0 + 0.05 * rng.uniform(-1, 1)))
    return subs.declares, subs.undeclares


def test_a_robot_on_a_tile_border_does_not_churn_its_subscriptions():
    g = TileGrid(1.0, (0.0, 0.0, 20.0, 20.0))
    subs = TileSubscriptions(g, hysteresis_m=0.5, linger_s=1.0, settle_s=0.12, burst=10**6)
    subs.update(0.0, (5.0, 5.0), 3.0)
    first = subs.declares
    declares, undeclares = _jitter(subs)
    # Only the tiles the 5 % larger radius reached in the first steps are added; none goes.
    assert undeclares == 0
    assert declares - first <= 8
    # Without hysteresis the same motion churns: the test can tell.
    bare = TileSubscriptions(g, hysteresis_m=0.0, linger_s=0.0, settle_s=0.12,
                             hysteresis_rel=0.0, burst=10**6)
    declares0, undeclares0 = _jitter(bare)
    assert undeclares0 > 50 and declares0 > 50


def test_a_wide_widening_takes_the_wildcard_at_once_and_leaves_it_when_the_tiles_are_heard():
    g = TileGrid(1.0, (0.0, 0.0, 20.0, 20.0))
    subs = TileSubscriptions(g, hysteresis_m=0.5, linger_s=1.0, settle_s=0.12, burst=16)
    subs.update(0.0, (10.0, 10.0), 1.0)
    assert ALL not in subs.declared
    add, _ = subs.update(0.05, (10.0, 10.0), 4.0)  # the cell grew: 40-odd new tiles
    assert add[0] == ALL and len(add) > 17
    for sub in add:  # declarations under way
        subs.pending(sub)
    assert subs.heard_radius(0.3, (10.0, 10.0)) < 4.0
    subs.confirm(ALL, 0.1)  # the wildcard first: everything heard once it settles
    assert subs.heard_radius(0.3, (10.0, 10.0)) == math.inf
    t = 0.3
    while t < 1.2:
        t += 0.05
        subs.update(t, (10.0, 10.0), 4.0)
    assert ALL in subs.declared  # the tiles are not confirmed yet: the wildcard stays
    for sub in add[1:]:
        subs.confirm(sub, 1.2)
    for k in range(10):
        subs.update(1.4 + k * 0.3, (10.0, 10.0), 4.0)
    assert ALL not in subs.declared
    assert subs.heard_radius(4.5, (10.0, 10.0)) >= 4.0


def test_subscriptions_follow_a_moving_robot_and_release_what_it_left():
    g = TileGrid(1.0, (0.0, 0.0, 20.0, 20.0))
    subs = TileSubscriptions(g, hysteresis_m=0.5, linger_s=1.0, settle_s=0.12, burst=10**6)
    subs.update(0.0, (2.0, 2.0), math.inf)
    assert set(subs.declared) == {ALL}
    for k in range(1, 401):  # 0.05 m per 0.05 s: 1 m/s along x, 20 s
        t = k * 0.05
        x = min(18.0, 2.0 + 0.05 * k)
        subs.update(t, (x, 2.0), 2.0)
        # A tile entering the disk is heard settle_s later: the robot moved 0.12 m meanwhile
        # (what local gossip's motion margin is for).
        assert subs.heard_radius(t, (x, 2.0)) >= 2.0 - 0.05 * math.ceil(0.12 / 0.05) - 1e-9 \
            or t < 0.15  # the start: ALL not settled yet
    assert ALL not in subs.declared
    assert all(t[0] >= 14 for t in subs.declared if t != ALL), sorted(subs.declared)
    # Each tile was declared once on the way (none twice).
    assert subs.declares <= 1 + len(g.tiles_near((10.0, 2.0), 2.5) | g.tiles_near((2, 2), 2.5)) \
        + 17 * 6


# -- the crossing robot --------------------------------------------------------------------------

def _cross(factor: float, window_s: float, tile_m: float = 1.0,
           settle_s: float | None = None) -> tuple[int, int]:
    """Robots 1 and 2 drive head-on at the top speed of a point P (closing at twice it) across
    the workspace; robot 1 certifies each step against a cell needing D = 3 m and moves its
    subscriptions with P. Robot 2 sends its state every period onto its tile, and robot 1
    receives it when that tile was settled on its subscriptions at the time; a beacon goes at
    1 Hz. Returns (steps with robot 2 within D of robot 1 and not heard in the last period,
    steps where robot 1's bound on the unheard robots' distance exceeded robot 2's)."""
    node = _node(1)
    tg = _gossip(node, factor=factor, window_s=window_s, tile_m=tile_m)
    if settle_s is not None:  # declarations slower than the network the margin assumes
        tg.subs.settle_s = settle_s
    tg.subs.burst = 10**6  # the tiles alone (the wildcard of a burst would hear robot 2 anyway)
    period, needed = 0.05, 3.0
    v = tg.v_point
    heard_at = -math.inf
    missed = wrong = 0
    tg.radius = needed * factor + tg.margin
    tg.subscriptions(-1.0, (SIDE - 0.3, 10.0))  # the subscriptions of the steps before
    for k in range(int((SIDE - 0.6) / (v * period))):
        t = k * period
        p1 = (SIDE - 0.3 - v * t, 10.0)
        p2 = (0.3 + v * t, 10.2)
        settled = tg.subs.settled(t)
        if tg.grid.tile_of(p2) in settled or ALL in settled:  # delivered: its tile is heard
            heard_at = t
        if k % 20 == 0:  # the 1 Hz beacon, heard by everyone
            b = wire.Beacon(wire.Header(2, 1, k, time.time()), p2, 0.1, 0.0)
            tg.ingest_beacons([("k", b, t)])
        heard = {2} if t - heard_at <= period + 1e-9 else set()
        d = math.dist(p2, p1)
        missed += d <= needed and not heard
        wrong += not heard and tg.unheard_bound(t, p1, heard, {2}) > d + 1e-9
        tg.radius = needed * factor + tg.margin
        tg.subscriptions(t, p1)
    return missed, wrong


def test_a_robot_crossing_at_top_speed_is_heard_before_it_can_bound_the_cell():
    assert _cross(factor=1.25, window_s=0.25) == (0, 0)
    assert _cross(factor=1.25, window_s=0.25, tile_m=0.5) == (0, 0)
    # Declarations that take longer to reach the publishers (0.8 s) than the margin covers:
    # robot 2 is heard too late (the tiles ahead are declared as the robots close in), and the
    # beacon bound stays sound: the test can tell.
    missed, wrong = _cross(factor=1.0, window_s=0.0, tile_m=0.5, settle_s=0.8)
    assert missed > 0 and wrong == 0


# -- screening -----------------------------------------------------------------------------------

def test_a_state_on_the_wrong_tile_and_bad_beacons_are_rejected_and_counted():
    node = _node(1)
    tg = _gossip(node)
    good = _state(2, (3.5, 4.5))
    key = tg.state_key((3.5, 4.5))
    assert key == f"swarm/{FLEET}/1/state/3_4"
    k2 = keys.state_key(FLEET, 2, (3, 4))
    assert tg.check_tile(k2, node.screen_state(k2, wire.encode(good))) == good
    wrong = keys.state_key(FLEET, 2, (7, 7))  # a robot hiding from the tiles near its point
    assert tg.check_tile(wrong, node.screen_state(wrong, wire.encode(good))) is None
    assert node.rejections.counts["bad_tile"] == 1
    odd = f"swarm/{FLEET}/2/state/03_4"
    assert node.screen_state(odd, wire.encode(good)) is None
    assert node.rejections.counts["bad_key"] == 1

    now = time.time()
    bkey = keys.topic(FLEET, 2, "beacon")

    def beacon(robot=2, point=(3.0, 3.0), radius=0.1, weight=0.0, seq=0):
        return wire.encode(wire.Beacon(wire.Header(robot, 7, seq, now), point, radius, weight))

    assert tg.screen_beacon(bkey, b"\xc1garbage", now) is None
    assert tg.screen_beacon(bkey, beacon(robot=3), now) is None  # another robot's key
    assert tg.screen_beacon(bkey, beacon(radius=50.0), now) is None
    assert tg.screen_beacon(bkey, beacon(point=(500.0, 3.0)), now) is None
    assert tg.screen_beacon(bkey, beacon(weight=1e9), now) is None
    assert tg.screen_beacon(f"swarm/{FLEET}/02/beacon", beacon(), now) is None
    assert tg.screen_beacon(keys.topic(FLEET, 99, "beacon"), beacon(robot=99), now) is None
    ok = tg.screen_beacon(bkey, beacon(seq=5), now)
    assert isinstance(ok, wire.Beacon)
    tg.ingest_beacons([(bkey, ok, 1.0)])
    tg.ingest_beacons([(bkey, tg.screen_beacon(bkey, beacon(seq=4), now), 1.1)])  # a replay
    c = node.rejections.counts
    assert c["beacon_msgpack"] == 1 and c["beacon_id_mismatch"] == 1
    assert c["beacon_radius"] == 1 and c["beacon_outside_workspace"] == 1
    assert c["beacon_weight_bound"] == 1 and c["beacon_bad_key"] == 1
    assert c["beacon_unknown_id"] == 1 and c["beacon_replay"] == 1
    assert tg.stats.beacons_accepted == 1 and tg.beacons[2].beacon.header.seq == 5


def test_a_robot_that_dies_inside_a_tile_is_dropped():
    node = _node(1)
    tg = _gossip(node)
    k2 = keys.state_key(FLEET, 2, (3, 4))
    node.ingest_gossip([(k2, wire.encode(_state(2, (3.5, 4.5))), 1.0)])
    tg.ingest_beacons([("b", wire.Beacon(wire.Header(2, 7, 0, time.time()), (3.5, 4.5), 0.1,
                                         0.0), 1.0)])
    assert [nb.id for nb in node.peers.fresh(1.2)] == [2]
    # Not heard, alive, 0.5 m away: a step needing more than that is not certified.
    assert tg.unheard_bound(1.2, (3.0, 4.5), set(), {2}) < 1.0
    node.peer_gone(2, 1.3)  # its liveliness token went (what the runtime does)
    tg.robot_gone(2)
    assert node.peers.fresh(1.4) == []
    assert tg.unheard_bound(1.4, (3.0, 4.5), set(), set()) == math.inf


def _ring_step(agent: Agent):
    """The agent's first step at (9.9, 10) among six robots on a 2 m ring about (10, 10)."""
    st = agent.initial_state(0.0)
    ring = [Neighbour(j, (10 + 2 * math.cos(a), 10 + 2 * math.sin(a)), 0.1, 0.0, 0.0, 0.0, ())
            for j, a in zip(range(2, 8), np.linspace(0, 2 * math.pi, 6, endpoint=False))]
    return st, ring, agent.step(st, (9.9, 10.0, 0.0), (0.0, 0.0), 0.1, ring, 0.0)


def test_the_certificate_of_a_step_counts_an_unheard_neighbour():
    node = _node(1)
    tg = _gossip(node)
    agent = node.agent
    st, ring, res = _ring_step(agent)
    tg.subscriptions(-10.0, (10.0, 10.0))  # ALL, settled
    cert = tg.certify_step(st, res, ring, 0.1, 0.0, alive=set(range(2, 8)))
    assert cert.certified and tg.stats.uncertified_steps == 0
    assert math.isfinite(tg.radius) and tg.radius > cert.needed
    # The same step with robot 8, 1 m away, alive, beaconed and not heard: not certified.
    tg2 = _gossip(node)
    tg2.subscriptions(-10.0, (10.0, 10.0))
    tg2.subs.declared = {}  # nothing subscribed
    tg2.ingest_beacons([("b", wire.Beacon(wire.Header(8, 7, 0, time.time()), (11.0, 10.0), 0.1,
                                          0.0), 0.0)])
    cert2 = tg2.certify_step(st, res, ring, 0.1, 0.0, alive=set(range(2, 9)))
    assert not cert2.certified and tg2.stats.uncertified_steps == 1


# -- Zenoh ---------------------------------------------------------------------------------------

def test_zenoh_routes_by_tile_and_a_dead_publisher_is_seen_gone():
    (port,) = free_ports(1)
    listen = ZenohSettings(listen=tuple(endpoints([port])))
    pub_bus = Bus.open(listen)
    sub_bus = Bus.open(ZenohSettings(connect=tuple(endpoints([port]))))
    try:
        inbox, live = Inbox(), Liveliness()
        sub = sub_bus.subscribe(keys.tile_states(FLEET, (1, 1)), inbox)
        sub_bus.watch(keys.every_alive(FLEET, "agent"), live)
        pub_bus.token(keys.alive(FLEET, 2, "agent"))
        assert wait_for(lambda: live.is_alive(keys.alive(FLEET, 2, "agent")), 5.0)
        got: set[str] = set()

        def publish_until_heard() -> bool:
            pub_bus.put(keys.state_key(FLEET, 2, (1, 1)), b"near")
            pub_bus.put(keys.state_key(FLEET, 2, (5, 5)), b"far")
            got.update(k for k, _, _ in inbox.take())
            return keys.state_key(FLEET, 2, (1, 1)) in got

        assert wait_for(publish_until_heard, 5.0)
        assert got == {keys.state_key(FLEET, 2, (1, 1))}  # the far tile is not routed here
        sub_bus.unsubscribe(sub)
        time.sleep(0.2)
        inbox.take()
        for _ in range(10):
            pub_bus.put(keys.state_key(FLEET, 2, (1, 1)), b"near")
            time.sleep(0.01)
        time.sleep(0.2)
        assert inbox.take() == []
        pub_bus.close()  # the robot dies: its token goes
        assert wait_for(lambda: live.gone_since(keys.alive(FLEET, 2, "agent")) is not None, 5.0)
    finally:
        pub_bus.close()
        sub_bus.close()


# -- configuration and a fleet -------------------------------------------------------------------

def test_the_agent_config_takes_gossip_and_tile_m():
    from swarm.config import AgentConfigError, parse_agent_config

    base = {"fleet": "lab", "robot": 1, "scenario": "paper-15"}
    assert parse_agent_config(base).gossip == "all"
    cfg = parse_agent_config({**base, "gossip": "local", "tile_m": 2.0})
    assert (cfg.gossip, cfg.tile_m) == ("local", 2.0)
    with pytest.raises(AgentConfigError, match="gossip"):
        parse_agent_config({**base, "gossip": "some"})
    with pytest.raises(AgentConfigError, match="tile_m"):
        parse_agent_config({**base, "tile_m": 0.0})


@pytest.mark.slow  # two 15-process fleets, about 100 s on 2 cores
def test_a_short_fleet_with_local_gossip_is_certified_and_hears_less(tmp_path):
    """paper-15 as 15 agent processes for 10 s of scenario time, local against all-to-all
    gossip: no step uncertified, fewer deliveries per agent-second, every process ended. At a
    quarter of real time: on this shared 2-core machine the world is starved at full speed,
    neighbours go stale and cells jump (what the certificate then holds, correctly)."""
    from simworld.fleet.launcher import Fleet
    from swarm.mission import load_scenario

    sc = load_scenario("paper-15")
    out = {}
    for gossip in ("all", "local"):
        fleet = Fleet(sc, "paper-15", tmp_path / gossip, duration_s=10.0, time_scale=0.25, figures=False,
                      mcap=False, gossip=gossip)
        out[gossip] = fleet.run()
        assert all(c.popen.poll() is not None for c in fleet.children)
        assert out[gossip]["fleet"]["crashes"] == 0
    local, every = out["local"], out["all"]
    assert local["gossip"] == "local" and every["gossip"] == "all"
    assert local["uncertified_steps"] == 0
    assert local["fleet"]["deliveries_per_agent_s"] < every["fleet"]["deliveries_per_agent_s"]
    assert local["fleet"]["beacons_per_agent_s"] > 5.0  # 14 peers at about 1 Hz
    agents = local["fleet"]["agents"].values()
    assert all(a.get("rej_bad_tile", 0) == 0 for a in agents)
    assert sum(int(a["tile_declares"]) for a in agents) > 15


# -- the range-limited radio ---------------------------------------------------------------------

def test_a_range_limited_radio_drops_gossip_from_beyond_its_range_and_caps_the_certificate():
    from swarm.impairment import Impairment, NetworkSpec
    from swarm.mission.faults import parse_network
    from swarm.runtime import network_delays
    from swarm.validation import ScenarioError

    assert parse_network({"range_m": 3.0}).range_m == 3.0
    with pytest.raises(ScenarioError, match="network.range_m"):
        parse_network({"range_m": -1.0})
    imp = Impairment(NetworkSpec(range_m=3.0), seed=1, receiver=1)
    assert not imp.spec.is_clean
    gossip, _ = network_delays(imp, 1, lambda: (0.0, 0.0))
    near, far = _state(2, (2.0, 2.0)), _state(2, (3.0, 1.0))
    assert gossip(keys.state_key(FLEET, 2, (2, 2)), wire.encode(near), 0.0) == [0.0]
    assert gossip(keys.state_key(FLEET, 2, (3, 1)), wire.encode(far), 0.0) == []
    beacon = wire.Beacon(wire.Header(2, 7, 0, time.time()), (0.0, 3.5), 0.1, 0.0)
    assert gossip(keys.topic(FLEET, 2, "beacon"), wire.encode(beacon), 0.0) == []
    assert gossip(keys.state_key(FLEET, 2, (0, 0)), b"garbage", 0.0) == [0.0]  # the screen's
    assert imp.out_of_range == 2 and imp.dropped == 2
    # With the range known, a robot not heard may be just beyond it whatever the tiles.
    node = _node(1)
    tg = TileGossip(FLEET, node.agent, node.bounds, node.rejections, GossipParams(), range_m=3.0)
    tg.subscriptions(-10.0, (10.0, 10.0))  # ALL, settled
    # (less how far two robots close within the staleness window)
    assert tg.unheard_bound(0.0, (10.0, 10.0), set(), {2}) == pytest.approx(3.0 - tg.margin)
    assert 0.0 < tg.margin < 1.0
    assert tg.unheard_bound(0.0, (10.0, 10.0), {2}, {2}) == math.inf


def test_a_silent_bounding_neighbour_widens_the_subscription_before_it_times_out():
    """A partitioned (or frozen) neighbour stops sending but stays alive; when it times out the
    cell grows at once, and a subscription that widened only then would leave steps
    uncertified while its tiles settle. Past half the timeout the radius already covers what
    the cell will need without it."""
    node = _node(1)
    agent = node.agent
    st, ring, res = _ring_step(agent)
    assert set(res.state.cell_neighbours) == set(range(2, 8))
    fresh_tg, silent_tg = _gossip(node), _gossip(node)
    for tg in (fresh_tg, silent_tg):
        tg.subscriptions(-10.0, (10.0, 10.0))
    fresh_tg.certify_step(st, res, ring, 0.1, 0.1, alive=set(range(2, 8)))
    # robots 2 and 3 silent for 0.6 s of the 1 s timeout; the others fresh
    aged = [Neighbour(nb.id, nb.position, nb.radius, nb.weight, nb.delta,
                      0.0 if nb.id in (2, 3) else 0.55, ()) for nb in ring]
    silent_tg.certify_step(st, res, aged, 0.1, 0.6, alive=set(range(2, 8)))
    assert silent_tg.radius > fresh_tg.radius + 1.0
    # what it covers is what the cell without 2 and 3 needs
    without = agent.step(st, (9.9, 10.0, 0.0), (0.0, 0.0), 0.1,
                         [nb for nb in ring if nb.id not in (2, 3)], 0.0)
    bounds = silent_tg.fleet_bounds(0.6, ring, 0.1, 0.0)
    from swarm.geometry import cell_locality_radius
    need = cell_locality_radius(without.cell, 0.1, bounds.r_max, bounds.w_max)
    assert silent_tg.radius >= need * silent_tg.params.factor


def test_a_beacon_heavier_than_the_last_step_assumed_widens_the_subscription():
    """The agents' side of ``Foresight.beyond``: a fresh beacon whose weight exceeds the bound
    the last step's want assumed widens the wanted tiles by sqrt(w_j - w_max) times the factor;
    within the bounds it changes nothing."""
    node = _node(1)
    tg = _gossip(node)
    agent = node.agent
    st, ring, res = _ring_step(agent)
    tg.subscriptions(-10.0, (10.0, 10.0))
    tg.certify_step(st, res, ring, 0.1, 0.0, alive=set(range(2, 8)))
    assert tg.foresight.assumed is not None and tg.foresight.assumed.w_max == 0.0
    assert tg.foresight.beyond(0.1, 0.0) == 0.0
    tg.ingest_beacons([("b", wire.Beacon(wire.Header(9, 7, 0, time.time()), (16.0, 10.0), 0.1,
                                         4.0), 0.0)])
    grown = tg.foresight.beyond(0.1, 4.0)
    assert grown == pytest.approx(tg.params.factor * 2.0)
    calls = []
    orig = tg.subs.update
    tg.subs.update = lambda now, point, radius: calls.append(radius) or orig(now, point, radius)
    tg.subscriptions(0.1, (10.0, 10.0))
    assert calls == [pytest.approx(tg.radius + grown)]
