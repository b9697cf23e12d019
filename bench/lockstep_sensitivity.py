"""How far the lockstep world's own result moves under small disturbances: the yardstick for
"the fleet matches lockstep".

Usage: python bench/lockstep_sensitivity.py [SCENARIO ...] [--duration S]

For each scenario (default: paper-15, paper-15-5x5, hotspot-15, turtlebot-2) the lockstep run
is repeated with (a) another seed of the localisation error and (b) every start moved by a
seeded Gaussian of 1 mm, 1 cm and 3 cm per axis. Each line prints the largest final position
difference (m) and region-ratio difference against the undisturbed run. A fleet moves its robots
by a few cm against lockstep through timing alone (a control period at 0.65 m/s is 3 cm); where
lockstep itself moves by metres under such a disturbance, the scenario has several centroidal
configurations and a position-by-position comparison cannot hold.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a clone, no install

from simworld.lockstep import run_lockstep  # noqa: E402
from swarm.mission.scenario import load_scenario  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fleet import nudged  # noqa: E402


def differences(base, rec) -> tuple[float, float]:
    """Largest final position difference (m) and region-ratio difference of two recordings."""
    d = np.hypot(*(rec.points[-1] - base.points[-1]).T)
    r = np.abs(rec.areas[-1] - base.areas[-1]) / base.workspace.area
    return float(d.max()), float(r.max())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", nargs="*",
                    default=["paper-15", "paper-15-5x5", "hotspot-15", "turtlebot-2"])
    ap.add_argument("--duration", type=float, default=60.0, help="simulated s (default 60)")
    args = ap.parse_args()
    print("scenario        disturbance          positions (max)  ratios (max)")
    for name in args.scenarios:
        sc = load_scenario(name)
        base = run_lockstep(sc, duration_s=args.duration)
        cases = [("localisation seed + 1", replace(sc, seed=sc.seed + 1))]
        cases += [(f"starts moved {eps * 100:g} cm", nudged(sc, eps, seed=0))
                  for eps in (0.001, 0.01, 0.03)]
        for label, variant in cases:
            dpos, dratio = differences(base, run_lockstep(variant, duration_s=args.duration))
            print(f"{name:15s} {label:22s} {dpos:8.3f} m       {dratio:.4f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
