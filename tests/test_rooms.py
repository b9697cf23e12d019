"""Motion in rooms with obstacles (swarm.rooms, the agent's room step, the obstacle rows of the
safety filter): the geodesic gradient law, the rows' bound, and short lockstep runs."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import shapely

from swarm.geometry import Workspace
from swarm.geometry.geodesic import FreeSpaceGraph, geodesic_cells, geodesic_cost
from swarm.safety import SafetyParams, _obstacle_rows, barrier_filter, filter_problem

ROOM = Workspace([[0, 0], [3, 0], [3, 3], [0, 3]],
                 [[[1.0, 0.8], [2.2, 0.8], [2.2, 1.2], [1.0, 1.2]],
                  [[0.4, 2.0], [1.5, 2.0], [1.5, 2.2], [0.4, 2.2]]])


def _edges(ws: Workspace):
    rings = [np.asarray(r.coords) for o in ws.obstacles for r in [o.exterior, *o.interiors]]
    a = np.concatenate([r[:-1] for r in rings])
    b = np.concatenate([r[1:] for r in rings])
    return (np.ascontiguousarray(a[:, 0]), np.ascontiguousarray(a[:, 1]),
            np.ascontiguousarray(b[:, 0]), np.ascontiguousarray(b[:, 1]))


def test_gradient_moment_is_the_geodesic_cost_gradient():
    """-2 M_i G_i equals the finite-difference gradient of the geodesic cost in p_i (power
    cells, r = 0: the boundary terms cancel), including robots that see part of their cell only
    around an obstacle."""
    g = FreeSpaceGraph(ROOM.free_polygon)
    p = np.array([[1.5, 0.4], [0.7, 1.5], [2.5, 2.5], [1.6, 1.6]])
    r, w = np.zeros(4), np.array([0.0, 0.05, -0.05, 0.0])
    leaf = 3 / 512
    cells = geodesic_cells(p, r, w, g, leaf=leaf)
    for i in (1,):
        analytic = -2 * cells[i].mass * cells[i].gradient
        fd = []
        for a in range(2):
            e = np.zeros_like(p)
            e[i, a] = 4e-3
            hp = geodesic_cost(geodesic_cells(p + e, r, w, g, leaf=leaf))
            hm = geodesic_cost(geodesic_cells(p - e, r, w, g, leaf=leaf))
            fd.append((hp - hm) / 8e-3)
        assert np.allclose(analytic, fd, rtol=0.02, atol=0.01), (i, analytic, fd)
    # robot 2 at (0.7, 1.5) sees its cell only partly: G is not its centroid minus its site
    assert np.linalg.norm(cells[1].gradient - (cells[1].centroid - p[1])) > 0.01


def test_gradient_moment_without_obstacles_is_centroid_minus_site():
    """Without obstacles every point sees the site: G = C - p, eq. 9's direction exactly."""
    p = np.array([[1.5, 0.4], [0.7, 1.5], [2.5, 2.5]])
    cells = geodesic_cells(p, np.full(3, 0.05), np.zeros(3), Workspace.rectangle(0, 0, 3, 3))
    for c in cells:
        assert np.allclose(c.gradient, c.centroid - c.site, atol=1e-12)


def test_obstacle_rows_bound_the_distance_after_any_step():
    """Each row's slack is the distance to its edge, and d(P + delta) >= d(P) - n . delta for
    every delta (convexity): the filter's bound on the true distance after a step."""
    ax, ay, bx, by = _edges(ROOM)
    blocked = shapely.union_all(ROOM.obstacles)
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(300):
        px, py = rng.uniform(0, 3, 2)
        rows = _obstacle_rows(px, py, ax, ay, bx, by, 0.6)
        if blocked.contains(shapely.Point(px, py)):
            assert len(rows) == 1  # inside: one row, out toward the nearest edge
            d = blocked.boundary.distance(shapely.Point(px, py))
            n = rows[0, :2]
            assert rows[0, 2] - n @ (px, py) == pytest.approx(-d, abs=1e-12)
            continue
        d_true = blocked.distance(shapely.Point(px, py))
        if d_true < 0.6:
            assert len(rows) >= 1
            slack = rows[:, 2] - rows[:, :2] @ (px, py)
            assert slack.min() == pytest.approx(d_true, abs=1e-12)
        # every edge's distance is convex in P: d(P + delta) >= d(P) - n . delta for its row,
        # and an edge beyond the reach (0.6 m) stays beyond 0.6 - |delta|
        slack = rows[:, 2] - rows[:, :2] @ (px, py)
        for delta in rng.normal(0, 0.2, (5, 2)):
            q = shapely.Point(np.array([px, py]) + delta)
            bound = min(np.min(slack - rows[:, :2] @ delta, initial=np.inf),
                        0.6 - float(np.linalg.norm(delta)))
            assert blocked.boundary.distance(q) >= bound - 1e-9
            checked += 1
    assert checked > 500


def test_filter_with_obstacle_rows_keeps_the_body_out():
    """Random P near the obstacles, random nominal velocities: after the filtered step (dt) the
    point's distance to every obstacle stays >= rho + margin (true P within r_i of the measured
    one, the worst case toward the obstacle)."""
    ax, ay, bx, by = _edges(ROOM)
    blocked = shapely.union_all(ROOM.obstacles)
    rho, r_i, dt = 0.21, 0.05, 0.05
    params = SafetyParams()
    rng = np.random.default_rng(5)
    tested = 0
    for _ in range(400):
        p = rng.uniform(0.3, 2.7, 2)
        if blocked.distance(shapely.Point(p)) < rho + r_i + params.margin + 0.01:
            continue
        rows = _obstacle_rows(float(p[0]), float(p[1]), ax, ay, bx, by, 2.0)
        edges = np.vstack([ROOM.edge_rows, rows])
        edges[:, 2] -= r_i  # as the agent's _guard_walls
        u = rng.normal(0, 0.4, 2)
        u *= min(1.0, 0.65 / np.linalg.norm(u))
        th = float(rng.uniform(-math.pi, math.pi))
        prob = filter_problem(p, th, u, np.zeros((0, 2)), np.zeros(0), rho=rho, l=0.1, dt=dt,
                              v_max=0.65, omega_max=math.pi, v_escape=0.1, params=params,
                              edges=edges, vertices=ROOM.vertices)
        v, _ = barrier_filter(prob)
        true_p = p + r_i * rng.uniform(-1, 1, 2) / math.sqrt(2)
        after = blocked.distance(shapely.LineString([true_p, true_p + v * dt]))
        assert after >= rho + params.margin - 1e-9
        tested += 1
    assert tested > 100


@pytest.mark.parametrize("cells", ["geodesic", "clipped"])
def test_two_rooms_lockstep_keeps_robots_in_the_free_space(cells):
    """A short two-room-10 run with each cell kind: no robot centre in the obstacles grown by
    r_robot, the summary's clearance reported; geodesic cells send robots toward the door."""
    from simworld.lockstep import run_lockstep
    from simworld.outputs.report.summary import build_summary
    from swarm.mission.scenario import load_scenario

    sc = dataclasses.replace(load_scenario("two-room-10"), cells=cells)
    rec = run_lockstep(sc, duration_s=1.0, frame_every_s=0.5)
    s = build_summary(rec)
    ws = rec.workspace
    clearance = np.asarray(ws.clearance(rec.poses[..., :2].reshape(-1, 2)))
    assert clearance.min() >= sc.params.r_robot
    assert s["safety"]["min_obstacle_clearance_m"] == pytest.approx(
        clearance.min() - sc.params.r_robot)
    assert s["safety"]["cells"] == cells and s["safety"]["contacts"] == 0
    assert all(f is None or len(f) >= 3 for f in rec.frames[0])
    if cells == "geodesic":
        # robot 5, the one nearest the wall (3.8, 3.0): its target is below it (the door side)
        target = rec.targets[1, 4]
        assert target[1] < rec.points[1, 4, 1]


def test_agent_rejects_unknown_cells_and_clipped_with_a_density():
    from swarm.agent import Agent, AgentParams
    from swarm.geometry import GaussianMixture

    with pytest.raises(ValueError, match="cells: expected one of geodesic, clipped"):
        AgentParams(cells="raster")
    mix = GaussianMixture([[1.0, 1.0]], [0.5], [1.0], 0.1)
    with pytest.raises(ValueError, match="clipped cells"):
        Agent(1, AgentParams(cells="clipped"), ROOM, mix)


def test_scenario_cells_key_is_checked():
    import tomllib
    from pathlib import Path

    from swarm.mission.scenario import ScenarioError, load_scenario, parse_scenario

    path = Path(__file__).resolve().parents[1] / "scenarios" / "two-room-10.toml"
    data = tomllib.loads(path.read_text())
    assert load_scenario("two-room-10").cells == "geodesic"
    data["workspace"]["cells"] = "voronoi"
    with pytest.raises(ScenarioError, match="workspace.cells: expected one of"):
        parse_scenario(data)


def test_cells_override_names_the_baseline_run():
    from simworld.run import with_cells
    from swarm.mission.scenario import load_scenario

    sc = load_scenario("two-room-10")
    assert with_cells(sc, None) is sc and with_cells(sc, "geodesic") is sc
    base = with_cells(sc, "clipped")
    assert base.cells == "clipped" and base.name == "two-room-10-clipped"


def test_decomposed_cost_changes_add_up_without_drift():
    """two-room-10 with ``[localisation] drift = false``: every measured point keeps its offset
    from the true one, the agents' cells give the run's own cost, and bench/rooms.py's three parts
    add up to each step's change, the drift part being rounding."""
    import sys
    from pathlib import Path

    from simworld.lockstep import run_lockstep
    from swarm.control import offset_point
    from swarm.mission.build import density_of
    from swarm.mission.scenario import load_scenario

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    from rooms import decompose

    sc = load_scenario("two-room-10")
    sc = dataclasses.replace(sc, localisation=dataclasses.replace(sc.localisation, drift=False))
    rec = run_lockstep(sc, duration_s=0.6, frame_every_s=0)
    err = rec.points - np.array([offset_point(p, sc.params.l) for p in rec.poses])
    assert np.allclose(err, err[0], rtol=0.0, atol=1e-12)
    assert np.all(np.hypot(*err[0].T) < rec.radii) and np.all(np.hypot(*err[0].T) > 0.0)
    out = decompose(rec, 0, density_of(sc))
    assert out["steps"] == len(rec.t) - 2
    assert out["cost_check_max_abs"] == 0.0 and out["sum_residual_max_abs"] < 1e-9
    assert abs(out["drift"]["max"]) < 1e-9 and abs(out["drift"]["sum"]) < 1e-9
    assert out["motion"]["sum"] < 0.0  # the robots spread out: the cost falls
