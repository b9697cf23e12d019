"""Motion in rooms with obstacles (issue 16, items 3-5): lockstep runs of a scenario with the
agents' geodesic cells and with the clipped-Euclidean baseline, on several seeds.

    python bench/rooms.py office-15 two-room-10 --seeds 3 --duration 60 [--jobs 2]
    python bench/rooms.py office-15 two-room-10 --duration 60 --zero-radii
    python bench/rooms.py office-15 two-room-10 --duration 60 --frozen-error [--decompose]

Per run it prints and writes (``--out``, default out/rooms, one JSON per run and rooms.json):
whether a true robot centre was ever in the eroded obstacle set (``ws.free_space(r_robot)``'s
complement, exact clearance below r_robot), ``min_obstacle_clearance_m``, the largest step-to-step
increase of the cost once the weights settle (the summary's weight settling time) against the
size of the cost, and the final cost of both kinds evaluated in the same metric: the geodesic
cost (eq. 7, g^2) of the final configuration, by ``geodesic_cells`` at the default (fine) leaf.

``--frozen-error``: the scenario's r_i kept, but no localisation drift (``[localisation] drift =
false``: each measured point is its true point plus the constant offset drawn at t = 0), geodesic
cells only, on every seed (the seed draws the offsets). ``--decompose`` splits each step's change
of the run's cost after the weights settle, H(P_k+1, w_k+1) - H(P_k, w_k) with P = X + e the
measured points (X true, e the error) and H the cost of the agents' cells (``room_partition``,
checked against the run's own cost), into the robots' motion with the error held fixed,
H(X_k+1 + e_k, w_k) - H(X_k + e_k, w_k), the drift, H(X_k+1 + e_k+1, w_k) - H(X_k+1 + e_k, w_k),
and the weights' change, H(P_k+1, w_k+1) - H(P_k+1, w_k): the three add up to the change.
Without ``--frozen-error``, ``--decompose`` runs the scenario's drifting error (files
``*-geodesic-drift-SEED.json``; with it ``*-geodesic-frozen-SEED.json``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def fleet_cost(ws, points: np.ndarray, radii: np.ndarray, weights: np.ndarray, density) -> float:
    """H (eq. 7, geodesic) of the agents' cells of one configuration, summed as the lockstep
    world sums its cost: ``room_partition`` (the agents' leaf, points moved into F)."""
    from simworld.lockstep import mass_and_second
    from swarm.rooms import room_partition

    total = 0.0
    for c in room_partition(ws, points, radii, weights, "geodesic", density):
        if not c.is_empty:
            mass, second = mass_and_second(c, density)
            total += second - c.weight * mass
    return total


def decompose(rec, k0: int, density) -> dict:
    """The cost changes after step ``k0`` split into motion, drift and weights (module
    docstring); ``cost_check_max_abs``: the largest |H(P_k, w_k) - the run's cost_k| over every
    tenth step (0: the same cells, so the three parts add up to the run's own changes)."""
    from swarm.control import offset_point

    sc = rec.scenario
    l = float(sc.params.l)
    ws, r = rec.workspace, rec.radii
    true_p = np.array([offset_point(rec.poses[k], l) for k in range(len(rec.t))])
    err = rec.points - true_p
    # the cells of step k use the weights published at step k - 1
    motion, drift, weights, total, check = [], [], [], [], 0.0
    for k in range(max(k0, 1), len(rec.t) - 1):
        w_k = rec.weights[k - 1]
        if k % 10 == 0:  # the run's cost is H of the same cells: checked every tenth step
            check = max(check, abs(fleet_cost(ws, rec.points[k], r, w_k, density) - rec.cost[k]))
        h_move = fleet_cost(ws, true_p[k + 1] + err[k], r, w_k, density)
        h_next_w_k = fleet_cost(ws, rec.points[k + 1], r, w_k, density)
        motion.append(h_move - rec.cost[k])
        drift.append(h_next_w_k - h_move)
        weights.append(rec.cost[k + 1] - h_next_w_k)
        total.append(rec.cost[k + 1] - rec.cost[k])
    m, d, wt, tot = (np.array(a) for a in (motion, drift, weights, total))

    def stats(a: np.ndarray) -> dict:
        return {"increases": int(np.sum(a > 0)), "max": float(a.max()) if len(a) else 0.0,
                "sum": float(a.sum()), "median_abs": float(np.median(np.abs(a))) if len(a) else 0.0}

    return {"steps": int(len(tot)), "cost_check_max_abs": check, "total": stats(tot),
            "motion": stats(m), "drift": stats(d), "weights": stats(wt),
            "sum_residual_max_abs": float(np.max(np.abs(m + d + wt - tot))) if len(tot) else 0.0,
            "increases_with_motion_increase": int(np.sum((tot > 0) & (m > 0))),
            "increases_with_drift_increase": int(np.sum((tot > 0) & (d > 0)))}


def one(name: str, cells: str, seed: int, duration: float, zero_radii: bool = False,
        frozen_error: bool = False, split: bool = False) -> dict:
    """One lockstep run and its measures; ``zero_radii``: every r_i = 0 (no localisation error,
    power cells: the setting of the cost guarantee); ``frozen_error``: the scenario's r_i, the
    error drawn at t = 0 kept (no drift); ``split``: ``decompose`` the cost changes."""
    from simworld.lockstep import run_lockstep
    from simworld.outputs.report.summary import build_summary
    from swarm.geometry.geodesic import geodesic_cells, geodesic_cost
    from swarm.mission.build import density_of
    from swarm.mission.scenario import load_scenario

    sc = load_scenario(name)
    sc = dataclasses.replace(sc, seed=seed, cells=cells)
    if zero_radii:
        sc = dataclasses.replace(sc, robots=tuple(dataclasses.replace(r, radius=0.0)
                                                  for r in sc.robots))
    if frozen_error:
        sc = dataclasses.replace(sc, localisation=dataclasses.replace(sc.localisation,
                                                                      drift=False))
    rec = run_lockstep(sc, duration_s=duration, frame_every_s=0)
    s = build_summary(rec)
    ws = rec.workspace
    r_robot = float(sc.params.r_robot)
    centres = rec.poses[..., :2].reshape(-1, 2)
    clearance = np.asarray(ws.clearance(centres))
    settled = s["settling_time_s"]["weights"]
    k0 = 0 if settled is None else int(np.searchsorted(rec.t, settled))
    inc = np.diff(rec.cost[k0:]) if len(rec.cost) - k0 > 1 else np.zeros(1)
    final = geodesic_cells(rec.points[-1], rec.radii, rec.weights[-1], ws)
    row = {
        "scenario": name, "cells": cells, "seed": seed, "duration_s": duration,
        "zero_radii": zero_radii, "frozen_error": frozen_error,
        "centre_in_eroded_obstacles": int(np.sum(clearance < r_robot)),
        "min_obstacle_clearance_m": s["safety"]["min_obstacle_clearance_m"],
        "contacts": s["safety"]["contacts"],
        "weights_settled_s": settled,
        "max_cost_increase_after_settling": float(inc.max()) if len(inc) else 0.0,
        "increases_after_settling": int(np.sum(inc > 0)),
        "steps_after_settling": int(len(inc)),
        "final_run_cost": float(rec.cost[-1]),
        "final_geodesic_cost": geodesic_cost(final),
        "empty_cell_steps": s["diagnostics"]["empty_cell"],
        "braked_steps": s["safety"]["braked_steps"],
        "wall_time_s": rec.wall_time_s,
    }
    if split:
        row["decomposition"] = decompose(rec, k0, density_of(sc))
    return row


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("scenarios", nargs="+")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--out", type=Path, default=Path("out/rooms"))
    ap.add_argument("--zero-radii", action="store_true",
                    help="every r_i = 0, geodesic cells only, one run per scenario (without "
                         "localisation error the seeds give the same run): the cost guarantee's "
                         "setting")
    ap.add_argument("--frozen-error", action="store_true",
                    help="the scenario's r_i, but no localisation drift (the error drawn at t = 0 "
                         "kept: a constant offset), geodesic cells only, every seed")
    ap.add_argument("--decompose", action="store_true",
                    help="split each step's cost change after settling into motion, drift and "
                         "weights (two more diagrams per step: slow); without --frozen-error: the "
                         "scenario's drifting error, geodesic cells, every seed")
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    if a.frozen_error or (a.decompose and not a.zero_radii):
        tag = "frozen" if a.frozen_error else "drift"
        runs: list[tuple] = [(n, "geodesic", s, a.duration, False, a.frozen_error, a.decompose)
                for n in a.scenarios for s in range(1, a.seeds + 1)]
        with ProcessPoolExecutor(max_workers=a.jobs) as pool:
            for row in pool.map(one, *zip(*runs)):
                (a.out / f"{row['scenario']}-geodesic-{tag}-{row['seed']}.json").write_text(
                    json.dumps(row, indent=1))
                print(json.dumps(row), flush=True)
        return 0
    if a.zero_radii:
        for n in a.scenarios:
            row = one(n, "geodesic", 1, a.duration, True, False, a.decompose)
            (a.out / f"{n}-geodesic-r0.json").write_text(json.dumps(row, indent=1))
            print(json.dumps(row), flush=True)
        return 0
    jobs = [(n, c, s, a.duration) for n in a.scenarios for s in range(1, a.seeds + 1)
            for c in ("geodesic", "clipped")]
    rows = []
    with ProcessPoolExecutor(max_workers=a.jobs) as pool:
        for row in pool.map(one, *zip(*jobs)):
            rows.append(row)
            (a.out / f"{row['scenario']}-{row['cells']}-{row['seed']}.json").write_text(
                json.dumps(row, indent=1))
            print(json.dumps(row), flush=True)
    (a.out / "rooms.json").write_text(json.dumps(rows, indent=1))
    for n in a.scenarios:
        for s in range(1, a.seeds + 1):
            g = next(r for r in rows if r["scenario"] == n and r["seed"] == s
                     and r["cells"] == "geodesic")
            c = next(r for r in rows if r["scenario"] == n and r["seed"] == s
                     and r["cells"] == "clipped")
            gain = 1.0 - g["final_geodesic_cost"] / c["final_geodesic_cost"]
            print(f"{n} seed {s}: final geodesic cost {g['final_geodesic_cost']:.2f} (geodesic) vs "
                  f"{c['final_geodesic_cost']:.2f} (clipped): {100 * gain:+.1f} % lower")
    return 0


if __name__ == "__main__":
    sys.exit(main())
