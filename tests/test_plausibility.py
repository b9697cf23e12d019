"""Plausibility bounds on peers' states (one test per bound: accepted at the edge, rejected just
past it, counted under its reason), the exchange limiter, and the weight law's conservation among
honest robots with and without a hostile neighbour."""

import math
import time

import numpy as np
import pytest

from swarm import keys, wire
from swarm.agent import Agent
from swarm.mission.build import agent_params_of, workspace_of
from swarm.mission.scenario import load_scenario
from swarm.node import AgentNode
from swarm.plausibility import ExchangeLimiter, PeerBounds, state_rejection

FLEET = "t"
SC = load_scenario("paper-15")  # 10 x 10 m, robots 1-15 of radius 0.1 m


def _agent(robot=1, estimator=None):
    params = agent_params_of(SC) if estimator is None else agent_params_of(SC, estimator)
    return Agent(robot, params, workspace_of(SC))


BOUNDS = PeerBounds.for_scenario(SC, _agent())
EPS = 1e-9


def _node(robot=1, *, epoch=1, initial_weight=0.0, bounds=BOUNDS, estimator=None):
    return AgentNode(FLEET, _agent(robot, estimator), neighbour_timeout_s=1.0, pose_timeout_s=0.5,
                     epoch_ns=epoch, wall_clock=time.time, wall_of=lambda t: time.time(),
                     initial_weight=initial_weight, bounds=bounds)


def _state(robot=2, *, seq=0, epoch=9, t=None, point=(6.0, 6.0), radius=0.1, weight=0.0,
           k_hat=(1.0, 1.0), delta=None, neighbours=(), target=None, area=1.0, mass=1.0,
           cost=0.0):
    delta = weight - math.hypot(*k_hat) if delta is None else delta
    return wire.State(wire.Header(robot, epoch, seq, time.time() if t is None else t),
                      point, radius, weight, delta, tuple(neighbours),
                      point if target is None else target, k_hat, area, mass, cost)


def _verdict(msg):
    """The reason a fresh robot-1 node rejects ``msg`` under (None: accepted), and the count."""
    node = _node()
    node.ingest_gossip([(keys.topic(FLEET, msg.header.id, "state"), wire.encode(msg), 0.0)])
    counts = dict(node.rejections.counts)
    assert sum(counts.values()) <= 1
    accepted = [n.id for n in node.peers.fresh(0.0)]
    if not counts:
        assert accepted == [msg.header.id]
        return None
    assert accepted == []
    (reason,) = counts
    return reason


def test_the_bounds_of_paper_15_follow_from_the_mission():
    b = BOUNDS
    rho = SC.params.l + SC.params.r_robot
    assert b.r_max == pytest.approx(0.1) and b.tolerance == pytest.approx(0.1 + rho)
    assert b.reach == pytest.approx(10 * math.sqrt(2) + 2 * b.tolerance)
    assert b.gain_max == pytest.approx(1000.0)  # 1 / theta_floor of the HNN
    assert b.weight_span == pytest.approx(b.reach**2 + math.sqrt(2) * 1000.0)
    assert b.delta_span == pytest.approx(b.weight_span + math.sqrt(2) * 1000.0)
    assert b.exchange == pytest.approx(math.sqrt(2) / 0.3, rel=1e-3)  # |K_hat(0)|
    # One period (0.05 s) of the law with 14 neighbours at most, plus the estimator's jump.
    assert b.exchange_step == pytest.approx(b.exchange * (1 + 0.05 * SC.params.k_w * 14))
    assert b.roster == frozenset(range(1, 16)) and b.max_list == 14
    assert (b.area_max, b.mass_max) == pytest.approx((100.0, 100.0))


def test_a_configured_radius_bound_only_widens_the_scenarios():
    a = _agent()
    assert PeerBounds.for_scenario(SC, a, r_max=0.5).r_max == 0.5
    assert PeerBounds.for_scenario(SC, a, r_max=0.01).r_max == pytest.approx(0.1)
    assert PeerBounds.for_agent(a).r_max == math.inf  # nothing known: no bound
    assert PeerBounds.for_agent(a).tolerance == pytest.approx(a.ws.diameter + 0.21)


def test_a_plausible_state_is_accepted():
    assert _verdict(_state()) is None


@pytest.mark.parametrize("edge, past, reason", [
    # radius <= r_max
    (dict(radius=0.1), dict(radius=0.1 + 1e-6), "radius"),
    # point within the tolerance of S (along each edge)
    (dict(point=(-BOUNDS.tolerance + EPS, 5.0)), dict(point=(-BOUNDS.tolerance - 1e-6, 5.0)),
     "outside_workspace"),
    (dict(point=(5.0, 10.0 + BOUNDS.tolerance - EPS)),
     dict(point=(5.0, 10.0 + BOUNDS.tolerance + 1e-6)), "outside_workspace"),
    # |K_hat| per axis <= 1 / theta_floor
    (dict(k_hat=(1000.0, 1.0)), dict(k_hat=(1000.001, 1.0)), "gain_bound"),
    (dict(k_hat=(1.0, -1000.0)), dict(k_hat=(1.0, -1000.001)), "gain_bound"),
    # delta = w - |K_hat| (eq. 30)
    (dict(weight=1.0, delta=1.0 - math.sqrt(2)), dict(weight=1.0, delta=1.0 - math.sqrt(2) + 1e-6),
     "delta_mismatch"),
    # |w - w_ref| <= weight_span (w_ref: the receiver's own weight, 0)
    (dict(weight=BOUNDS.weight_span - 1e-6, k_hat=(0.0, 0.0)),
     dict(weight=BOUNDS.weight_span + 1e-6, k_hat=(0.0, 0.0)), "weight_bound"),
    (dict(weight=-BOUNDS.weight_span + 1e-6), dict(weight=-BOUNDS.weight_span - 1e-6),
     "weight_bound"),
    # diagnostics: target in S, area and mass at most S's, cost within its range
    (dict(target=(10.0 + BOUNDS.tolerance - EPS, 5.0)),
     dict(target=(10.0 + BOUNDS.tolerance + 1e-6, 5.0)), "diagnostics"),
    (dict(area=100.0), dict(area=100.2), "diagnostics"),
    (dict(mass=100.0), dict(mass=100.2), "diagnostics"),
    (dict(cost=100.0 * 1.001 * BOUNDS.reach**2 * (1 - 1e-9)),
     dict(cost=100.0 * 1.001 * BOUNDS.reach**2 * (1 + 1e-6)), "diagnostics"),
    # neighbour lists: roster ids other than the sender's, distinct, at most n - 1
    (dict(neighbours=[1, *range(3, 16)]), dict(neighbours=[1, *range(3, 17)]), "neighbour_list"),
    (dict(neighbours=[1, 3]), dict(neighbours=[1, 2]), "neighbour_list"),
    (dict(neighbours=[1, 3]), dict(neighbours=[3, 3]), "neighbour_list"),
    (dict(neighbours=[15]), dict(neighbours=[16]), "neighbour_list"),
])
def test_each_bound_holds_at_its_edge_and_is_counted_past_it(edge, past, reason):
    assert _verdict(_state(**edge)) is None
    if reason is not None:
        assert _verdict(_state(**past)) == reason


def test_the_delta_bound_is_around_the_reference_delta():
    """|delta - delta_ref| <= delta_span. With eq. 30 and the weight and gain bounds a state
    cannot leave it around a receiver's own delta (it is their consequence), so the bound is
    checked here against a reference given outright."""
    s = _state(weight=0.0, k_hat=(0.0, 0.0))  # delta 0
    span = BOUNDS.delta_span
    assert state_rejection(s, BOUNDS, 0.0, span) is None
    assert state_rejection(s, BOUNDS, 0.0, -span) is None
    assert state_rejection(s, BOUNDS, 0.0, span * (1 + 1e-9)) == "delta_bound"
    assert state_rejection(s, BOUNDS, 0.0, -span * (1 + 1e-9)) == "delta_bound"


def test_a_stranger_is_rejected_as_unknown_id():
    assert _verdict(_state(robot=16)) == "unknown_id"
    assert _verdict(_state(robot=15)) is None
    assert state_rejection(_state(robot=99), BOUNDS) == "unknown_id"


@pytest.mark.parametrize("offset", [-wire.CLOCK_SKEW_S, wire.CLOCK_SKEW_S])
def test_send_time_within_the_skew_window(offset):
    assert _verdict(_state(t=time.time() + offset + (1.0 if offset < 0 else -1.0))) is None
    assert _verdict(_state(t=time.time() + offset * 1.01)) == "time_skew"


def test_the_crash_of_issue_18_a_time_of_minus_1_7e308_is_rejected_and_status_encodes():
    """A state with header t = -1.7e308 is finite, so it decodes; it used to become a gossip
    latency whose percentile times 1e3 overflowed, and the agent's own status then failed to
    encode ('nonfinite'), which ended the control loop."""
    node = _node()
    hostile = _state(t=-1.7e308)
    node.ingest_gossip([(keys.topic(FLEET, 2, "state"), wire.encode(hostile), 0.0)])
    assert node.rejections.counts["time_skew"] == 1 and not node.stats.latencies
    key, data = node.status_message({"t": 1.0})
    values = wire.decode(data, "status", 1).values
    assert values["rej_time_skew"] == 1 and all(math.isfinite(v) for v in values.values())


def test_status_values_are_finite_and_fit_one_message():
    node = _node()
    node.stats.latencies.extend([1e300, -1e300])  # as if an implausible sample got in
    extra = {"nan": math.nan, "inf": math.inf, "huge": 2**70, "ok": 1.5,
             **{f"x{k}": k for k in range(60)}}
    for k in range(30):
        node.rejections.reject(f"reason{k:02d}")
    key, data = node.status_message(extra)
    values = wire.decode(data, "status", 1).values
    assert len(values) <= 48 and all(math.isfinite(v) for v in values.values())
    assert "nan" not in values and "inf" not in values and "huge" not in values
    assert values["status_dropped"] > 0


# -- the exchange limiter --------------------------------------------------------------------


def test_honest_values_pass_the_limiter_unchanged():
    lim = ExchangeLimiter(9.0, 9.0, 0.05)
    rng = np.random.default_rng(1)
    w, d = 0.3, -1.2
    for k in range(200):
        w, d = w + rng.uniform(-1, 1), d + rng.uniform(-3, 3)
        lim.update(2, w, d, 0.05 * k)
        own_w, own_d = w + rng.uniform(-9, 9), d + rng.uniform(-9, 9)
        assert lim.bounded(2, w, d, own_w, own_d) == (w, d)
    assert lim.rate_limited == lim.clamped == 0


def test_the_limiter_bounds_the_change_per_period_and_the_distance_to_our_own():
    lim = ExchangeLimiter(9.0, 5.0, 0.05)
    lim.update(2, 0.0, -1.0, 0.0)
    lim.update(2, 1e6, 1e6, 0.05)  # jumps: moves by the step only
    assert lim.bounded(2, 1e6, 1e6, 0.0, -1.0) == (5.0, 4.0)
    assert lim.rate_limited == 1 and lim.clamped == 0
    lim.update(2, 1e6, 1e6, 0.25)  # four periods later: four steps further
    assert lim.bounded(2, 1e6, 1e6, 20.0, 20.0) == (25.0, 24.0)
    assert lim.bounded(2, 1e6, 1e6, 0.0, 0.0) == (9.0, 9.0)  # within the bound of our own
    assert lim.clamped == 1
    lim.forget(2)
    assert lim.bounded(2, 1e6, -1e6, 0.0, 0.0) == (9.0, -9.0)
    assert lim.clamped == 2


# -- the weight law over the wire: conservation and one hostile neighbour ----------------------


POSITIONS = {1: (2.0, 2.0), 2: (7.0, 2.0), 3: (2.0, 7.0), 4: (7.0, 7.0)}


def _pose(robot, seq, t_wall):
    x, y = POSITIONS[robot]
    msg = wire.Pose(wire.Header(robot, 5, seq, t_wall), x, y, 0.0, 0.0, 0.0, 0.1, 0.0)
    return keys.topic(FLEET, robot, "pose"), wire.encode(msg)


def _run(initial, rounds=60, hostile=None, estimator=None):
    """Robots of ``initial`` (id -> w0) stepping in rounds of 0.05 s, each round reading the
    states all published at the last; ``hostile(k, honest_states)``: the states (wire.State) a
    hostile peer 4 publishes before round k. Returns the weights per round and the nodes."""
    nodes = {r: _node(r, epoch=100 + r, initial_weight=w0, estimator=estimator)
             for r, w0 in initial.items()}
    published: list[tuple[str, bytes]] = []
    weights = []
    for k in range(rounds):
        t = 0.05 * k
        gossip = [(key, data, t - 0.01) for key, data in published]
        if hostile is not None:
            states = {wire.decode(d).header.id: wire.decode(d) for _, d in published}
            gossip += [(keys.topic(FLEET, 4, "state"), wire.encode(s), t - 0.01)
                       for s in hostile(k, states)]
        published = []
        for r, node in nodes.items():
            res = node.tick(t, gossip, [(*_pose(r, k, time.time()), t)])
            assert res.stepped
            published += [(key, d) for key, d in res.publish if key.endswith("/state")]
        weights.append({r: node.state.weight.w for r, node in nodes.items()})
    return weights, nodes


def test_the_sum_of_weights_is_conserved_among_honest_robots():
    """Eq. 31 exchanges delta_i - delta_j over symmetric pairs: the sum stays put, also when
    the difference is clamped (w0 = 20 is further than the exchange bound from the others).
    With the paper's HNN, whose estimate moves by at most the bound's estimator jump."""
    for initial in ({1: 0.0, 2: 1.0, 3: 3.0, 4: -1.5}, {1: 0.0, 2: 20.0, 3: 0.0, 4: 0.0}):
        weights, nodes = _run(initial, estimator="hnn")
        sums = [sum(w.values()) for w in weights]
        assert max(abs(s - sums[0]) for s in sums) < 1e-9
        moved = max(abs(weights[-1][r] - initial[r]) for r in initial)
        assert moved > 0.1  # the exchange did run
        assert all(n.rejections.total == 0 for n in nodes.values())

    assert any(n.limiter.clamped for n in nodes.values())  # the second run hit the clamp


def test_the_sum_of_weights_is_conserved_with_the_default_estimator():
    """The same with wls (the default) on static poses: robots commanded that never move fit a
    gain of 0, which wls once mapped to its largest gain (the sum drifted by 24.7 m^2, and a
    starved demo's robot 1 claimed the workspace); it is now its smallest."""
    for initial in ({1: 0.0, 2: 1.0, 3: 3.0, 4: -1.5}, {1: 0.0, 2: 20.0, 3: 0.0, 4: 0.0}):
        weights, _ = _run(initial)
        sums = [sum(w.values()) for w in weights]
        assert max(abs(s - sums[0]) for s in sums) < 1e-9


@pytest.mark.parametrize("attack", ["delta_1e300", "edge_of_the_band"])
def test_one_hostile_neighbour_cannot_drag_the_honest_weights(attack):
    honest = {1: 0.0, 2: 0.0, 3: 0.0}
    clean, _ = _run(honest)
    ids = list(range(1, 16))

    def hostile(k, states):
        if attack == "delta_1e300":  # inconsistent with eq. 30, or a weight beyond the band
            w, kh = (0.0, (1.0, 1.0)) if k % 2 else (1e300, (1.0, 1.0))
            d = 1e300 if k % 2 else None
        else:  # the most a plausible peer can claim: every id its neighbour, the delta at the
            # far end of the band around the receivers' own
            w, kh, d = BOUNDS.weight_span * 0.999, (0.0, 0.0), None
        nbs = [j for j in ids if j != 4]
        return [_state(4, seq=k, epoch=7, point=(8.0, 8.0), weight=w, k_hat=kh, delta=d,
                       neighbours=nbs)]

    attacked, nodes = _run(honest, hostile=hostile)
    b, k_w, dt = BOUNDS.exchange, SC.params.k_w, 0.05
    for k, (wc, wa) in enumerate(zip(clean, attacked)):
        # The hostile delta enters within the bound of each honest robot's own: it moves each
        # by at most k_w dt b per period, the honest sum by 3 times that (the exchanges among
        # the honest robots cancel in the sum).
        drift = sum(wa.values()) - sum(wc.values())
        assert abs(drift) <= 3 * k_w * dt * b * k + 1e-9
    if attack == "delta_1e300":
        assert attacked == clean  # nothing of it was accepted
        c = nodes[1].rejections.counts
        assert c["delta_mismatch"] > 0 and c["weight_bound"] > 0
    else:
        assert any(n.limiter.clamped for n in nodes.values())
        # No honest robot left another's bounds: none was rejected.
        assert all(n.rejections.total == 0 for n in nodes.values())
        for w in attacked:
            assert max(w.values()) - min(w.values()) <= BOUNDS.weight_span


def test_ten_thousand_hostile_states_never_raise_out_of_the_node():
    """Extreme but finite numbers, strangers, skewed times, huge neighbour lists, odd keys:
    tick() and status_message() never raise, and the robot keeps stepping."""
    rng = np.random.default_rng(18)
    node = _node()
    extreme = np.array([0.0, -0.0, 1e-308, -1e-308, 5e-324, 1e300, -1e300, 1.7e308, -1.7e308,
                        1e6, -1e6, 10.0, -0.5, 1e4])

    def num():
        return float(rng.choice(extreme)) if rng.random() < 0.5 else float(rng.normal(5, 5))

    def one(i):
        rid = int(rng.choice([2, 3, 4, 15, 16, 999, 2**31 - 1])) if rng.random() < 0.7 else 1
        t = time.time() + float(rng.choice([0.0, -1.7e308, 1e300, 299.0, -301.0, 5.0]))
        n = int(rng.choice([0, 3, 14, 15, 100, 256]))
        nbs = [int(x) for x in rng.integers(0, 40 if rng.random() < 0.5 else 2**31 - 1, n)]
        k_hat = (num(), num())
        weight = num()
        delta = weight - math.hypot(*k_hat) if rng.random() < 0.5 else num()
        if not math.isfinite(delta):  # |K_hat| overflowed: not representable on the wire
            delta = num()
        s = wire.State(wire.Header(rid, int(rng.integers(0, 2**62)), i, t), (num(), num()),
                       abs(num()), weight, delta, tuple(nbs), (num(), num()), k_hat,
                       abs(num()), abs(num()), num())
        key = keys.topic(FLEET, rid, "state") if rng.random() < 0.9 else \
            rng.choice(["swarm/t/³/state", "swarm/t/٣/state", "swarm/t/03/state",
                        "swarm/t\n/3/state", "x"])
        return str(key), wire.encode(s)

    states = [one(i) for i in range(10_000)]
    for k in range(100):
        t = 0.05 * k
        items = [(key, data, t) for key, data in states[100 * k:100 * (k + 1)]]
        screened = [(key, node.screen_state(key, data), t) for key, data, _ in items[:50]]
        gossip = [x for x in screened if x[1] is not None] + items[50:]
        res = node.tick(t, gossip, [(*_pose_of_1(k), t)])
        assert res.stepped
        key, data = node.status_message({"t": t})
        assert all(math.isfinite(v) for v in wire.decode(data, "status", 1).values.values())
    assert node.rejections.total > 5000
    assert node.stats.step_errors == 0


def _pose_of_1(seq):
    msg = wire.Pose(wire.Header(1, 5, seq, time.time()), 2.0, 2.0, 0.0, 0.0, 0.0, 0.1, 0.0)
    return keys.topic(FLEET, 1, "pose"), wire.encode(msg)


def test_the_agent_config_takes_a_radius_bound():
    from swarm.config import AgentConfigError, parse_agent_config

    base = {"fleet": FLEET, "robot": 1, "scenario": "paper-15"}
    assert parse_agent_config(base).r_max is None
    assert parse_agent_config({**base, "r_max": 0.5}).r_max == 0.5
    with pytest.raises(AgentConfigError, match="r_max"):
        parse_agent_config({**base, "r_max": -0.1})


def test_a_monitor_may_do_without_eq_30():
    import dataclasses

    loose = dataclasses.replace(BOUNDS, eq30=False)
    assert state_rejection(_state(delta=5.0), BOUNDS) == "delta_mismatch"
    assert state_rejection(_state(delta=5.0), loose) is None
    assert loose.max_list == BOUNDS.max_list


def test_a_room_s_honest_states_are_plausible():
    """In a room (two-room-10) a geodesic cell's target T = P + G may lie outside S (robot 5's
    at y = -0.81 m after 1.85 s): the bounds take the geodesic diameter, so no honest state of
    the lockstep run is rejected, while a target farther than that still is."""
    from simworld.lockstep import run_lockstep
    from swarm.rooms import geodesic_diameter

    sc = load_scenario("two-room-10")
    agent = Agent(1, agent_params_of(sc), workspace_of(sc))
    bounds = PeerBounds.for_scenario(sc, agent)
    rec = run_lockstep(sc, duration_s=2.5, frame_every_s=0.0)
    assert rec.targets[..., 1].min() < -0.5  # the case: T outside S by more than tolerance
    reasons = set()
    for k in range(len(rec.t)):
        for i, rid in enumerate(sc.ids()):
            s = _state(int(rid), point=tuple(rec.points[k, i]), target=tuple(rec.targets[k, i]),
                       weight=float(rec.weights[k, i]), delta=float(rec.deltas[k, i]),
                       k_hat=tuple(rec.k_hat[k, i]), area=float(rec.areas[k, i]),
                       mass=float(rec.masses[k, i]))
            reasons.add(state_rejection(s, bounds))
    assert reasons == {None}
    far = bounds.tolerance + geodesic_diameter(workspace_of(sc)) + 0.01
    assert state_rejection(_state(point=(5.0, 1.0), target=(5.0, -far)), bounds) == "diagnostics"
    assert state_rejection(_state(point=(5.0, 1.0), target=(5.0, -far + 0.02)), bounds) is None
