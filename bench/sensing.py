"""Realistic sensing: the estimator targets and the cost of the Kobuki model.

Usage: python bench/sensing.py [--runs DIR ...] [--seeds N] [--duration S] [--jobs J] [--repeat R]
       [--timing-only]

Prints (1) for each compare output (the ``results.csv`` and ``table.md`` written by ``simworld
compare SCENARIO --seeds N``; with no ``--runs``, paper-15 and turtlebot-2 are run here over
``--seeds`` seeds) the targets
of our estimator "wls" with kobuki sensing (estimate settling median <= 2 s, steady-state error
median <= 0.5 % and 95th percentile <= 1.5 %, the weak robot's region ratio within 2 % of its
ideal-sensing value; kobuki-harsh error median <= 1.5 %), beside the paper's HNN and the gradient
base law on the same runs (the baseline); (2) the CPU time of lockstep paper-15 with kobuki
sensing against ideal sensing, measured here in the same run (median of ``--repeat``
alternating pairs after a warm-up; target <= 1.3x), with the wall times and the load average
beside it (CPU time is what the target counts: other jobs share the machine's cores).
``--timing-only`` skips (1). Exit code 0 when every target is met.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a clone, no install

from simworld import sensing_compare as sc_cmp  # noqa: E402
from simworld.experiments.table import read_table  # noqa: E402
from simworld.lockstep import run_lockstep  # noqa: E402
from swarm.mission.scenario import load_scenario  # noqa: E402
from swarm.mission.sensing import sensing_preset  # noqa: E402

TARGET_TIME_RATIO = 1.3


def estimator_targets(name: str, lines: list[dict]) -> bool:
    """Print the targets of one scenario's compare; True when all are met."""
    ok = True
    print(f"{name}:")
    for what, value, met in sc_cmp.verdicts(lines):
        print(f"  {what}: {value} ({'met' if met else 'not met'})")
        ok = ok and bool(met)
    for s in lines:
        if s["preset"] != "ideal" and s["estimator"] != "wls":
            print(f"  baseline {s['estimator']} with {s['preset']}: error median "
                  f"{100 * (s['error_median'] or 0):.2f} %, p95 {100 * (s['error_p95'] or 0):.2f} %, "
                  f"settling median {s['settling_median_s']} s over {s['seeds']} seeds")
    return ok


def load_text() -> str:
    """The load average (1, 5, 15 min) of the machine, for the figures beside it."""
    return "load average " + ", ".join(f"{x:.2f}" for x in os.getloadavg())


def time_ratio(repeat: int, duration: float, estimator: str = "hnn") -> float:
    """Median CPU time ratio kobuki / ideal of lockstep paper-15 (alternating pairs, after a
    0.5 s warm-up run of each) with ``estimator`` (``wls`` under kobuki sensing also fits the
    drive's lag: its own cost). The wall times are printed beside."""
    sc = load_scenario("paper-15")
    worlds = {p: dataclasses.replace(sc, sensing=sensing_preset(p)) for p in ("ideal", "kobuki")}
    for world in worlds.values():  # the kernels loaded (or compiled) outside the timing
        run_lockstep(world, estimator, duration_s=0.5, frame_every_s=0)
    ratios = []
    for _ in range(repeat):
        cpu, walls = {}, {}
        for preset, world in worlds.items():
            c0 = time.process_time()
            rec = run_lockstep(world, estimator, duration_s=duration, frame_every_s=0)
            cpu[preset] = time.process_time() - c0
            walls[preset] = rec.wall_time_s
        ratios.append(cpu["kobuki"] / cpu["ideal"])
        print(f"  paper-15 {duration:g} s, {estimator}: CPU ideal {cpu['ideal']:.2f} s, kobuki "
              f"{cpu['kobuki']:.2f} s, ratio {ratios[-1]:.2f} (wall {walls['ideal']:.2f} / "
              f"{walls['kobuki']:.2f} s; {load_text()})")
    return float(np.median(ratios))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", action="append", type=Path, default=[],
                    help="a simworld compare --seeds output folder (repeatable)")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--timing-only", action="store_true",
                    help="only the lockstep cost of the Kobuki model (2)")
    args = ap.parse_args()
    ok = True
    if args.timing_only:
        pass
    elif args.runs:
        for folder in args.runs:
            title = (folder / "table.md").read_text().split("\n", 1)[0]  # name: `command`
            ok = estimator_targets(title, sc_cmp.summarise(read_table(folder / "results.csv"))) \
                and ok
    else:
        for name in ("paper-15", "turtlebot-2"):
            seed = load_scenario(name).seed
            rows = sc_cmp.run_all(name, range(seed, seed + args.seeds),
                                  duration_s=args.duration, jobs=args.jobs)
            ok = estimator_targets(f"{name} ({args.seeds} seeds, {args.duration:g} s)",
                                   sc_cmp.summarise(rows)) and ok
    print("lockstep cost of the Kobuki model:")
    met = True
    for estimator in ("hnn", "wls"):
        ratio = time_ratio(args.repeat, args.duration, estimator)
        met = met and ratio <= TARGET_TIME_RATIO
        print(f"  kobuki / ideal CPU time, {estimator}: {ratio:.2f} (target <= "
              f"{TARGET_TIME_RATIO}) ({'met' if ratio <= TARGET_TIME_RATIO else 'not met'})")
    return 0 if ok and met else 1


if __name__ == "__main__":
    sys.exit(main())
