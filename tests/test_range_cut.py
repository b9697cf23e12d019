"""The limited-range law (Cortes, Martinez, Bullo 2005) for guaranteed power cells.

- ``geometry.cut_radius`` against its definition (the largest rho whose locality bound is the
  range heard) and Cortes' R / 2 for Voronoi cells;
- the property that makes the law decentralised: the cell cut at rho = cut_radius(R) about p_i,
  computed from the generators within R of p_i, is the cut cell computed from all of them
  (random fleets, radii and weights of both signs);
- a lockstep run with a radio range below the robots' D_i: with the cut the robots move and no
  step is uncertified (``range_cut_steps`` counts them); with the former rule ("hold") every
  such step is uncertified and the robot held.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_locality import _instance

from simworld.lockstep import run_lockstep
from swarm.geometry import (
    Workspace,
    cut_radius,
    cut_workspace,
    gpvd_cell,
    locality_radius,
    workspace_reach,
)
from swarm.mission.scenario import load_scenario

N_INSTANCES = 2000


def test_cut_radius_is_the_largest_rho_within_the_range():
    rng = np.random.default_rng(5)
    for _ in range(2000):
        heard = float(rng.uniform(0.0, 20.0))
        r_i, r_max = rng.uniform(0.0, 1.0, 2)
        w_i, w_max = rng.uniform(-8.0, 8.0, 2)
        rho = cut_radius(heard, r_i, w_i, r_max, w_max)
        assert rho >= 0.0
        if rho > 0.0:
            assert locality_radius(rho, r_i, w_i, r_max, w_max) <= heard
            # maximal: a little more would need more than heard
            assert locality_radius(rho * (1 + 1e-6) + 1e-9, r_i, w_i, r_max, w_max) > heard
        else:
            assert locality_radius(1e-9, r_i, w_i, r_max, w_max) > heard - 1e-6
    assert cut_radius(4.0, 0.0, 0.0, 0.0, 0.0) == pytest.approx(2.0)  # Cortes: R / 2
    assert math.isinf(cut_radius(math.inf, 0.1, 0.0, 0.1, 0.0))


@pytest.mark.parametrize("args, name", [((-1.0, 0, 0, 0, 0), "heard"),
                                        ((1.0, math.nan, 0, 0, 0), "r_i"),
                                        ((1.0, 0, math.inf, 0, 0), "w_i")])
def test_cut_radius_names_bad_numbers(args, name):
    with pytest.raises(ValueError, match=name):
        cut_radius(*args)


def test_cut_workspace_lies_in_the_disk_and_in_s():
    ws = Workspace([[0, 0], [6, 0], [6, 4], [0, 4]])
    cut = cut_workspace(ws, (0.5, 3.0), 2.0)
    assert cut is not None
    assert workspace_reach(cut, (0.5, 3.0)) <= 2.0 * (1 + 1e-12)
    assert np.all(cut.vertices >= -1e-12) and np.all(cut.vertices <= [6 + 1e-12, 4 + 1e-12])
    assert cut_workspace(ws, (20.0, 20.0), 1.0) is None  # P farther than rho from S
    with pytest.raises(ValueError, match="rho"):
        cut_workspace(ws, (1.0, 1.0), 0.0)


def _cut_case(seed: int) -> tuple[bool, int]:
    """One random instance: (cut cell from the generators within R == from all, how many
    generators were not heard)."""
    rng = np.random.default_rng(seed)
    ws, p, r, w = _instance(rng)
    n = len(p)
    i = int(rng.integers(n))
    big_r = float(rng.uniform(0.05, 0.6) * ws.diameter)
    others = np.delete(np.arange(n), i)
    r_max, w_max = float(np.max(r[others])), float(max(np.max(w[others]), w[i]))
    rho = cut_radius(big_r, float(r[i]), float(w[i]), r_max, w_max)
    if rho <= 0.0:
        return True, 0
    cut = cut_workspace(ws, p[i], min(rho, 2.0 * ws.diameter))
    if cut is None:
        return True, 0
    d = np.hypot(*(p - p[i]).T)
    heard = np.flatnonzero(d <= big_r)
    at = int(np.flatnonzero(heard == i)[0])
    full = gpvd_cell(i, p, r, w, cut)
    local = gpvd_cell(at, p[heard], r[heard], w[heard], cut)
    if local.is_empty != full.is_empty:
        return False, n - len(heard)
    if not full.is_empty:
        same = (local.area == pytest.approx(full.area, rel=1e-9, abs=1e-12)
                and np.allclose(local.centroid, full.centroid, rtol=0, atol=1e-9)
                and sorted(heard[local.neighbors].tolist()) == sorted(full.neighbors.tolist()))
        if not same:
            return False, n - len(heard)
    return True, n - len(heard)


def test_cut_cell_depends_only_on_the_generators_within_range():
    results = [_cut_case(seed) for seed in range(N_INSTANCES)]
    bad = [seed for seed, (ok, _) in enumerate(results) if not ok]
    assert not bad, f"cut cells that differ with the generators beyond R: seeds {bad[:10]}"
    # the property is not vacuous: many instances left generators unheard
    assert sum(1 for _, unheard in results if unheard > 0) > N_INSTANCES // 3


def test_lockstep_with_a_short_range_cuts_and_moves_instead_of_holding():
    sc = load_scenario("faults-4")
    cut = run_lockstep(sc, duration_s=3.0, frame_every_s=0, gossip="local", range_m=1.5)
    hold = run_lockstep(sc, duration_s=3.0, frame_every_s=0, gossip="local", range_m=1.5,
                        range_law="hold")
    n_steps = (len(cut.t) - 1) * len(cut.ids)
    assert cut.uncertified_steps == 0
    assert cut.range_cut_steps > n_steps // 2
    assert hold.range_cut_steps == 0 and hold.uncertified_steps > n_steps // 2
    # held robots are commanded to stand still (once the bunched start, when every robot is
    # within range, is over); cut ones keep driving
    def driving(rec):
        return np.any(rec.commands != 0.0, axis=2)
    assert driving(cut).mean() > 0.9
    assert not driving(hold)[5:].any()
    path = np.sum(np.hypot(*np.diff(cut.poses[:, :, :2], axis=0).T), axis=1)
    assert np.all(path > 0.05), path
    # the cut is the range's doing: without a range nothing is cut
    free = run_lockstep(sc, duration_s=1.0, frame_every_s=0, gossip="local")
    assert free.range_cut_steps == 0 and free.uncertified_steps == 0


def test_a_range_beyond_every_d_i_changes_nothing():
    sc = load_scenario("faults-4")
    free = run_lockstep(sc, duration_s=2.0, frame_every_s=0, gossip="local")
    wide = run_lockstep(sc, duration_s=2.0, frame_every_s=0, gossip="local", range_m=100.0)
    assert wide.range_cut_steps == 0 and wide.uncertified_steps == 0
    assert np.array_equal(free.points, wide.points)


def test_range_needs_local_gossip():
    with pytest.raises(ValueError, match="local"):
        run_lockstep(load_scenario("faults-4"), duration_s=0.2, gossip="all", range_m=2.0)


def test_an_agent_process_step_beyond_the_range_is_cut_and_certified():
    """The agents' side (``TileGossip.step_law``, what ``AgentNode.tick`` calls with a range):
    robots on a ring 6 m away, alive and out of a 3 m range, are not heard; the paper's cell
    then needs the whole square, the cut one only the robots within the range."""
    from swarm.agent import Agent, AgentParams
    from swarm.gossip import GossipParams, TileGossip
    from swarm.node import AgentNode
    from swarm.plausibility import PeerBounds

    ws = Workspace([[0, 0], [20, 0], [20, 20], [0, 20]])

    def agent() -> Agent:
        return Agent(1, AgentParams(period_s=0.05), ws)

    node = AgentNode("rc", agent(), neighbour_timeout_s=1.0, pose_timeout_s=0.5, epoch_ns=1,
                     wall_clock=lambda: 0.0, wall_of=lambda t: t,
                     bounds=PeerBounds.for_agent(agent(), ids=range(1, 8), radii=[0.1] * 7))
    a, st = node.agent, node.agent.initial_state(0.0)
    counts = {}
    alive = set(range(2, 8))
    for law in ("cut", "hold"):
        tg = TileGossip("rc", a, node.bounds, node.rejections, GossipParams(), range_m=3.0,
                        range_law=law)
        tg.subscriptions(-10.0, (10.0, 10.0))  # ALL, settled: only the radio limits

        def step(cut):
            return a.step(st, (9.9, 10.0, 0.0), (0.0, 0.0), 0.1, [], 1.0, cut_m=cut)

        res = tg.step_law(step, st, [], 0.1, 1.0, lambda: alive)
        cert = tg.certify_step(st, res, [], 0.1, 1.0, alive)
        counts[law] = (cert.certified, tg.stats.range_cut_steps, tg.stats.uncertified_steps,
                       res.diagnostics.get("range_cut_m"))
        if law == "cut":
            assert cert.needed <= tg.limit < 3.0
            assert res.cell is not None and res.cell.area < math.pi * 1.5 ** 2
            assert tg.status_values()["range_cut_steps"] == 1
            # the subscription follows what the radio can reach, not the whole square
            assert tg.radius <= 3.0 * tg.params.factor + tg.margin + 1e-9
    assert counts["cut"][:3] == (True, 1, 0) and 0.5 < counts["cut"][3] < 1.5
    assert counts["hold"] == (False, 0, 1, None)


def test_cli_run_with_a_range_reports_the_cut_steps(tmp_path, capsys):
    import json

    from simworld.cli import main

    out = tmp_path / "f4"
    assert main(["run", "faults-4", "--gossip", "local", "--range-m", "1.5", "--duration", "1",
                 "--no-mcap", "--quiet", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["uncertified_steps"] == 0 and s["range_cut_steps"] > 0
    assert f"{s['range_cut_steps']} cut at the radio's range" in capsys.readouterr().out
    # a range without local gossip is refused, with the reason
    assert main(["run", "faults-4", "--range-m", "1.5", "--duration", "1", "--no-mcap",
                 "--quiet", "--out", str(out)]) == 2
    assert "--gossip local" in capsys.readouterr().err
