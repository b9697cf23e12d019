"""Speed commitments (issue 15): the promise a state carries (speed_bound, accel_bound), its
validation on the wire, the cap that keeps it, the disk a receiver grows by it, and a swap under
200 ms latency on every link that completes (swarm.safety, swarm.wire, swarm.node)."""

from __future__ import annotations

import math
import time
from dataclasses import replace

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from node_fleet import run_fleet

from swarm import keys, wire
from swarm.agent import Agent
from swarm.mission.build import agent_params_of, workspace_of
from swarm.mission.scenario import SafetySpec, load_scenario, parse_safety
from swarm.node import AgentNode
from swarm.safety import (
    PACE_FLOOR,
    SafetyParams,
    SpeedCommitment,
    committed_travel,
    delay_pace,
    top_speed,
)
from swarm.validation import ConfigError

FLEET = "t"
V_TOP = top_speed(0.65, math.pi, 0.1)
H = wire.Header(2, 9, 5, 1765700000.25)
STATE = wire.State(H, (6.0, 6.0), 0.1, 0.0, -math.sqrt(2.0), (), (6.0, 6.0), (1.0, 1.0), 1.0,
                   1.0, 0.0, 0.3, 0.5)


def test_a_promise_round_trips_and_a_state_without_one_promises_nothing():
    assert wire.decode(wire.encode(STATE), "state", 2) == STATE
    plain = wire.State(H, (6.0, 6.0), 0.1, 0.0, 0.0, (), (6.0, 6.0), (1.0, 1.0), 1.0, 1.0, 0.0)
    assert (plain.speed_bound, plain.accel_bound) == (wire.MAX_SPEED_BOUND,
                                                       wire.MAX_ACCEL_BOUND)
    # ... which a receiver reads as the top speed
    assert committed_travel(0.4, plain.speed_bound, plain.accel_bound, V_TOP) == \
        pytest.approx(V_TOP * 0.4)


@pytest.mark.parametrize("field, value", [
    ("speed_bound", float("nan")), ("speed_bound", float("inf")), ("speed_bound", -0.01),
    ("speed_bound", wire.MAX_SPEED_BOUND * 1.01), ("speed_bound", 1e300), ("speed_bound", "0.3"),
    ("speed_bound", None), ("accel_bound", float("nan")), ("accel_bound", -1.0),
    ("accel_bound", wire.MAX_ACCEL_BOUND + 1.0), ("accel_bound", True),
])
def test_a_bad_promise_is_rejected_as_commitment_and_counted(field, value):
    payload = msgpack.packb(wire.to_dict(STATE) | {field: value}, use_bin_type=True)
    with pytest.raises(wire.WireError) as exc:
        wire.decode(payload, "state", 2)
    assert exc.value.reason == "commitment" and field in str(exc.value)
    with pytest.raises(wire.WireError):
        wire.encode(replace(STATE, **{field: value}))
    node = _node(1)
    res = node.tick(0.0, gossip=[(keys.topic(FLEET, 2, "state"), payload, 0.0)],
                    poses=[_pose(1, 2.0, 2.0, 0, time.time())])
    assert res.stepped and node.peers.fresh(0.0) == []
    assert node.rejections.counts == {"commitment": 1}
    assert node.status_values()["rej_commitment"] == 1
    # the limits themselves are valid
    ok = replace(STATE, speed_bound=wire.MAX_SPEED_BOUND, accel_bound=0.0)
    assert wire.decode(wire.encode(ok), "state", 2) == ok


def test_a_state_missing_the_promise_is_rejected():
    d = wire.to_dict(STATE)
    del d["speed_bound"]
    with pytest.raises(wire.WireError) as exc:
        wire.decode(msgpack.packb(d, use_bin_type=True), "state", 2)
    assert exc.value.reason == "fields"


@settings(max_examples=100, deadline=None)
@given(tau=st.floats(0.0, 3.0), speed=st.floats(0.0, 20.0), accel=st.floats(0.0, 100.0))
def test_committed_travel_is_the_integral_of_the_promised_speed(tau, speed, accel):
    got = committed_travel(tau, speed, accel, V_TOP)
    t = np.linspace(0.0, tau, 4001)
    ref = np.trapezoid(np.minimum(V_TOP, speed + accel * t), t) if tau > 0 else 0.0
    assert got == pytest.approx(ref, abs=1e-4)
    assert 0.0 <= got <= V_TOP * tau + 1e-12
    assert committed_travel(tau, V_TOP, accel, V_TOP) == pytest.approx(V_TOP * tau)


@settings(max_examples=100, deadline=None)
@given(wanted=st.lists(st.floats(0.0, V_TOP), min_size=5, max_size=80),
       accel=st.floats(0.05, 5.0))
def test_the_cap_keeps_every_promise_made(wanted, accel):
    """Commands are the wanted speeds capped; every command after a promise (t_k, s_k) is at
    most s_k + a (t - t_k), and the cap never holds a robot below what it promised."""
    c = SpeedCommitment(accel, V_TOP)
    promises, sent = [], []
    dt = 0.05
    for k, w in enumerate(wanted):
        t = k * dt
        cap = c.cap(t)
        speed = min(w, cap)
        sent.append((t, speed))
        # the fastest running command: this one and the last two (a delay of about a period)
        running = max(s for _, s in sent[-3:])
        promises.append((t, *c.commit(t, running)))
    for tk, sk, a in promises:
        assert a == accel
        for t, s in sent:
            if t > tk:
                assert s <= sk + a * (t - tk) + 1e-12
    assert SpeedCommitment(accel, V_TOP).cap(0.0) == math.inf
    with pytest.raises(ValueError):
        SpeedCommitment(0.0, V_TOP)


def test_the_pace_leaves_half_the_gap_to_the_own_spread():
    others = np.array([[1.0, 0.0], [0.0, 3.0]])
    sigma = np.array([0.1, 0.1])
    gap = 1.0 - (2 * 0.21 + 0.1 + 0.01)
    assert delay_pace((0.0, 0.0), others, sigma, 0.21, 0.01, 0.4) == \
        pytest.approx(0.5 * gap / (2 * 0.4))
    assert delay_pace((0.0, 0.0), others, sigma, 0.21, 0.01, 0.0) == math.inf
    assert delay_pace((0.0, 0.0), np.zeros((0, 2)), np.zeros(0), 0.21, 0.01, 0.4) == math.inf
    assert delay_pace((0.9, 0.0), others, sigma, 0.21, 0.01, 0.4) == PACE_FLOOR  # overlap


def test_accel_is_a_safety_setting_checked_like_the_others():
    assert parse_safety({"accel": 0.5}) == SafetySpec(accel=0.5)
    for bad in (0.0, -1.0, 101.0, float("nan"), "1"):
        with pytest.raises(ConfigError, match="safety.accel"):
            parse_safety({"accel": bad})
        with pytest.raises(ValueError):
            SafetyParams(accel=bad)  # type: ignore[arg-type]


def _node(robot: int, wall0: float | None = None) -> AgentNode:
    sc = load_scenario("paper-15")
    w0 = time.time() if wall0 is None else wall0
    return AgentNode(FLEET, Agent(robot, agent_params_of(sc), workspace_of(sc)),
                     neighbour_timeout_s=1.0, pose_timeout_s=0.5, epoch_ns=1,
                     wall_clock=time.time, wall_of=lambda t: w0 + t)


def _pose(robot, x, y, seq, sent_wall):
    msg = wire.Pose(wire.Header(robot, 5, seq, sent_wall), x, y, 0.0, 0.0, 0.0, 0.02, 0.0, -1)
    return keys.topic(FLEET, robot, "pose"), wire.encode(msg), 0.0


def test_a_neighbour_is_grown_by_its_promise_and_a_claim_by_the_top_speed():
    wall0 = time.time()
    node = _node(1, wall0)
    slow = replace(STATE, header=wire.Header(2, 9, 0, wall0 - 0.3), point=(3.0, 2.0),
                   speed_bound=0.0, accel_bound=1.0)
    node.tick(0.0, gossip=[(keys.topic(FLEET, 2, "state"), wire.encode(slow), 0.0)],
              poses=[_pose(1, 2.0, 2.0, 0, wall0)])
    _, rows, left = node.filter_rows(0.0, 0.2)
    [row] = rows
    # sent 0.3 s ago, the command applies 0.2 s from now: 0.5 s from rest at 1 m/s^2
    assert (0.0 - row.stamp) * node.v_top == pytest.approx(0.5 * 1.0 * 0.5 ** 2)
    assert left == 0.0
    # the same robot with no promise: v_top (age + delay)
    node.ingest_gossip([(keys.topic(FLEET, 2, "state"),
                         wire.encode(replace(slow, header=wire.Header(2, 9, 1, wall0 - 0.3),
                                             speed_bound=wire.MAX_SPEED_BOUND)), 0.0)])
    _, [row], _ = node.filter_rows(0.0, 0.2)
    assert 0.0 - row.stamp == pytest.approx(0.5)
    # an age past the neighbour timeout: the rest is handed back for the own delay term
    _, [row], left = node.filter_rows(0.0, 0.9)
    assert 0.0 - row.stamp <= 1.0 and left == pytest.approx(0.2, abs=1e-6)
    # the promise of a claim known only as an obstacle is not believed
    claim = replace(slow, header=wire.Header(3, 9, 0, wall0 - 0.3))
    node._keep_obstacle(claim, -0.3)
    _, rows, _ = node.filter_rows(0.0, 0.2)
    by_id = {r.id: r for r in rows}
    assert 0.0 - by_id[3].stamp == pytest.approx(0.5)


def test_a_node_keeps_the_promises_of_its_states(monkeypatch):
    """In a delayed swap, every command a node sends after a state is at most that state's
    speed_bound + accel_bound (t - t_state)."""
    promises: dict[int, list[tuple[float, float, float]]] = {}
    commands: dict[int, list[tuple[float, float]]] = {}
    commit, tick = SpeedCommitment.commit, AgentNode.tick

    def record_commit(self, now, speed):
        out = commit(self, now, speed)
        promises.setdefault(id(self), []).append((now, *out))
        return out

    def record_tick(self, now, gossip=(), poses=()):
        res = tick(self, now, gossip, poses)
        if res.stepped and self.last_result is not None:
            commands.setdefault(id(self.commitment), []).append(
                (now, math.hypot(*self.last_result.command.point_velocity)))
        return res

    monkeypatch.setattr(SpeedCommitment, "commit", record_commit)
    monkeypatch.setattr(AgentNode, "tick", record_tick)
    sc = load_scenario("swap-8")
    run_fleet(sc, 0.2, 6.0)
    assert len(commands) == 8
    capped = 0
    for key, sent in commands.items():
        for tk, sk, a in promises[key]:
            assert a == sc.safety.accel
            for t, speed in sent:
                if t > tk + 1e-9:
                    assert speed <= sk + a * (t - tk) + 1e-9
                    capped += speed > sk + 1e-9
    assert capped > 0  # the robots did speed up after some promises


# from the start: slow-marked (10 s; the default suite keeps the safety suite's case, from 3 s)
@pytest.mark.parametrize("lat_from", [pytest.param(0.0, marks=pytest.mark.slow), 3.0])
def test_a_swap_with_every_link_delayed_completes_without_contact(lat_from):
    """swap-8 with 200 ms on every link in the in-process fleet (tests/node_fleet.py), from
    the start or from 3 s (the safety suite's latency case): every P within 5 cm of its goal
    within the scenario's 60 s, and no two bodies ever closer than 2 r_robot."""
    sc = load_scenario("swap-8")
    run = run_fleet(sc, 0.2, sc.duration_s, lat_from=lat_from)
    assert run.contacts == 0 and run.min_distance >= 2 * 0.11
    print(f"completed at {run.completed_at} s, min distance {run.min_distance:.3f} m")
    assert run.completed_at < sc.duration_s, run.goal_errors
    assert sum(n.stats.braked for n in run.nodes) < sum(n.stats.steps for n in run.nodes)
