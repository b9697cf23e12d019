"""Lockstep simulation speed: paper-15 at 20 Hz for 60 s, and the cost per robot as fleets grow.

Usage: python bench/sim.py [--quick] [--repeat N]

Prints (1) the wall time of paper-15 for its full 60 s (target <= 3 s on one core; the median of
``--repeat`` runs, since the machine may be shared), beside the implementation before the
columnar agent path (BASELINE_PAPER_S), and (2) wall
time per simulated second for fleets of 15, 50, 100 and 200 robots spread on a grid at the same
area per robot as scale-100 (9 m^2), with the cost per robot-second beside it: with neighbour
pruning it must grow no faster than about linearly in the number of robots (target: the cost
per robot-second at 200 robots at most 2x that at 15). Exit code 0 when both targets are met.
The runs are in the setting the target and baseline were set in, the paper's: its HNN on the
executed twists (``--sensing ideal --estimator hnn``), not the defaults (``wls`` on paper-15's
``kobuki`` sensing, whose cost bench/sensing.py measures).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a clone, no install

from simworld.lockstep import run_lockstep  # noqa: E402
from swarm.mission.scenario import RobotSpec  # noqa: E402
from swarm.mission.scenario import load_scenario as load_file  # noqa: E402
from swarm.mission.sensing import sensing_preset  # noqa: E402

ESTIMATOR = "hnn"  # the paper's setting, with ideal sensing (load_scenario)

TARGET_PAPER_S = 3.0
#: paper-15, 60 s, before the columnar neighbour table and the fused agent kernel (commit
#: b48e431), median of 3 runs on the 2-core development machine (s).
BASELINE_PAPER_S = 3.90
TARGET_GROWTH = 2.0
AREA_PER_ROBOT = 9.0  # m^2, as in scale-100 (100 robots in 30 x 30 m)


def load_scenario(name: str):
    """The bundled scenario in the paper's setting: ideal sensing."""
    return replace(load_file(name), sensing=sensing_preset("ideal"))


def fleet(n: int, seed: int = 3):
    """paper-15's parameters with n robots on a jittered grid in a square of n * 9 m^2."""
    base = load_scenario("paper-15")
    side = math.sqrt(n * AREA_PER_ROBOT)
    cols = math.ceil(math.sqrt(n))
    rng = np.random.default_rng(seed)
    step = side / cols
    robots = []
    for k in range(n):
        x = (k % cols + 0.5) * step + rng.uniform(-0.2, 0.2) * step
        y = (k // cols + 0.5) * step + rng.uniform(-0.2, 0.2) * step
        gain = 0.5 if k % 7 == 0 else 1.0
        robots.append(RobotSpec(id=k + 1, pose=(x, y, float(rng.uniform(-math.pi, math.pi))),
                                gain=(gain, gain), radius=0.1))
    poly = ((0.0, 0.0), (side, 0.0), (side, side), (0.0, side))
    return replace(base, name=f"grid-{n}", polygon=poly, robots=tuple(robots))


def timed(sc, duration: float) -> float:
    run_lockstep(sc, ESTIMATOR, duration_s=sc.dt, frame_every_s=0)  # warm the compiled kernels
    t0 = time.perf_counter()
    run_lockstep(sc, ESTIMATOR, duration_s=duration, frame_every_s=0)
    return time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter runs (10 s of paper-15)")
    ap.add_argument("--repeat", type=int, default=3, help="paper-15 runs; the median counts")
    args = ap.parse_args(argv)
    paper = load_scenario("paper-15")
    dur = 10.0 if args.quick else paper.duration_s
    walls = [timed(paper, dur) for _ in range(max(1, args.repeat))]
    wall = float(np.median(walls))
    scaled = wall * paper.duration_s / dur
    runs = ", ".join(f"{w:.2f}" for w in walls)
    print(f"paper-15, {paper.n_robots} robots, {paper.control_hz:g} Hz control, {dur:g} s "
          f"simulated: {wall:.2f} s wall, median of {len(walls)} ({runs})"
          + (f" (x{paper.duration_s / dur:g} = {scaled:.2f} s for 60 s)" if args.quick else ""))
    print(f"  target <= {TARGET_PAPER_S:g} s; before the columnar agent path "
          f"{BASELINE_PAPER_S:.2f} s: {BASELINE_PAPER_S / scaled:.2f}x faster")
    print()
    print(f"{'robots':>6} {'workspace':>10} {'wall/sim s':>11} {'per robot-s':>12}")
    per_robot = {}
    sim_s = 2.0 if args.quick else 5.0
    for n in (15, 50, 100, 200):
        sc = fleet(n)
        w = timed(sc, sim_s) / sim_s
        per_robot[n] = w / n
        side = math.sqrt(n * AREA_PER_ROBOT)
        print(f"{n:>6} {side:>8.1f} m {w:>10.3f}s {w / n * 1e3:>10.2f}ms")
    growth = per_robot[200] / per_robot[15]
    print()
    ok1 = scaled <= TARGET_PAPER_S
    ok2 = growth <= TARGET_GROWTH
    print(f"[{'PASS' if ok1 else 'FAIL'}] paper-15 60 s in <= {TARGET_PAPER_S:g} s wall: "
          f"{scaled:.2f} s")
    print(f"[{'PASS' if ok2 else 'FAIL'}] cost per robot-second grows <= {TARGET_GROWTH:g}x from "
          f"15 to 200 robots: {growth:.2f}x")
    return 0 if ok1 and ok2 else 1


if __name__ == "__main__":
    sys.exit(main())
