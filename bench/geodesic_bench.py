"""Geodesic guaranteed power cells in rooms (swarm.geometry.geodesic): accuracy against the
independent fine-grid reference of tests/geodesic_reference.py, and speed at 15 robots in
office-15 against that reference in the same run. Run by ``python bench/cells.py --geodesic``.

Targets: area and centroid within 1e-3 relative (centroid error over sqrt(area)) of the
reference on 50 random rooms (10 with --quick); median time per cell <= 2 ms at 15 robots in
office-15: one robot's own cell (``geodesic_cell``) at the agent's leaf, what an agent computes
every step, timed cell by cell (wall clock; the CPU time beside it, as the machine is shared),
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

    n_cfg = 4 if quick else 12
    ws, configs = office_configurations(n_cfg)
    graph = FreeSpaceGraph(ws.free_polygon)  # once per room, as a robot keeps it
    agent_leaf = graph.size * AGENT_LEAF_FRACTION
    r = np.full(15, 0.1)
    w = np.zeros(15)
    for p in configs:  # compile, and clip the room's boundary squares once (kept per room)
        geodesic_cells(p, r, w, graph, leaf=agent_leaf)
    geodesic_cell(0, configs[0], r, w, graph)
    load = os.getloadavg()
    own = {"agent": ([], []), "fine": ([], [])}
    for name, leaf in (("agent", agent_leaf), ("fine", None)):
        for p in configs if name == "agent" else configs[:2]:
            for i in range(15):
                wall, cpu = time.perf_counter(), time.thread_time()
                geodesic_cell(i, p, r, w, graph, leaf=leaf)
                own[name][1].append(time.thread_time() - cpu)
                own[name][0].append(time.perf_counter() - wall)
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
    load = tuple(max(a, b) for a, b in zip(load, os.getloadavg()))
    t_ours = float(np.median(own["agent"][0]))
    t_ref = float(np.median(refs))
    print(f"office-15, 15 robots, {n_cfg} configurations, one cell at a time (geodesic_cell, "
          f"what an agent computes each step; free-space graph kept); load average "
          f"{load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (2 cores, shared):")
    for name, label in (("agent", f"agent's leaf {agent_leaf * 100:.1f} cm"),
                        ("fine", f"fine leaf {graph.size * LEAF_FRACTION * 100:.1f} cm")):
        wall_t, cpu_t = np.array(own[name][0]), np.array(own[name][1])
        print(f"  {label:<22} per cell: median {np.median(wall_t) * 1e3:6.2f} ms wall "
              f"({np.median(cpu_t) * 1e3:.2f} ms CPU), 90th percentile "
              f"{np.percentile(wall_t, 90) * 1e3:.2f} ms, {len(wall_t)} cells")
    print(f"  whole diagram at the agent's leaf, per cell:    median "
          f"{np.median(diagram[0]) * 1e3:6.2f} ms wall ({np.median(diagram[1]) * 1e3:.2f} ms CPU; "
          f"the lockstep world's fleet, not one agent's step)")
    print(f"  fine-grid reference at 2 cm, per cell:          median {t_ref * 1e3:6.0f} ms wall "
          f"({t_ref / t_ours:.0f}x the agent's cell)")
    checks = [
        ("area within 1e-3 relative (max)", worst_a <= TARGET_REL, f"{worst_a:.1e}"),
        ("centroid within 1e-3 relative (max)", worst_c <= TARGET_REL, f"{worst_c:.1e}"),
        ("median per cell <= 2 ms at 15 robots in office-15 (agent's leaf, wall)",
         t_ours <= TARGET_PER_CELL_S,
         f"{t_ours * 1e3:.2f} ms wall at load average {load[0]:.1f} (CPU of this thread "
         f"{float(np.median(own['agent'][1])) * 1e3:.2f} ms: "
         f"{'within' if np.median(own['agent'][1]) <= TARGET_PER_CELL_S else 'above'} 2 ms)"),
    ]
    ok = True
    for label, passed, val in checks:
        ok &= bool(passed)
        print(f"[{'PASS' if passed else 'FAIL'}] {label}: {val}")
    print("all targets met" if ok else "TARGETS NOT MET")
    return 0 if ok else 1
