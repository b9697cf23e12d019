"""Local gossip: the agent's locality certificate (swarm.locality) and the lockstep world's
``gossip="local"``, against the all-to-all run."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import simworld.lockstep as lockstep
from simworld.cli import main
from simworld.lockstep import run_lockstep
from swarm.agent import Agent, AgentParams, NeighbourArrays
from swarm.geometry import Workspace
from swarm.locality import Certificate, FleetBounds, certify, fleet_bounds
from swarm.mission import load_scenario

FIELDS = ("poses", "points", "k_hat", "weights", "areas", "cost", "commands")


def _table(points, radii, weights, t=0.0):
    n = len(points)
    return NeighbourArrays(np.arange(1, n + 1), points, radii, weights, np.zeros(n),
                           np.full(n, t), [() for _ in range(n)])


def _step(points, radii, weights, rows):
    ws = Workspace([[0, 0], [20, 0], [20, 20], [0, 20]])
    agent = Agent(1, AgentParams(), ws)
    state = agent.initial_state(float(weights[0]))
    pose = (points[0][0] - 0.1, points[0][1], 0.0)  # P = (x + l, y) with l = 0.1 m
    sub = _table(np.asarray(points)[rows], np.asarray(radii)[rows], np.asarray(weights)[rows])
    res = agent.step_table(state, pose, (0.0, 0.0), float(radii[0]), sub, 0.0)
    return agent, state, res, sub


def test_an_unheard_robot_that_could_bound_the_cell_fails_the_certificate():
    # Robot 1 at (10, 10) in a ring of six at 2 m; four more far away, 8 m and beyond.
    ring = [(10 + 2 * math.cos(a), 10 + 2 * math.sin(a)) for a in np.arange(6) * math.pi / 3]
    far = [(2.0, 2.0), (18.0, 2.0), (2.0, 18.0), (18.0, 18.0)]
    points = [(10.0, 10.0)] + ring + far
    n = len(points)
    radii, weights = [0.1] * n, [0.0] * n
    bounds = fleet_bounds(radii, weights)
    # Heard within 1.5 m: only itself, so the ring is missing and the cell is the workspace.
    agent, state, res, sub = _step(points, radii, weights, [0])
    cert = certify(agent, state, res, sub, 0.1, 0.0, bounds, heard=1.5)
    assert not cert.certified and cert.needed > 2.0
    # Heard within 3 m: the ring. The far robots cannot bound the cell.
    agent, state, res, sub = _step(points, radii, weights, list(range(7)))
    cert = certify(agent, state, res, sub, 0.1, 0.0, bounds, heard=3.0)
    assert cert.certified and cert.needed < 3.0
    full = _step(points, radii, weights, list(range(n)))[2]
    assert res.cell.area == pytest.approx(full.cell.area, rel=1e-12)
    assert np.allclose(res.target, full.target, atol=1e-12)


def test_bounds_and_certificates_check_their_numbers():
    assert Certificate(1.0, math.inf).certified and not Certificate(2.0, 1.0).certified
    with pytest.raises(ValueError, match="r_max"):
        FleetBounds(-1.0, 0.0)
    with pytest.raises(ValueError, match="w_max"):
        FleetBounds(0.1, math.nan)
    with pytest.raises(ValueError, match="need at least one robot"):
        fleet_bounds([], [])
    with pytest.raises(ValueError, match="gossip"):
        run_lockstep(load_scenario("turtlebot-2"), duration_s=0.1, gossip="some")


def _same_to_rounding(a, b):
    for f in FIELDS:
        assert np.allclose(getattr(a, f), getattr(b, f), rtol=0, atol=1e-10), f


def test_paper_15_local_gossip_is_certified_and_matches_all_to_all():
    import dataclasses

    from swarm.mission.sensing import sensing_preset

    # the paper's setting (ideal sensing, its HNN); with the defaults (kobuki, wls) 5 steps of
    # these 3 s need more than the heard radius and are recomputed (counted, as designed)
    sc = dataclasses.replace(load_scenario("paper-15"), sensing=sensing_preset("ideal"))
    a = run_lockstep(sc, "hnn", duration_s=3.0, frame_every_s=0, gossip="all")
    b = run_lockstep(sc, "hnn", duration_s=3.0, frame_every_s=0, gossip="local")
    assert b.uncertified_steps == 0 and a.uncertified_steps == 0
    _same_to_rounding(a, b)
    n, steps = len(a.ids), len(a.t)
    assert a.deliveries == n * (n - 1) * steps
    # 0.79 with the selection of the last second alone, 0.81 with the foresight (the bunched
    # start: witnesses of empty cells and the next fallbacks are heard ahead)
    assert 0 < b.deliveries < 0.85 * a.deliveries


def test_a_heard_radius_too_small_is_counted_and_widened(monkeypatch):
    """With a heard radius below what the steps wanted (factor 0.8, no margin), cells are not
    certified from what was heard: those steps are counted, recomputed wider, and the run
    stays the all-to-all one."""
    sc = load_scenario("paper-15-5x5")
    rule = lockstep.Foresight
    monkeypatch.setattr(lockstep, "Foresight", lambda margin: rule(0.0, 0.8))
    a = run_lockstep(sc, duration_s=2.0, frame_every_s=0, gossip="all")
    b = run_lockstep(sc, duration_s=2.0, frame_every_s=0, gossip="local")
    assert b.uncertified_steps > 0
    _same_to_rounding(a, b)


def test_cli_run_with_local_gossip_reports_it(tmp_path, capsys):
    out = tmp_path / "tb"
    assert main(["run", "turtlebot-2", "--gossip", "local", "--duration", "1", "--no-mcap",
                 "--quiet", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["gossip"] == "local" and s["uncertified_steps"] == 0
    # Two robots at 10 Hz: each hears the other at each of the 11 steps of 1 s.
    assert s["deliveries_per_agent_s"] == pytest.approx(11.0, rel=1e-9)
    assert "gossip local: 0 uncertified steps" in capsys.readouterr().out
