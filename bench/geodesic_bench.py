"""Geodesic guaranteed power cells in rooms (swarm.geometry.geodesic): accuracy against the
independent fine-grid reference of tests/geodesic_reference.py, and speed at 15 robots in
office-15 against that reference in the same run. Run by ``python bench/cells.py --geodesic``.

Targets: area and centroid within 1e-3 relative (centroid error over sqrt(area)) of the
reference on 50 random rooms (10 with --quick); median time per cell <= 2 ms at 15 robots in
office-15. Exit code 0 when every target is met, 1 otherwise.
"""

from __future__ import annotations

import time

import numpy as np
import shapely
from geodesic_reference import reference_cells, room_instance

from swarm.geometry import Workspace
from swarm.geometry.geodesic import FreeSpaceGraph, geodesic_cells
from swarm.mission import load_scenario
from swarm.mission.build import workspace_of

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
    r = np.full(15, 0.1)
    w = np.zeros(15)
    geodesic_cells(configs[0], r, w, graph)  # compile
    ours = []
    for p in configs:
        start = time.perf_counter()
        geodesic_cells(p, r, w, graph)
        ours.append((time.perf_counter() - start) / 15)
    refs = []
    for p in configs[:2]:
        start = time.perf_counter()
        reference_cells(ws.free_polygon, p, r, w, 0.02)
        refs.append((time.perf_counter() - start) / 15)
    t_ours, t_ref = float(np.median(ours)), float(np.median(refs))
    print(f"office-15, 15 robots, {n_cfg} configurations: median per cell {t_ours * 1e3:.1f} ms "
          f"(all 15 cells of a configuration at once, free-space graph kept); fine-grid reference "
          f"at 2 cm: {t_ref * 1e3:.0f} ms per cell, {t_ref / t_ours:.1f}x slower")
    checks = [
        ("area within 1e-3 relative (max)", worst_a <= TARGET_REL, f"{worst_a:.1e}"),
        ("centroid within 1e-3 relative (max)", worst_c <= TARGET_REL, f"{worst_c:.1e}"),
        ("median per cell <= 2 ms at 15 robots in office-15", t_ours <= TARGET_PER_CELL_S,
         f"{t_ours * 1e3:.1f} ms"),
    ]
    ok = True
    for label, passed, val in checks:
        ok &= bool(passed)
        print(f"[{'PASS' if passed else 'FAIL'}] {label}: {val}")
    print("all targets met" if ok else "TARGETS NOT MET")
    return 0 if ok else 1
