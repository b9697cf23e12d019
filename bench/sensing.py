"""Realistic sensing: the estimator targets and the cost of the Kobuki model.

Usage: python bench/sensing.py [--runs DIR ...] [--seeds N] [--duration S] [--jobs J] [--repeat R]

Prints (1) for each compare output (the ``results.csv`` and ``table.md`` written by ``simworld
compare SCENARIO --seeds N``; with no ``--runs``, paper-15 and turtlebot-2 are run here over
``--seeds`` seeds) the targets
of our estimator "wls" with kobuki sensing (estimate settling median <= 2 s, steady-state error
median <= 0.5 % and 95th percentile <= 1.5 %, the weak robot's region ratio within 2 % of its
ideal-sensing value; kobuki-harsh error median <= 1.5 %), beside the paper's HNN and the gradient
base law on the same runs (the baseline); (2) the wall time of lockstep paper-15 with kobuki
sensing against ideal sensing, measured here in the same run (median of ``--repeat``
alternating pairs; target <= 1.3x). Timing on a shared machine is noisy. Exit code 0 when every
target is met.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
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


def time_ratio(repeat: int, duration: float, estimator: str = "hnn") -> float:
    """Median wall time ratio kobuki / ideal of lockstep paper-15 (alternating pairs) with
    ``estimator`` (``wls`` under kobuki sensing also fits the drive's lag: its own cost)."""
    sc = load_scenario("paper-15")
    ratios = []
    for _ in range(repeat):
        walls = {}
        for preset in ("ideal", "kobuki"):
            rec = run_lockstep(dataclasses.replace(sc, sensing=sensing_preset(preset)),
                               estimator, duration_s=duration, frame_every_s=0)
            walls[preset] = rec.wall_time_s
        ratios.append(walls["kobuki"] / walls["ideal"])
        print(f"  paper-15 {duration:g} s, {estimator}: ideal {walls['ideal']:.2f} s, kobuki "
              f"{walls['kobuki']:.2f} s, ratio {ratios[-1]:.2f}")
    return float(np.median(ratios))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", action="append", type=Path, default=[],
                    help="a simworld compare --seeds output folder (repeatable)")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    ok = True
    if args.runs:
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
        print(f"  kobuki / ideal wall time, {estimator}: {ratio:.2f} (target <= "
              f"{TARGET_TIME_RATIO}) ({'met' if ratio <= TARGET_TIME_RATIO else 'not met'})")
    return 0 if ok and met else 1


if __name__ == "__main__":
    sys.exit(main())
