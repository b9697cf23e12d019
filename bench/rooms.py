"""Motion in rooms with obstacles (issue 16, items 3-5): lockstep runs of a scenario with the
agents' geodesic cells and with the clipped-Euclidean baseline, on several seeds.

    python bench/rooms.py office-15 two-room-10 --seeds 3 --duration 60 [--jobs 2]
    python bench/rooms.py office-15 two-room-10 --duration 60 --zero-radii

Per run it prints and writes (``--out``, default out/rooms, one JSON per run and rooms.json):
whether a true robot centre was ever in the eroded obstacle set (``ws.free_space(r_robot)``'s
complement, exact clearance below r_robot), ``min_obstacle_clearance_m``, the largest step-to-step
increase of the cost once the weights settle (the summary's weight settling time) against the
size of the cost, and the final cost of both kinds evaluated in the same metric: the geodesic
cost (eq. 7, g^2) of the final configuration, by ``geodesic_cells`` at the default (fine) leaf.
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


def one(name: str, cells: str, seed: int, duration: float, zero_radii: bool = False) -> dict:
    """One lockstep run and its measures; ``zero_radii``: every r_i = 0 (no localisation error,
    power cells: the setting of the cost guarantee)."""
    from simworld.lockstep import run_lockstep
    from simworld.outputs.report.summary import build_summary
    from swarm.geometry.geodesic import geodesic_cells, geodesic_cost
    from swarm.mission.scenario import load_scenario

    sc = load_scenario(name)
    sc = dataclasses.replace(sc, seed=seed, cells=cells)
    if zero_radii:
        sc = dataclasses.replace(sc, robots=tuple(dataclasses.replace(r, radius=0.0)
                                                  for r in sc.robots))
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
    return {
        "scenario": name, "cells": cells, "seed": seed, "duration_s": duration,
        "zero_radii": zero_radii,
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
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    if a.zero_radii:
        for n in a.scenarios:
            row = one(n, "geodesic", 1, a.duration, True)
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
