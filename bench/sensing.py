"""Realistic sensing: the estimator targets and the cost of the Kobuki model.

Usage: python bench/sensing.py [--runs DIR ...] [--seeds N] [--duration S] [--jobs J] [--repeat R]
       [--pairs P] [--baseline DIR] [--timing-only]

Prints (1) for each compare output (the ``results.csv`` and ``table.md`` written by ``simworld
compare SCENARIO --seeds N``; with no ``--runs``, paper-15 and turtlebot-2 are run here over
``--seeds`` seeds) the targets
of our estimator "wls" with kobuki sensing (estimate settling median <= 2 s, steady-state error
median <= 0.5 % and 95th percentile <= 1.5 %, the weak robot's region ratio within 2 % of its
ideal-sensing value; kobuki-harsh error median <= 1.5 %), beside the paper's HNN and the gradient
base law on the same runs (the baseline); (2) the CPU time of lockstep paper-15 (``--duration``
s) with kobuki sensing against ideal sensing, for hnn and wls (target <= 1.3x): ``--repeat``
rounds, each a fresh process per estimator that first warms the kernels (its warm-up and compile
time reported apart) and then times ``--pairs`` pairs (two runs of each preset, ABBA order) on
the process's CPU clock; the median of the pairs' ratios with its IQR and range, and the load average beside
every figure (other jobs share the machine's cores: CPU time is what the target counts). With
``--baseline DIR`` (another checkout, e.g. ``git archive BASE | tar -x -C DIR``) the same is
measured on that tree's code in the same run, the rounds alternating between the trees, and
printed beside. ``--timing-only`` skips (1). Exit code 0 when every target is met.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a clone, no install

from simworld import sensing_compare as sc_cmp  # noqa: E402
from simworld.experiments.table import read_table  # noqa: E402
from swarm.mission.scenario import load_scenario  # noqa: E402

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


#: The timing worker, run in a fresh process with PYTHONPATH at the tree it times (this clone or
#: ``--baseline``): it uses only what the base commit has. argv: estimator, duration (s), pairs.
#: Warm-up runs of both presets (0.5 s) load or compile the kernels first; their CPU time and
#: numba's compile time are reported apart. Then ``pairs`` pairs, each two runs of each preset in
#: the order ABBA (ideal, kobuki, kobuki, ideal; the next pair BAAB), each run timed on the
#: process's CPU clock: a drift of the process's speed over the pair cancels (the first timed
#: run of a process was found faster than the later ones). A pair's time per preset is the mean
#: of its two runs. Prints one JSON line.
WORKER = r"""
import dataclasses, json, sys, time
from simworld.lockstep import run_lockstep
from swarm.compile_progress import compile_seconds
from swarm.mission.scenario import load_scenario
from swarm.mission.sensing import sensing_preset
est, duration, pairs = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
sc = load_scenario("paper-15")
worlds = {p: dataclasses.replace(sc, sensing=sensing_preset(p)) for p in ("ideal", "kobuki")}
c0, k0 = time.process_time(), compile_seconds()
for world in worlds.values():
    run_lockstep(world, est, duration_s=0.5, frame_every_s=0)
out = {"warm_cpu_s": time.process_time() - c0, "compile_s": compile_seconds() - k0,
       "ideal": [], "kobuki": [], "compile_in_runs_s": 0.0}
for j in range(pairs):
    cpu = {"ideal": 0.0, "kobuki": 0.0}
    for preset in (("ideal", "kobuki", "kobuki", "ideal") if j % 2 == 0
                   else ("kobuki", "ideal", "ideal", "kobuki")):
        k1, c1 = compile_seconds(), time.process_time()
        run_lockstep(worlds[preset], est, duration_s=duration, frame_every_s=0)
        cpu[preset] += time.process_time() - c1
        out["compile_in_runs_s"] += compile_seconds() - k1
    for preset, total in cpu.items():
        out[preset].append(total / 2.0)
print(json.dumps(out))
"""


@dataclasses.dataclass
class Timing:
    """CPU times (s) of one tree's ideal and kobuki runs (paired by index) and its warm-up."""

    ideal: list[float] = dataclasses.field(default_factory=list)
    kobuki: list[float] = dataclasses.field(default_factory=list)
    warm_cpu_s: float = 0.0
    compile_s: float = 0.0

    @property
    def ratios(self) -> list[float]:
        """kobuki / ideal CPU time of every pair."""
        return [k / i for k, i in zip(self.kobuki, self.ideal)]


def run_worker(tree: Path, estimator: str, duration: float, pairs: int, into: Timing) -> None:
    """``pairs`` timed pairs of lockstep paper-15 in a fresh process on ``tree``'s code."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    done = subprocess.run([sys.executable, "-c", WORKER, estimator, str(duration), str(pairs)],
                          cwd=tree, env=env, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise SystemExit(f"timing worker on {tree} failed:\n{done.stderr[-2000:]}")
    got = json.loads(done.stdout.strip().splitlines()[-1])
    if got["compile_in_runs_s"] > 0.0:
        print(f"  note: {got['compile_in_runs_s']:.2f} s of compilation inside the timed runs "
              f"({tree})")
    into.ideal += got["ideal"]
    into.kobuki += got["kobuki"]
    into.warm_cpu_s += got["warm_cpu_s"]
    into.compile_s += got["compile_s"]


def spread(values: list[float]) -> str:
    """Median, interquartile range and range of ``values``, for the printed figures."""
    q1, med, q3 = np.percentile(values, [25, 50, 75])
    return (f"median {med:.2f}, IQR {q1:.2f}-{q3:.2f}, range {min(values):.2f}-{max(values):.2f}"
            f" over {len(values)}")


def time_ratios(trees: dict[str, Path], estimators: tuple[str, ...], duration: float,
                rounds: int, pairs: int) -> dict[tuple[str, str], Timing]:
    """CPU time of lockstep paper-15, kobuki against ideal sensing, for each tree and estimator:
    ``rounds`` rounds, each a fresh worker process per estimator and tree (the trees in turn,
    so that the machine's state moves them alike) timing ``pairs`` interleaved pairs."""
    out = {(t, e): Timing() for t in trees for e in estimators}
    for r in range(rounds):
        for est in estimators:
            names = list(trees) if r % 2 == 0 else list(reversed(trees))
            for name in names:
                timing = out[name, est]
                before = len(timing.ideal)
                run_worker(trees[name], est, duration, pairs, timing)
                for i, k in zip(timing.ideal[before:], timing.kobuki[before:]):
                    print(f"  [{name}] paper-15 {duration:g} s, {est}: CPU ideal {i:.2f} s, "
                          f"kobuki {k:.2f} s, ratio {k / i:.2f} ({load_text()})", flush=True)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", action="append", type=Path, default=[],
                    help="a simworld compare --seeds output folder (repeatable)")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=3,
                    help="rounds of the timing: a fresh process per estimator and tree each")
    ap.add_argument("--pairs", type=int, default=2,
                    help="pairs (ideal, kobuki, kobuki, ideal runs) per round and process")
    ap.add_argument("--baseline", type=Path, default=None,
                    help="another checkout (e.g. `git archive BASE | tar -x -C DIR`) timed "
                         "in the same run, its figures printed beside")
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
    print(f"lockstep cost of the Kobuki model (CPU time of the process; {load_text()}):")
    trees = {"this": Path(__file__).resolve().parents[1]}
    if args.baseline is not None:
        trees["baseline"] = args.baseline.resolve()
    estimators = ("hnn", "wls")
    timings = time_ratios(trees, estimators, args.duration, args.repeat, args.pairs)
    met = True
    for est in estimators:
        for name in trees:
            t = timings[name, est]
            ratio = float(np.median(t.ratios))
            verdict = ""
            if name == "this":
                met = met and ratio <= TARGET_TIME_RATIO
                verdict = (f" (target <= {TARGET_TIME_RATIO}: "
                           f"{'met' if ratio <= TARGET_TIME_RATIO else 'not met'})")
            print(f"  [{name}] kobuki / ideal CPU time, {est}: {spread(t.ratios)}{verdict}; CPU "
                  f"ideal median {np.median(t.ideal):.2f} s, kobuki {np.median(t.kobuki):.2f} s; "
                  f"warm-up {t.warm_cpu_s:.1f} s CPU, numba compiling in it {t.compile_s:.1f} s "
                  f"(wall)")
    print(f"  ({load_text()})")
    return 0 if ok and met else 1


if __name__ == "__main__":
    sys.exit(main())
