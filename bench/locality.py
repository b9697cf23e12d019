"""Local gossip in the lockstep world: cost per robot-second and deliveries per agent, local vs all.

Usage: python bench/locality.py [--duration S] [--sizes 50,200] [--skip-1000]
       python bench/locality.py --uncertified [--scenarios a,b] [--estimators hnn,base] [--against DIR]

Everything at 10 Hz control, in one run:

1. Cost per robot-second (CPU s of this process per robot per simulated s; wall time printed
   beside it) of paper-15 with all-to-all and with local gossip, and of scale-1000 with local
   gossip, ``--duration`` s each (default 60). Target: scale-1000 at most 1.5x paper-15 with
   local gossip (and all-to-all printed beside it). ``--repeat R`` runs the paper-15 local and
   scale-1000 pair R times, alternating, and compares the median ratio (other jobs on the
   machine move both).
2. Deliveries per agent per simulated second (neighbour rows each agent was handed) with local
   and all-to-all gossip, from the same runs plus scale-50 and scale-200 at paper-15's density.
   Target: local at N = 200 at most 1.5x the figure at N = 15 (paper-15).
3. Uncertified steps of every local run. Target: 0.

``--uncertified`` instead counts the uncertified steps of local gossip per bundled scenario and
estimator (``--scenarios``, ``--estimators``; 20 s each by default, at the scenario's own
control rate), with ``--against DIR`` the same runs of another checkout (the code before a
change) in the same invocation, side by side, and with ``--compare`` each local run against
the all-to-all run of this tree (bit for bit, or the largest difference per field). Target: 0
everywhere.

The all-to-all run of scale-1000 is not made (its deliveries are N - 1 per agent per step, and
its cost grows with N). Exit code 0 when every target is met. Timings on a shared machine are
noisy: the load average is printed beside every run.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a clone, no install

import numpy as np  # noqa: E402

from simworld.lockstep import run_lockstep  # noqa: E402
from swarm.mission.scenario import load_scenario  # noqa: E402

CONTROL_HZ = 10.0
TARGET_COST = 1.5  # scale-1000 local over paper-15 local, cost per robot-second
TARGET_DELIVERIES = 1.5  # local deliveries per agent-second, N = 200 over N = 15


def run(name: str, gossip: str, duration: float) -> dict[str, float]:
    """One lockstep run at 10 Hz: its cost per robot-second, deliveries and uncertified steps."""
    sc = replace(load_scenario(name), control_hz=CONTROL_HZ)
    run_lockstep(sc, duration_s=sc.dt, frame_every_s=0, gossip=gossip)  # warm the kernels
    load0 = os.getloadavg()[0]
    t0, c0 = time.perf_counter(), time.process_time()
    rec = run_lockstep(sc, duration_s=duration, frame_every_s=0, gossip=gossip)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    n = len(rec.ids)
    sim = float(rec.t[-1])
    out = {"n": n, "wall": wall, "cpu": cpu, "cost": cpu / n / sim,
           "deliveries": float(rec.deliveries or 0) / n / sim,
           "uncertified": rec.uncertified_steps}
    print(f"  {name:11s} {gossip:5s} N = {n:4d}: {cpu:7.1f} s CPU ({wall:7.1f} s wall) for "
          f"{sim:g} s, {out['cost'] * 1e3:6.2f} ms CPU per robot-second, "
          f"{out['deliveries']:7.1f} deliveries per agent-second, {rec.uncertified_steps} "
          f"uncertified steps; load {load0:.1f} -> {os.getloadavg()[0]:.1f}", flush=True)
    return out


#: The child of ``--against``: one local run of the checkout on sys.path, its figures as JSON.
CHILD = """
import json, sys, time
from simworld.lockstep import run_lockstep
from swarm.mission.scenario import load_scenario
c0 = time.process_time()
rec = run_lockstep(load_scenario(sys.argv[1]), sys.argv[2], duration_s=float(sys.argv[3]),
                   frame_every_s=0, gossip="local")
print(json.dumps({"uncertified": rec.uncertified_steps, "cpu": time.process_time() - c0,
                  "deliveries": float(rec.deliveries) / len(rec.ids) / float(rec.t[-1])}))
"""


def uncertified(name: str, estimator: str, duration: float,
                tree: Path | None = None) -> dict[str, float]:
    """One local lockstep run at the scenario's rate: uncertified steps, CPU s, deliveries per
    agent-second; with ``tree``, of that checkout (a child process with it on sys.path)."""
    if tree is None:
        c0 = time.process_time()
        rec = run_lockstep(load_scenario(name), estimator, duration_s=duration, frame_every_s=0,
                           gossip="local")
        return {"uncertified": rec.uncertified_steps, "cpu": time.process_time() - c0,
                "deliveries": float(rec.deliveries or 0) / len(rec.ids) / float(rec.t[-1])}
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run([sys.executable, "-c", CHILD, name, estimator, str(duration)],
                         env=env, cwd=tree, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


FIELDS = ("poses", "points", "targets", "k_hat", "weights", "areas", "cost", "commands")


def compare(name: str, estimator: str, duration: float) -> str:
    """The local run against the all-to-all one (this tree): "bit for bit" or the largest
    difference per field that differs."""
    sc = load_scenario(name)
    a = run_lockstep(sc, estimator, duration_s=duration, frame_every_s=0, gossip="all")
    b = run_lockstep(sc, estimator, duration_s=duration, frame_every_s=0, gossip="local")
    diff = {f: float(np.max(np.abs(getattr(a, f) - getattr(b, f)))) for f in FIELDS
            if not np.array_equal(getattr(a, f), getattr(b, f))}
    if not diff:
        return "local = all bit for bit"
    return "local vs all: " + ", ".join(f"{f} {v:.1e}" for f, v in diff.items())


def count_uncertified(args: argparse.Namespace) -> int:
    """``--uncertified``: the table of uncertified steps, this tree (and ``--against``)."""
    names = [s for s in args.scenarios.split(",") if s] or sorted(
        p.stem for p in (Path(__file__).resolve().parents[1] / "scenarios").glob("*.toml"))
    against = Path(args.against).resolve() if args.against else None
    print(f"uncertified steps, lockstep, local gossip, {args.duration:g} s per run"
          + (f"; before = {against}" if against else ""))
    total = 0
    for name in names:
        for est in (e for e in args.estimators.split(",") if e):
            load0 = os.getloadavg()[0]
            now = uncertified(name, est, args.duration)
            total += int(now["uncertified"])
            line = (f"  {name:13s} {est:8s} {int(now['uncertified']):4d} uncertified "
                    f"({now['cpu']:6.1f} s CPU, {now['deliveries']:6.1f} deliveries per "
                    f"agent-second)")
            if against is not None:
                old = uncertified(name, est, args.duration, against)
                line += (f" | before {int(old['uncertified']):4d} ({old['cpu']:6.1f} s CPU, "
                         f"{old['deliveries']:6.1f})")
            if args.compare:
                line += f" | {compare(name, est, args.duration)}"
            print(f"{line}; load {load0:.1f} -> {os.getloadavg()[0]:.1f}", flush=True)
    print(f"uncertified steps = 0 | {total} | {'yes' if total == 0 else 'NO'}")
    return 0 if total == 0 else 1


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--uncertified", action="store_true",
                    help="count uncertified steps per scenario and estimator instead")
    ap.add_argument("--scenarios", default="", help="with --uncertified (default: all bundled)")
    ap.add_argument("--estimators", default="hnn,base,wls", help="with --uncertified")
    ap.add_argument("--against", default="", help="with --uncertified: a checkout to compare")
    ap.add_argument("--compare", action="store_true",
                    help="with --uncertified: also compare each local run with all-to-all")
    ap.add_argument("--duration", type=float, default=60.0, help="simulated s per run")
    ap.add_argument("--sizes", default="50,200", help="scale-N scenarios for the deliveries")
    ap.add_argument("--skip-1000", action="store_true", help="no scale-1000 run (quick look)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="runs of the paper-15 local / scale-1000 pair, alternating")
    args = ap.parse_args()
    if args.uncertified:
        if "--duration" not in sys.argv:
            args.duration = 20.0
        return count_uncertified(args)
    if args.repeat < 1:
        ap.error("--repeat: at least 1")
    print(f"lockstep at {CONTROL_HZ:g} Hz, {args.duration:g} s per run; load average "
          f"{' '.join(f'{v:.1f}' for v in os.getloadavg())}")
    runs = {("paper-15", g): run("paper-15", g, args.duration) for g in ("all", "local")}
    for n in (int(s) for s in args.sizes.split(",") if s):
        for g in ("all", "local"):
            runs[(f"scale-{n}", g)] = run(f"scale-{n}", g, args.duration)
    ratios = []
    if not args.skip_1000:
        runs[("scale-1000", "local")] = run("scale-1000", "local", args.duration)
        ratios.append(runs[("scale-1000", "local")]["cost"] / runs[("paper-15", "local")]["cost"])
        for k in range(args.repeat - 1):
            small = runs[(f"paper-15 #{k + 2}", "local")] = run("paper-15", "local", args.duration)
            big = runs[(f"scale-1000 #{k + 2}", "local")] = run("scale-1000", "local",
                                                                  args.duration)
            ratios.append(big["cost"] / small["cost"])
    ok = True
    print("\ntarget | measured | met")
    base = runs[("paper-15", "local")]
    if ratios:
        ratio = statistics.median(ratios)
        met = ratio <= TARGET_COST
        ok &= met
        spread = f" (runs: {', '.join(f'{r:.2f}' for r in ratios)})" if len(ratios) > 1 else ""
        print(f"scale-1000 local CPU per robot-second <= {TARGET_COST}x paper-15 local | "
              f"{ratio:.2f}x{spread} (paper-15 all: "
              f"{runs[('paper-15', 'all')]['cost'] / base['cost']:.2f}x) | {'yes' if met else 'NO'}")
    if ("scale-200", "local") in runs:
        ratio = runs[("scale-200", "local")]["deliveries"] / base["deliveries"]
        met = ratio <= TARGET_DELIVERIES
        ok &= met
        print(f"local deliveries per agent-second, N = 200 <= {TARGET_DELIVERIES}x N = 15 | "
              f"{ratio:.2f}x ({runs[('scale-200', 'local')]['deliveries']:.1f} vs "
              f"{base['deliveries']:.1f}; all-to-all "
              f"{runs[('scale-200', 'all')]['deliveries']:.1f} vs "
              f"{runs[('paper-15', 'all')]['deliveries']:.1f}) | {'yes' if met else 'NO'}")
    unc = sum(int(r["uncertified"]) for (_, g), r in runs.items() if g == "local")
    ok &= unc == 0
    print(f"uncertified steps in the local runs = 0 | {unc} | {'yes' if unc == 0 else 'NO'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
