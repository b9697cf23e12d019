"""Geodesic guaranteed power cells in rooms (swarm.geometry.geodesic): accuracy against the
independent fine-grid reference of tests/geodesic_reference.py, and speed at 15 robots in
office-15 against that reference in the same run. Run by ``python bench/cells.py --geodesic``.

Targets: area and centroid within 1e-3 relative (centroid error over sqrt(area)) of the
reference on 50 random rooms (10 with --quick); median time per cell <= 2 ms at 15 robots in
office-15: one robot's own cell (``geodesic_cell``) at the agent's leaf, what an agent computes
every step, timed cell by cell, every cell of 8 configurations (16 without --quick) 5 times (9):
the verdict is the median over the runs of each run's median CPU time of this thread (the
machine is shared: wall times, the runs' spread and the load average are printed beside it),
with the fine leaf, the whole diagram and the fine-grid reference in the same run for
comparison. Exit code 0 when every target is met, 1 otherwise.
"""

from __future__ import annotations

import os
import time

import numpy as np
import shapely
from geodesic_reference import reference_cells, room_instance

from swarm.geometry import Workspace
from swarm.geometry.geodesic import LEAF_FRACTION, FreeSpaceGraph, geodesic_cell, geodesic_cells
from swarm.mission import load_scenario
from swarm.mission.build import workspace_of
from swarm.rooms import AGENT_LEAF_FRACTION

TARGET_REL = 1e-3
TARGET_PER_CELL_S = 2e-3
REF_H = 0.006  # m, reference pixel in the 3 m rooms (converged: tests/test_geodesic.py)


def office_configurations(count: int, seed: int = 16) -> tuple[Workspace, list[np.ndarray]]:
    """office-15's workspace, its initial sites and ``count - 1`` random fleets of 15 in the free
    space of the robots' centres."""
    sc = load_scenario("office-15")
    ws = workspace_of(sc)
    free = ws.free_space(sc.params.r_robot)
    rng = np.random.default_rng(seed)
    configs = [sc.poses()[:, :2].copy()]
    while len(configs) < count:
        pts: list[np.ndarray] = []
        while len(pts) < 15:
            q = rng.uniform(0, 10, 2)
            if shapely.contains_xy(free, q[0], q[1]) and all(np.hypot(*(q - s)) > 0.3 for s in pts):
                pts.append(q)
        configs.append(np.array(pts))
    return ws, configs


def time_cells(configs: list[np.ndarray], r: np.ndarray, w: np.ndarray, graph: FreeSpaceGraph,
               leaf: float | None) -> tuple[np.ndarray, np.ndarray]:
    """Wall and CPU time (s, this thread's) of ``geodesic_cell`` for every cell of every
    configuration, each call timed alone."""
    wall_t, cpu_t = [], []
    for p in configs:
        for i in range(len(p)):
            wall, cpu = time.perf_counter(), time.thread_time()
            geodesic_cell(i, p, r, w, graph, leaf=leaf)
            cpu_t.append(time.thread_time() - cpu)
            wall_t.append(time.perf_counter() - wall)
    return np.array(wall_t), np.array(cpu_t)


def run(quick: bool) -> int:
    n_rooms = 10 if quick else 50
    print(f"geodesic cells: {n_rooms} random rooms against the fine-grid reference (h = {REF_H} m)")
    worst_a = worst_c = 0.0
    bounds = []
    for seed in range(1000, 1000 + n_rooms):
        room, obstacles, p, r, w = room_instance(seed)
        ws = Workspace(shapely.get_coordinates(room.exterior)[:-1], obstacles)
        cells = geodesic_cells(p, r, w, ws)
        areas, cents = reference_cells(ws.free_polygon, p, r, w, REF_H)
        for c, a, cc in zip(cells, areas, cents):
            if a <= 0.0:
                continue
            worst_a = max(worst_a, abs(c.area - a) / a)
            worst_c = max(worst_c, float(np.hypot(*(c.centroid - cc))) / np.sqrt(a))
            bounds.append(c.area_bound / c.area if c.area > 0 else np.inf)
    print(f"  area relative error max {worst_a:.1e}; centroid error / sqrt(area) max {worst_c:.1e};"
          f" certified area bound / area median {np.median(bounds):.1e}")

    n_cfg = 8 if quick else 16
    runs = 5 if quick else 9
    ws, configs = office_configurations(n_cfg)
    graph = FreeSpaceGraph(ws.free_polygon)  # once per room, as a robot keeps it
    agent_leaf = graph.size * AGENT_LEAF_FRACTION
    r = np.full(15, 0.1)
    w = np.zeros(15)
    for p in configs:  # compile, and clip the room's boundary squares once (kept per room)
        geodesic_cells(p, r, w, graph, leaf=agent_leaf)
    geodesic_cell(0, configs[0], r, w, graph)
    load0 = os.getloadavg()
    # one robot's own cell, every cell of every configuration, ``runs`` times: the verdict is
    # the median over the runs of each run's median CPU time per cell (spread: least and most)
    agent_runs = [time_cells(configs, r, w, graph, agent_leaf) for _ in range(runs)]
    fine = time_cells(configs[:2], r, w, graph, None)
    diagram: tuple[list[float], list[float]] = ([], [])
    for p in configs:
        wall, cpu = time.perf_counter(), time.thread_time()
        geodesic_cells(p, r, w, graph, leaf=agent_leaf)
        diagram[1].append((time.thread_time() - cpu) / 15)
        diagram[0].append((time.perf_counter() - wall) / 15)
    refs = []
    for p in configs[:2]:
        start = time.perf_counter()
        reference_cells(ws.free_polygon, p, r, w, 0.02)
        refs.append((time.perf_counter() - start) / 15)
    load = tuple(max(a, b) for a, b in zip(load0, os.getloadavg()))
    run_cpu = np.array([np.median(cpu) for _, cpu in agent_runs])
    run_wall = np.array([np.median(wall) for wall, _ in agent_runs])
    all_wall = np.concatenate([wall for wall, _ in agent_runs])
    t_cpu, t_wall = float(np.median(run_cpu)), float(np.median(run_wall))
    t_ref = float(np.median(refs))
    print(f"office-15, 15 robots, {n_cfg} configurations, one cell at a time (geodesic_cell, "
          f"what an agent computes each step; free-space graph kept); load average "
          f"{load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (2 cores, shared; the most of before "
          f"and after the timing):")
    print(f"  agent's leaf {agent_leaf * 100:.1f} cm, {runs} runs of {len(agent_runs[0][0])} "
          f"cells: per cell, median of the runs' medians {t_cpu * 1e3:.2f} ms CPU (runs "
          f"{run_cpu.min() * 1e3:.2f}-{run_cpu.max() * 1e3:.2f}), {t_wall * 1e3:.2f} ms wall "
          f"(runs {run_wall.min() * 1e3:.2f}-{run_wall.max() * 1e3:.2f}); 90th percentile of "
          f"all {np.percentile(all_wall, 90) * 1e3:.2f} ms wall")
    print(f"  fine leaf {graph.size * LEAF_FRACTION * 100:.1f} cm, {len(fine[0])} cells: per cell "
          f"median {np.median(fine[1]) * 1e3:.2f} ms CPU, {np.median(fine[0]) * 1e3:.2f} ms wall")
    print(f"  whole diagram at the agent's leaf, per cell:    median "
          f"{np.median(diagram[0]) * 1e3:6.2f} ms wall ({np.median(diagram[1]) * 1e3:.2f} ms CPU; "
          f"the lockstep world's fleet, not one agent's step)")
    print(f"  fine-grid reference at 2 cm, per cell:          median {t_ref * 1e3:6.0f} ms wall "
          f"({t_ref / t_wall:.0f}x the agent's cell)")
    checks = [
        ("area within 1e-3 relative (max)", worst_a <= TARGET_REL, f"{worst_a:.1e}"),
        ("centroid within 1e-3 relative (max)", worst_c <= TARGET_REL, f"{worst_c:.1e}"),
        ("median per cell <= 2 ms at 15 robots in office-15 (agent's leaf, CPU)",
         t_cpu <= TARGET_PER_CELL_S,
         f"{t_cpu * 1e3:.2f} ms CPU, median of {runs} runs (runs {run_cpu.min() * 1e3:.2f}-"
         f"{run_cpu.max() * 1e3:.2f} ms; wall {t_wall * 1e3:.2f} ms) at load average "
         f"{load[0]:.1f}"),
    ]
    ok = True
    for label, passed, val in checks:
        ok &= bool(passed)
        print(f"[{'PASS' if passed else 'FAIL'}] {label}: {val}")
    print("all targets met" if ok else "TARGETS NOT MET")
    return 0 if ok else 1
