"""A hosted agent hears only what it needs (swarm.gossip, swarm.tiles): the first tiles from the
beacons instead of the wildcard (``TileGossip.bootstrap``), and the states from beyond the
subscribed radius dropped at the screen even under a wider subscription (``keep_near``), with
the certificate counting only what that disk kept (``screen_heard``)."""

from __future__ import annotations

import math
import time

import numpy as np

from swarm import keys, wire
from swarm.agent import Agent, AgentParams, Neighbour
from swarm.geometry import Workspace
from swarm.gossip import GossipParams, TileGossip
from swarm.node import AgentNode
from swarm.plausibility import PeerBounds
from swarm.tiles import ALL

FLEET = "hh"
SIDE = 24.0
SPACING = 2.0  # m between robots of the grid (about paper-15's density)
ME = 1
R_BODY = 0.1


def _grid() -> dict[int, tuple[float, float]]:
    """Robots on a 12 x 12 grid over the square, robot ``ME`` near the middle."""
    pts = [(1.0 + SPACING * i + 0.13 * (j % 3), 1.0 + SPACING * j + 0.07 * (i % 2))
           for i in range(12) for j in range(12)]
    mid = min(range(len(pts)), key=lambda k: math.dist(pts[k], (SIDE / 2, SIDE / 2)))
    pts[0], pts[mid] = pts[mid], pts[0]
    return {k + 1: p for k, p in enumerate(pts)}


def _agent() -> Agent:
    ws = Workspace([[0, 0], [SIDE, 0], [SIDE, SIDE], [0, SIDE]])
    return Agent(ME, AgentParams(period_s=0.1), ws)


def _gossip(n: int, **kw) -> tuple[AgentNode, TileGossip]:
    agent = _agent()
    clock = time.time
    node = AgentNode(FLEET, agent, neighbour_timeout_s=1.0, pose_timeout_s=0.5,
                     epoch_ns=time.time_ns(), wall_clock=clock, wall_of=lambda t: clock(),
                     bounds=PeerBounds.for_agent(agent, ids=range(1, n + 1),
                                                 radii=[R_BODY] * n))
    return node, TileGossip(FLEET, agent, node.bounds, node.rejections, GossipParams(**kw))


def _beacon(robot: int, point) -> wire.Beacon:
    return wire.Beacon(wire.Header(robot, 7, 0, time.time()), tuple(point), R_BODY, 0.0)


def _state(robot: int, point) -> wire.State:
    h = wire.Header(robot, 7, 0, time.time())
    return wire.State(h, point=tuple(point), radius=R_BODY, weight=0.0, delta=0.0,
                      neighbours=(), target=tuple(point), k_hat=(0.0, 0.0), area=0.0, mass=0.0,
                      cost=0.0)


def _step(agent: Agent, pts: dict[int, tuple[float, float]], heard: set[int], t: float = 0.0):
    """The agent's step at its grid point with the robots of ``heard`` as rows."""
    l = agent.params.control.l
    p = pts[ME]
    rows = [Neighbour(j, pts[j], R_BODY, 0.0, 0.0, t, ()) for j in sorted(heard) if j != ME]
    st = agent.initial_state(0.0)
    return st, rows, agent.step(st, (p[0] - l, p[1], 0.0), (0.0, 0.0), R_BODY, rows, t)


def test_the_beacons_bootstrap_finite_tiles_that_certify_the_first_step():
    pts = _grid()
    n = len(pts)
    node, tg = _gossip(n, bootstrap=True, drop_far=True)
    agent = node.agent
    alive = set(pts)
    beacons = [(_beacon(j, p), 0.0) for j, p in pts.items() if j != ME]
    # A live robot without a beacon could be anywhere: no bound, the wildcard stays.
    assert math.isinf(tg.bootstrap(0.0, pts[ME], R_BODY, 0.0, alive, beacons[1:], 0.0))
    assert math.isinf(tg.radius) and tg.stats.bootstrap_m == -1.0
    radius = tg.bootstrap(0.0, pts[ME], R_BODY, 0.0, alive, beacons, 0.0)
    assert math.isfinite(radius) and radius == tg.radius == tg.stats.bootstrap_m
    # Local: a small part of the square (its half-diagonal is 17 m), far fewer tiles than all.
    assert radius < 0.5 * SIDE
    wanted = tg.grid.tiles_near(pts[ME], radius)
    assert len(wanted) < 0.5 * tg.grid.count
    near = {j for j, p in pts.items() if math.dist(p, pts[ME]) <= radius}
    assert 5 < len(near) < 0.5 * n
    # The first step on what the bootstrapped disk hears is the step with every robot heard,
    st, rows, res = _step(agent, pts, near)
    _, _, full = _step(agent, pts, set(pts))
    assert abs(res.cell.area - full.cell.area) < 1e-9
    assert np.allclose(res.cell.centroid, full.cell.centroid, atol=1e-9)
    assert sorted(res.cell.neighbors.tolist()) != []
    # and its certificate passes on the tiles the bootstrap declared (settled: declared before
    # the clock began, as before the start) with every live robot alive and not all heard.
    tg.subs.adopt(ALL, -math.inf)  # the fallback, declared before the token
    tg.subs.leave_all_early()
    add, _ = tg.subscriptions(-5.0, pts[ME])
    assert ALL not in add and set(add) == tg.grid.tiles_near(pts[ME], radius + 0.125)
    tg.subs.restart(0.0)
    _, remove = tg.subscriptions(0.0, pts[ME])
    assert remove == [ALL] and ALL not in tg.subs.declared
    cert = tg.certify_step(st, res, rows, R_BODY, 0.0, alive)
    assert cert.certified, (cert.needed, cert.heard, radius)
    assert cert.needed < radius
    assert tg.stats.uncertified_steps == 0 and tg.bounded


def test_a_bootstrap_that_ignored_the_motion_since_the_beacons_would_be_short():
    """Beacons 4 s old, and every robot has since moved 2 m away from P (at most v_P per
    second): the cell grew, and the radius the first step needs is more than the beacons'
    points alone give; the bootstrap's spread term (twice the motion possible since the
    beacons) covers it."""
    pts = _grid()
    node, tg = _gossip(len(pts), bootstrap=True)
    beacons = [(_beacon(j, p), 0.0) for j, p in pts.items() if j != ME]
    still = tg.bootstrap(0.0, pts[ME], R_BODY, 0.0, set(pts), beacons, 0.0)
    _, tg2 = _gossip(len(pts), bootstrap=True)
    aged = tg2.bootstrap(0.0, pts[ME], R_BODY, 0.0, set(pts),
                         [(b, 4.0) for b, _ in beacons])
    assert abs((aged - still) - 2.0 * tg.v_point * 4.0 * tg.params.factor) < 1e-9
    assert 2.0 < 4.0 * tg.v_point
    me = np.array(pts[ME])
    moved = {ME: pts[ME]}
    for j, p in pts.items():
        if j != ME:
            u = np.array(p) - me
            q = np.clip(np.array(p) + 2.0 * u / np.linalg.norm(u), 0.01, SIDE - 0.01)
            moved[j] = (float(q[0]), float(q[1]))
    st, rows, res = _step(node.agent, moved, set(moved))
    tg3 = _gossip(len(pts))[1]
    tg3.subscriptions(-10.0, pts[ME])
    needed = tg3.certify_step(st, res, rows, R_BODY, 0.0, set(pts)).needed
    assert (still - tg.margin) / tg.params.factor < needed <= (aged - tg.margin) / tg.params.factor


def test_the_wildcard_of_the_start_goes_once_the_bootstrapped_tiles_are_heard():
    pts = _grid()
    _, tg = _gossip(len(pts), bootstrap=True)
    tg.subs.adopt(ALL, -math.inf)  # declared before the token, as the runtime does
    beacons = [(_beacon(j, p), 0.0) for j, p in pts.items() if j != ME]
    tg.bootstrap(3.0, pts[ME], R_BODY, 0.0, set(pts), beacons, 0.0)  # the old clock: 3 s
    add, remove = tg.subscriptions(3.0, pts[ME])
    assert add and ALL not in add and remove == []  # tiles asked for, the wildcard kept
    for sub in add:
        tg.subs.pending(sub)
        tg.subs.confirm(sub, 3.01)
    tg.restart(-0.05)  # the fleet's start: its clock at -0.05 s
    _, remove = tg.subscriptions(-0.05, pts[ME])
    assert remove == [ALL]
    assert math.isfinite(tg.subs.heard_radius(-0.05, pts[ME]))
    # Without the bootstrap, a bounded radius keeps the wildcard for linger_s first.
    _, tg2 = _gossip(len(pts))
    tg2.subs.adopt(ALL, -math.inf)
    tg2.radius = tg.radius
    add2, remove2 = tg2.subscriptions(0.0, pts[ME])
    assert add2 == [] and remove2 == []


def test_states_beyond_the_subscribed_radius_are_dropped_and_the_certificate_counts_the_disk():
    pts = _grid()
    node, tg = _gossip(len(pts), drop_far=True)
    agent = node.agent
    alive = set(pts)
    tg.subscriptions(-10.0, pts[ME])  # the wildcard, settled
    near = {j for j, p in pts.items() if math.dist(p, pts[ME]) <= 8.0}
    st, rows, res = _step(agent, pts, near)
    cert = tg.certify_step(st, res, rows, R_BODY, 0.0, alive)
    assert cert.certified and math.isinf(cert.heard)  # everyone heard under the wildcard
    radius = tg.radius
    assert math.isfinite(radius) and 1.2 * radius + tg.subs.hysteresis_m < 8.0
    far = max(pts, key=lambda j: math.dist(pts[j], pts[ME]))
    close = min((j for j in pts if j != ME), key=lambda j: math.dist(pts[j], pts[ME]))
    assert tg.keep_near(_state(far, pts[far])) is None
    assert tg.keep_near(_state(close, pts[close])) is not None
    assert tg.stats.far_dropped == 1
    # What the screen lets through is the disk (what the tiles keep: the subscribed radius
    # and the tiles' hysteresis): the heard radius is its radius less the distance P moved from its centre,
    # although the wildcard is still declared.
    moved = (pts[ME][0] + 0.3, pts[ME][1])
    hb = tg.unheard_bound(0.05, moved, set(), alive)
    disk = radius * (1 + tg.subs.hysteresis_rel) + tg.subs.hysteresis_m  # what tiles keep
    assert abs(hb - (disk - 0.3)) < 1e-9
    # The same step without the option: the wildcard alone, every robot counted as heard.
    _, plain = _gossip(len(pts))
    plain.subscriptions(-10.0, pts[ME])
    plain.certify_step(st, res, rows, R_BODY, 0.0, alive)
    assert plain.keep_near(_state(far, pts[far])) is not None
    assert math.isinf(plain.unheard_bound(0.05, moved, set(), alive))
    assert "far_dropped" not in plain.status_values()
    assert tg.status_values()["far_dropped"] == 1


def test_a_disk_too_small_for_the_next_step_fails_its_certificate_until_a_wider_one_settles():
    pts = _grid()
    node, tg = _gossip(len(pts), drop_far=True)
    agent = node.agent
    alive = set(pts)
    tg.subscriptions(-10.0, pts[ME])
    st, rows, res = _step(agent, pts, set(pts))
    cert = tg.certify_step(st, res, rows, R_BODY, 0.0, alive)
    assert cert.certified
    needed = cert.needed
    tg.radius = 0.5 * needed  # as if the disk had shrunk below what the cell needs
    tg._set_near(0.1, pts[ME])
    kept = {j for j in pts if tg.keep_near(_state(j, pts[j])) is not None}
    assert kept != set(pts) and ME in kept
    st, rows, res = _step(agent, pts, kept, t=0.2)
    bad = tg.certify_step(st, res, rows, R_BODY, 0.2, alive)
    assert not bad.certified and tg.stats.uncertified_steps == 1
    wide = tg.radius  # widened at once to what the step needed
    assert wide >= bad.needed
    dropped = min(set(pts) - kept, key=lambda j: math.dist(pts[j], pts[ME]))
    assert tg.keep_near(_state(dropped, pts[dropped])) is not None  # the wider disk, at once
    # The robots dropped under the small disk are heard again within settle_s: until then the
    # small disk still bounds what counts as heard.
    settle = tg.subs.settle_s
    assert tg.screen_heard(0.2 + 0.5 * settle, pts[ME]) < bad.needed
    assert tg.screen_heard(0.2 + 1.01 * settle, pts[ME]) >= bad.needed


def test_a_hosted_agent_turns_both_on_and_a_single_agent_neither(tmp_path):
    """Through the agents' inboxes: a hosted agent's screen drops a far state (counted), a
    single agent's keeps it (``swarm agent`` unchanged)."""
    from swarm.config import load_agent_config
    from swarm.runtime import AgentProcess

    cfg_path = tmp_path / "agent.toml"
    cfg_path.write_text('fleet = "hh"\nrobot = 1\nscenario = "paper-15"\ngossip = "local"\n')
    cfg = load_agent_config(cfg_path)
    single, hosted = AgentProcess(cfg), AgentProcess(cfg, hosted=True)
    assert single.tiles is not None and hosted.tiles is not None
    assert not single.tiles.params.bootstrap and not single.tiles.params.drop_far
    assert hosted.tiles.params.bootstrap and hosted.tiles.params.drop_far
    for proc in (single, hosted):  # a bounded radius of 2 m about (1, 1)
        proc.tiles.radius = 2.0
        proc.tiles._set_near(0.0, (1.0, 1.0))
    far, close = _state(2, (9.5, 9.5)), _state(3, (1.5, 1.2))
    for proc in (single, hosted):
        for st in (far, close):
            proc.gossip.put(keys.state_key("hh", st.header.id, proc.tiles.grid.tile_of(st.point)),
                            wire.encode(st))
    assert sorted(m.header.id for _, m, _ in single.gossip.take()) == [2, 3]
    assert sorted(m.header.id for _, m, _ in hosted.gossip.take()) == [3]
    assert hosted.tiles.stats.far_dropped == 1 and single.tiles.stats.far_dropped == 0
    assert sum(single.node.rejections.counts.values()) == 0
    assert sum(hosted.node.rejections.counts.values()) == 0


def test_an_inbox_peek_leaves_what_it_shows():
    from swarm.transport import Inbox

    box = Inbox(clock=iter([1.0, 2.0, 3.0, 4.0]).__next__)
    box.put("a", b"1")
    box.put("b", b"2")
    assert [(k, p) for k, p, _ in box.peek()] == [("a", b"1"), ("b", b"2")]
    assert [(k, p, at) for k, p, at in box.take()] == [("a", b"1", 1.0), ("b", b"2", 2.0)]
    assert box.peek() == []
