"""What the agents of one host share when they screen peers' states (``swarm.host``): the
receiver-independent bounds (``plausibility.StaticMemo``), the decode memo and the key parses.
Every rejection is still counted on every receiving agent, and what depends on the receiver (its
own weight and delta, its bounds) is still decided per agent. Also the host's CPU accounting
(``swarm.cpu``)."""

import math
import time
from dataclasses import replace

import numpy as np
import pytest

from swarm import keys, wire
from swarm.agent import Agent
from swarm.cpu import PHASES, PhaseCpu, merge_reports
from swarm.mission.build import agent_params_of, workspace_of
from swarm.mission.scenario import load_scenario
from swarm.node import AgentNode
from swarm.plausibility import PeerBounds, StaticMemo, state_rejection

FLEET = "t"
SC = load_scenario("paper-15")  # 10 x 10 m, robots 1-15 of radius 0.1 m


def _agent(robot):
    return Agent(robot, agent_params_of(SC), workspace_of(SC))


def _node(robot, *, initial_weight=0.0, r_max=None):
    a = _agent(robot)
    bounds = PeerBounds.for_scenario(SC, a, r_max=r_max, initial_weight=initial_weight)
    return AgentNode(FLEET, a, neighbour_timeout_s=1.0, pose_timeout_s=0.5, epoch_ns=robot,
                     wall_clock=time.time, wall_of=lambda t: time.time(),
                     initial_weight=initial_weight, bounds=bounds)


def _state(robot=2, *, seq=0, point=(6.0, 6.0), radius=0.1, weight=0.0, k_hat=(1.0, 1.0),
           delta=None, neighbours=(), target=None, area=1.0, mass=1.0, cost=0.0):
    delta = weight - math.hypot(*k_hat) if delta is None else delta
    return wire.State(wire.Header(robot, 9, seq, time.time()), point, radius, weight, delta,
                      tuple(neighbours), point if target is None else target, k_hat, area,
                      mass, cost)


@pytest.fixture
def decode_memo():
    """The host's decode memo, for this test only (it is process-wide)."""
    wire.enable_decode_memo()
    try:
        yield
    finally:
        wire._memo = None


def _host(*nodes):
    memo = StaticMemo()
    for n in nodes:
        n.share_screen(memo)
    return memo


def test_the_shared_bounds_give_the_reason_state_rejection_gives():
    """Random states breaking any set of bounds at once (so the order of the reasons matters),
    against random own weights and deltas: the memo's path names the same reason as
    ``state_rejection`` for every one, and again from the memo."""
    rng = np.random.default_rng(14)
    node = _node(1)
    memo = _host(node)
    b = node.bounds
    reasons = set()
    for i in range(3000):
        def pick(good, bad):
            return bad if rng.random() < 0.15 else good
        k_hat = pick((1.0, 1.0), (2000.0, 1.0))
        weight = pick(float(rng.normal(0, 3)), b.weight_span * 2)
        s = _state(rid := int(pick(2, 99)), seq=i, point=pick((5.0, 5.0), (50.0, 5.0)),
                   radius=pick(0.1, 0.5), weight=weight, k_hat=k_hat,
                   delta=pick(weight - math.hypot(*k_hat), weight + 3.0),
                   neighbours=pick((3, 4), (rid, rid)), area=pick(1.0, 1e4))
        w_ref = float(rng.normal(0, 0.6 * b.weight_span))  # the receiver's own weight
        node.state = replace(node.state, weight=replace(node.state.weight, w=w_ref))
        want = state_rejection(s, b, w_ref, node._own_delta())
        reasons.add(want)
        assert node.implausible(s) == want
        assert node.implausible(s) == want  # the second time from the memo
    assert memo.hits >= 3000 and memo.misses == 3000
    assert reasons >= {None, "unknown_id", "radius", "outside_workspace", "gain_bound",
                       "delta_mismatch", "weight_bound", "diagnostics", "neighbour_list"}


def test_a_rejected_state_is_counted_on_every_receiving_agent(decode_memo):
    """One implausible payload screened by three agents of a host: each rejects it and counts
    it under its reason; the bounds were computed once."""
    nodes = [_node(r) for r in (1, 3, 4)]
    memo = _host(*nodes)
    key = keys.topic(FLEET, 2, "state")
    payload = wire.encode(_state(radius=0.5))  # r_max of paper-15 is 0.1 m
    for n in nodes:
        assert n.screen_state(key, payload) is None
        assert dict(n.rejections.counts) == {"radius": 1}
    assert (memo.misses, memo.hits) == (1, 2)
    # The same payload again (a replay through a second subscription): counted again, each.
    for n in nodes:
        n.ingest_gossip([(key, payload, 0.0)])
        assert dict(n.rejections.counts) == {"radius": 2}
        assert n.peers.fresh(0.0) == []


def test_a_state_plausible_for_one_agent_is_rejected_by_another_whose_own_weight_differs(
        decode_memo):
    """The weight bound is around the receiver's own weight: the same state is a neighbour of
    one agent and rejected by the other, whichever screens it first."""
    for order in ((0, 1), (1, 0)):
        near = _node(1)
        b = near.bounds
        far = _node(3, initial_weight=b.weight_span + 10.0)
        _host(near, far)
        key = keys.topic(FLEET, 2, "state")
        payload = wire.encode(_state(weight=0.0))
        nodes = (near, far)
        got = {}
        for k in order:
            got[k] = nodes[k].screen_state(key, payload)
        assert isinstance(got[0], wire.State) and got[1] is None
        assert dict(near.rejections.counts) == {}
        assert dict(far.rejections.counts) == {"weight_bound": 1}


def test_agents_with_other_bounds_do_not_share_a_verdict(decode_memo):
    """Two agents whose configured radius bounds differ: a radius of 0.3 m is plausible for the
    one with r_max 0.5 m and not for the other (0.1 m), in either order; agents with equal
    bounds share one bounds object."""
    for order in ((0, 1), (1, 0)):
        wide, narrow, narrow2 = _node(1, r_max=0.5), _node(3), _node(4)
        memo = _host(wide, narrow, narrow2)
        assert narrow.bounds is narrow2.bounds and wide.bounds is not narrow.bounds
        key = keys.topic(FLEET, 2, "state")
        payload = wire.encode(_state(radius=0.3))
        nodes = (wide, narrow)
        got = {k: nodes[k].screen_state(key, payload) for k in order}
        assert isinstance(got[0], wire.State) and got[1] is None
        assert dict(narrow.rejections.counts) == {"radius": 1}
        assert narrow2.screen_state(key, payload) is None
        assert dict(narrow2.rejections.counts) == {"radius": 1}
        assert memo.misses == 2  # one per distinct bounds


def test_the_memo_is_bounded_and_never_confuses_two_states():
    node = _node(1)
    memo = StaticMemo(size=8)
    node.share_screen(memo)
    good = [_state(seq=i) for i in range(20)]
    bad = [_state(seq=i, radius=0.5) for i in range(20)]
    for g, x in zip(good, bad):
        assert node.implausible(g) is None and node.implausible(x) == "radius"
    assert len(memo._entries) <= 8
    for g, x in zip(good, bad):  # evicted or not, the verdicts stay
        assert node.implausible(g) is None and node.implausible(x) == "radius"


def test_key_parses_are_memoised_but_long_keys_are_not_kept():
    key = keys.state_key("f", 7, (3, -2))
    assert keys.parse(key) == ("f", 7, "state") and keys.state_tile(key) == (3, -2)
    long = "swarm/f/7/state/" + "1" * 500
    before = keys._parse.cache_info().currsize
    assert keys.parse(long) is None and keys.state_tile(long) is None
    assert keys._parse.cache_info().currsize == before  # not remembered
    for bad in ("swarm/t/³/state", "swarm/t/03/state", "swarm/t\n/3/state", "x", 3, None):
        assert keys.parse(bad) is None


def test_the_cpu_accounting_splits_by_phase_and_merges_hosts():
    cpu = PhaseCpu(every=1)
    cpu.start()
    t_end = time.thread_time() + 0.02
    while time.thread_time() < t_end:  # work charged to "step"
        pass
    cpu.lap("step")
    cpu.count(True)
    cpu.count(False)
    time.sleep(0.05)  # a wait is no CPU
    cpu.lap("publish")
    r = cpu.report()
    assert r["agent_steps"] == 1 and r["periods"] == 2
    assert set(r["cpu_s"]) == set(PHASES)
    assert r["cpu_s"]["step"] >= 0.015 and r["cpu_s"]["publish"] < 0.01
    per = r["ms_per_agent_step"]
    assert per["total"] == pytest.approx(sum(per[p] for p in PHASES), abs=1e-3)
    sampled = PhaseCpu(every=4)  # one period in four is timed; every one is counted
    for _ in range(8):
        sampled.start()
        sampled.lap("step")
        sampled.count(True)
    assert (sampled.steps, sampled.timed_steps) == (8, 2)
    m = merge_reports([r, r])
    assert m["hosts"] == 2 and m["agent_steps"] == 2
    assert m["ms_per_agent_step"]["step"] == pytest.approx(per["step"], rel=1e-3)
    assert merge_reports([]) is None


@pytest.mark.parametrize("fields, reason", [
    # The documented order of ``state_rejection``: unknown_id, radius, outside_workspace,
    # gain_bound, delta_mismatch, weight_bound, delta_bound, diagnostics, neighbour_list. Pairs
    # across the split (receiver-independent before, the own weight, receiver-independent after).
    (dict(radius=0.5, weight=1e9, k_hat=(0.0, 0.0)), "radius"),
    (dict(weight=1e9, delta=0.0, k_hat=(0.0, 0.0)), "delta_mismatch"),
    (dict(weight=1e9, k_hat=(0.0, 0.0), area=1e4), "weight_bound"),
    (dict(weight=1e9, k_hat=(0.0, 0.0), neighbours=(3, 3)), "weight_bound"),
    (dict(area=1e4, neighbours=(3, 3)), "diagnostics"),
    (dict(neighbours=(3, 3)), "neighbour_list"),
])
def test_a_state_breaking_two_bounds_is_rejected_for_the_first_in_order(fields, reason):
    node = _node(1)
    assert node.implausible(_state(**fields)) == reason  # computed alone
    _host(node)
    assert node.implausible(_state(**fields)) == reason  # through the memo


def test_the_rows_of_a_step_are_those_of_its_parts_bit_for_bit():
    """``filter_rows`` makes each fresh peer's rows in one pass (``_fresh_rows``): the same
    values, to the bit, as ``bounded_neighbours`` then ``_aged`` then ``_travelled`` give, for
    peers with and without speed promises, clamped and rate-limited exchanges and latencies."""
    rng = np.random.default_rng(7)
    node = _node(1)
    now = 0.0
    for step in range(30):
        now = 0.05 * step
        items = []
        for j in range(2, 16):
            w = float(rng.normal(0, 2)) if j % 4 else 50.0 * (step % 3)  # some far: clamped
            k = (float(rng.uniform(0.5, 5)), float(rng.uniform(0.5, 5)))
            s = wire.State(wire.Header(j, 9, step, time.time() - float(rng.uniform(0, 0.3))),
                           (float(rng.uniform(0, 10)), float(rng.uniform(0, 10))), 0.1, w,
                           w - math.hypot(*k), (1,), (5.0, 5.0), k, 1.0, 1.0, 0.0,
                           speed_bound=float(rng.uniform(0, 1)), accel_bound=0.3)
            if rng.random() < 0.8:
                items.append((keys.topic(FLEET, j, "state"), wire.encode(s),
                              now - float(rng.uniform(0, 0.04))))
        node.ingest_gossip(items)
        if step == 10:
            node._promised.pop(5, None)  # a peer without a promise: travel at v_top
        delay = float(rng.uniform(0, 0.2))
        clamped = node.limiter.clamped
        fresh, rows, left = node.filter_rows(now, delay)
        node.limiter.clamped = clamped
        want_fresh = [node._aged(nb, now)
                      for nb in node.bounded_neighbours(node.peers.fresh(now))]
        promised = node._promised.get
        want = [node._travelled(nb, now, delay, promised(nb.id)) for nb in want_fresh]
        n = len(want_fresh)
        assert fresh[:n] == want_fresh and rows[:n] == [r for r, _ in want]
        assert left >= max((x for _, x in want), default=0.0)
    assert node.limiter.clamped > 0 and node.limiter.rate_limited > 0
