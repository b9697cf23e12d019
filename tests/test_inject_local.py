"""The fault injectors with local gossip (simworld.fleet.inject.LocalRoutes) and the suite's
``gossip`` switch: every injected state goes where local agents listen (the tile of the point it
claims, the tile of the robot it names, and a beacon twin on that robot's beacon key), and the
agents' screens reject those messages (counted)."""

from __future__ import annotations

import logging
import math
import time

import pytest

from simworld.experiments.criteria import judge
from simworld.experiments.suite import SuiteError, expand, load_suite, parse_suite
from simworld.fleet.inject import (
    LocalRoutes,
    beacon_twin,
    claimed_point,
    hostile_messages,
)
from swarm import keys, wire
from swarm.agent import Agent, AgentParams
from swarm.geometry import Workspace
from swarm.gossip import GossipParams, TileGossip
from swarm.mission.faults import HostileOptions
from swarm.plausibility import PeerBounds
from swarm.ratelog import RejectionLog

FLEET = "inj"
ROBOTS = [1, 2, 3, 4]


def _routes(mode: str, target: int | None, n: int, points, **kw) -> list[list]:
    routes = LocalRoutes(FLEET, 1.0)
    gen = hostile_messages(mode, FLEET, ROBOTS, target, 3, clock=lambda: 1e9, **kw)
    return [routes.keys(routes.prepare(next(gen)), points, target) for _ in range(n)]


def test_every_state_goes_to_tiles_and_a_beacon_twin():
    points = {2: (3.5, 1.2), 3: (0.4, 2.9)}
    for mode, target in (("spoof", 2), ("nan", 2), ("flood", None)):
        for out in _routes(mode, target, 200, points):
            plain = [m for m in out if m.key.endswith("/cmd")]
            if plain:  # the flood's commands stay on the command keys
                assert len(out) == 1
                continue
            tiled = [m for m in out if keys.state_tile(m.key) is not None]
            beacons = [m for m in out if m.key.endswith("/beacon")]
            assert tiled and len(beacons) == 1 and len(tiled) + 1 == len(out), out
            robot = keys.parse(beacons[0].key)[1]
            # every tiled key names the same robot as the beacon and is a tile some agent near
            # that robot (or near the claimed point) subscribes to
            assert {keys.parse(m.key)[1] for m in tiled} == {robot}
            want = set()
            point = claimed_point(tiled[0].payload)
            if point is not None:
                want.add((math.floor(point[0]), math.floor(point[1])))
            near = points.get(robot, points.get(target)) if target is not None else \
                points.get(robot)
            if near is not None:  # the named robot's tile, else the target's (a phantom's)
                want.add((math.floor(near[0]), math.floor(near[1])))
            if not want:
                want.add((1, 1))  # DEFAULT_POINT's tile
            assert {keys.state_tile(m.key) for m in tiled} == want


def test_beacon_twins_carry_the_states_header_and_values():
    gen = hostile_messages("spoof", FLEET, ROBOTS, 2, 1, clock=lambda: 1e9)
    msg = next(gen)
    state = wire.decode(msg.payload, "state")
    beacon = wire.decode(beacon_twin(msg.payload), "beacon")
    assert (beacon.header, beacon.point, beacon.radius, beacon.weight) == \
        (state.header, state.point, state.radius, state.weight)
    assert beacon_twin(b"\x00garbage") == b"\x00garbage"


def test_odd_keys_keep_their_digits_on_tiles_and_beacons():
    opts = HostileOptions("stranger", None, 1.0, ("odd_keys",))
    out = _routes("hostile", 2, 3, {2: (2.5, 2.5)}, options=opts, per_attack=3)
    for msgs in out:
        assert all(keys.parse(m.key) is None for m in msgs)  # still not a robot id
        assert any(m.key.endswith("/state/2_2") or m.key.endswith("/state/3_2")
                   for m in msgs), msgs
        assert msgs[-1].key.endswith("/beacon")


def test_local_agents_reject_and_count_the_injected_beacons():
    ws = Workspace([[0, 0], [4, 0], [4, 4], [0, 4]])
    agent = Agent(1, AgentParams(period_s=0.05), ws)
    rej = RejectionLog(logging.getLogger("test-inject-local"))
    bounds = PeerBounds.for_agent(agent, ids=ROBOTS, radii=[0.1] * 4)
    tg = TileGossip(FLEET, agent, bounds, rej, GossipParams())
    now = time.time()
    seen = 0
    for mode in ("spoof", "nan", "flood"):
        routes = LocalRoutes(FLEET, 1.0)
        gen = hostile_messages(mode, FLEET, ROBOTS, 2 if mode != "flood" else None, 5,
                               clock=lambda: now)
        for _ in range(60):
            for m in routes.keys(routes.prepare(next(gen)), {2: (1.5, 1.5)}):
                if m.key.endswith("/beacon"):
                    seen += 1
                    got = tg.screen_beacon(m.key, m.payload, now)
                    if mode != "spoof" or got is None:
                        assert got is None, (mode, m)
    counted = {k: v for k, v in rej.counts.items() if k.startswith("beacon_")}
    assert seen > 100 and sum(counted.values()) > 100, counted


def test_suite_gossip_switch():
    s = load_suite("local")
    assert s.gossip == "local"
    kinds = {r.kind for r in expand(s)}
    assert {"kill", "partition", "latency", "loss", "flood", "spoof"} <= kinds
    assert load_suite("full").gossip == "all"
    base = {"name": "x", "cases": [{"name": "k", "kind": "kill"}]}
    with pytest.raises(SuiteError, match="gossip"):
        parse_suite({**base, "gossip": "some"})


def test_local_runs_are_judged_on_the_certificate_and_on_what_agents_rejected():
    run = next(r for r in expand(load_suite("local")) if r.kind == "flood")
    m = {"crashes": 0, "moved_after_watchdog": 0, "max_speed_m_s": 0.1, "v_max_m_s": 0.65,
         "messages_rejected": 10, "injector_rate_per_s": 1e4, "cost_ratio": 1.0,
         "gossip": "local", "uncertified_steps": 0, "agent_rejections": 5}
    checks = {c["check"]: c["ok"] for c in judge(run, m, None)}
    assert checks["uncertified_steps = 0"] and checks["agent_rejections > 0"]
    bad = {c["check"]: c["ok"] for c in judge(run, {**m, "uncertified_steps": 2,
                                                    "agent_rejections": 0}, None)}
    assert not bad["uncertified_steps = 0"] and not bad["agent_rejections > 0"]
    # all-to-all runs are judged as before
    assert "uncertified_steps = 0" not in {c["check"] for c in judge(run, {**m, "gossip": "all"},
                                                                       None)}


def test_the_injector_follows_other_sessions_states_not_its_own_puts():
    from procs import wait_for

    from simworld.fleet.inject import _watch_remote
    from swarm.transport import Bus, Inbox, ZenohSettings, endpoints, free_ports

    (port,) = free_ports(1)
    mine = Bus.open(ZenohSettings(listen=tuple(endpoints([port]))))
    robot = Bus.open(ZenohSettings(connect=tuple(endpoints([port]))))
    try:
        inbox = Inbox()
        _watch_remote(mine, keys.every(FLEET, "state"), inbox)
        key = keys.state_key(FLEET, 2, (3, 1))
        got: list[bytes] = []

        def heard() -> bool:
            robot.put(key, b"genuine")
            mine.put(key, b"own")
            got.extend(p for _, p, _ in inbox.take())
            return b"genuine" in got
        assert wait_for(heard, 5.0)
        assert b"own" not in got
    finally:
        robot.close()
        mine.close()
