"""The cluster engine's overhead against the local pool on the same campaign of lockstep runs.

Usage: python bench/campaigns.py [--runs N] [--scenario NAME] [--duration S] [--workers W]
                                [--repeat R]
       python bench/campaigns.py --suite NAME [--seeds N] [--workers W]
       python bench/campaigns.py --compare SCENARIO [--seeds N] [--duration S] [--workers W]

Runs the campaign (N seeds of the scenario, S s of scenario time each) R times on each
executor, alternating, in fresh folders: on the local process pool (``--jobs W``, the baseline;
it starts its workers on every pass, as every ``simworld experiments`` call does) and on a Dask
LocalCluster of W worker processes started here once (``--cluster``; a cluster outlives its
campaigns). Prints each wall time, the cluster's start-up, the engine's overhead against the
pool as a share of the pool's wall time with both cold (the first passes, the cluster's
start-up counted; target < 10 %), best pass against best pass (the cluster's workers then warm),
and whether both gave the same results.csv (wall times left out). Needs the ``[cluster]``
extra. The machine's load moves these figures: run it alone.

With ``--suite``, the campaign is a fault suite (``simworld experiments NAME``), run once on
each executor (a suite takes minutes): the pool first, then the cluster. Fleet runs are real
time, so their metrics differ from one run to the next on any executor; what must be identical
is the table's runs and parameters (run ids, cases, seeds, severities, ...) and every run's
verdict. It prints those, the columns whose values differed, and the overhead as above (the
cluster's start-up counted).

With ``--compare``, the campaign is issue 13's comparison (``simworld compare SCENARIO --seeds
N``: every estimator x sensing preset x seed, lockstep), run once on each executor, the pool
first. Lockstep runs are deterministic per seed, so both results.csv must be identical, wall
times aside.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a clone, no install

from simworld.experiments.executor import execute  # noqa: E402
from simworld.experiments.lockstep_task import LockstepRun, lockstep_tasks  # noqa: E402
from simworld.experiments.table import table_text  # noqa: E402

TARGET = 0.10


def _table(rows: list[dict]) -> str:
    return table_text([{k: v for k, v in r.items() if k != "wall_s"} for r in rows])


def start_cluster(workers: int):
    """A Dask LocalCluster of ``workers`` one-thread worker processes, and its start-up (s)."""
    from distributed import LocalCluster

    t0 = time.perf_counter()
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address=None)
    return cluster, time.perf_counter() - t0


#: Columns of a suite's table that are the runs' data, not their (real-time) measurements.
SUITE_KEYS = ("run_id", "case", "fault", "seed_index", "seed", "severity", "at_s", "window_s",
              "robot", "baseline_run")


def suite_bench(name: str, seeds: int | None, workers: int, keep: Path | None = None) -> int:
    """The fault suite ``name`` on the pool and on a Dask LocalCluster (module docstring)."""
    from simworld.experiments.runner import run_suite
    from simworld.experiments.suite import load_suite
    from simworld.experiments.table import flat_row

    suite = load_suite(name)
    quiet = lambda text: None  # noqa: E731
    with tempfile.TemporaryDirectory() as scratch:
        tmp = keep if keep is not None else Path(scratch)  # --keep: the runs' outputs stay
        t0 = time.perf_counter()
        local = run_suite(suite, Path(tmp) / "pool", seeds, jobs=workers, say=quiet)
        pool_s = time.perf_counter() - t0
        cluster, start_s = start_cluster(workers)
        try:
            t0 = time.perf_counter()
            remote = run_suite(suite, Path(tmp) / "cluster", seeds, cluster=cluster.scheduler_address,
                               say=quiet)
            cluster_s = time.perf_counter() - t0
        finally:
            cluster.close()
    a, b = [flat_row(r) for r in local], [flat_row(r) for r in remote]
    keys = lambda rows: [{k: r.get(k) for k in SUITE_KEYS} for r in rows]  # noqa: E731
    same_runs = keys(a) == keys(b)
    verdicts = [(x["run_id"], x.get("passed"), y.get("passed"), x.get("failed_checks"),
                 y.get("failed_checks")) for x, y in zip(a, b)]
    same_verdicts = same_runs and all(p == q for _, p, q, _, _ in verdicts)
    differ = sorted({k for x, y in zip(a, b) for k in set(x) | set(y)
                     if k != "wall_s" and x.get(k) != y.get(k)})
    print(f"suite {suite.name}: {len(a)} runs, {workers} workers, once on each executor")
    print(f"local pool (--jobs {workers}, baseline): {pool_s:.1f} s, "
          f"{sum(bool(x.get('passed')) for x in a)}/{len(a)} passed")
    print(f"Dask cluster (--cluster): {cluster_s:.1f} s + {start_s:.1f} s start-up, "
          f"{sum(bool(y.get('passed')) for y in b)}/{len(b)} passed")
    over = (cluster_s + start_s - pool_s) / pool_s
    print(f"engine overhead (the cluster's start-up counted): {over:+.1%} of the pool's wall "
          f"time; target < {TARGET:.0%}: {'met' if over < TARGET else 'NOT met'}")
    # The load moves every run's own wall time (a fleet's start-up, a slow shutdown): the
    # workers' idle share, time a worker held no run, is the executor's own cost.
    own: dict[str, float] = {}
    for what, rows, wall in (("pool", a, pool_s), ("cluster", b, cluster_s + start_s)):
        busy = sum(float(r.get("wall_s") or 0.0) for r in rows)
        own[what] = wall - busy / workers
        print(f"{what}: the runs' own wall time {busy:.1f} s (mean {busy / max(1, len(rows)):.1f} s "
              f"a run); the executor's own time {own[what]:.1f} s (wall less the runs' time "
              f"over {workers} workers)")
    engine = (own["cluster"] - own["pool"]) / pool_s
    print(f"the engine's overhead from the executors' own times (start-up counted): "
          f"{engine:+.1%} of the pool's wall time; target < {TARGET:.0%}: "
          f"{'met' if engine < TARGET else 'NOT met'}")
    if keep is not None:
        print(f"outputs kept in {keep}")
    print(f"same runs and parameters: {'yes' if same_runs else 'NO'}; same verdict for every "
          f"run: {'yes' if same_verdicts else 'NO'}")
    for rid, p, q, fp, fq in verdicts:
        if p != q:
            print(f"  verdict differs: {rid}: pool {p} ({fp or 'no failed check'}), cluster {q} "
                  f"({fq or 'no failed check'})")
    print(f"columns whose values differ (real-time measurements): {len(differ)} of "
          f"{len({k for x in a for k in x})}: {', '.join(differ[:12])}"
          + (" ..." if len(differ) > 12 else ""))
    return 0 if same_verdicts else 1


def compare_bench(scenario: str, seeds: int, duration: float | None, workers: int,
                  repeat: int) -> int:
    """Issue 13's comparison of ``scenario`` on the pool and on a Dask LocalCluster (module
    docstring), ``repeat`` passes of each, alternating: same table, and the engine's overhead.
    Beside each pass's wall time it prints the runs' own wall time: when that grew too, the
    machine's load moved, not the engine."""
    from simworld.sensing_compare import run_all
    from swarm.mission.scenario import load_scenario

    first = load_scenario(scenario).seed
    seed_range = range(first, first + seeds)
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]  # noqa: E731
    own = lambda rows: sum(float(r.get("wall_s") or 0.0) for r in rows)  # noqa: E731
    pool_s: list[float] = []
    cluster_s: list[float] = []
    same, errors, reference = True, 0, None
    idle: dict[str, list[float]] = {"pool": [], "cluster": []}
    with tempfile.TemporaryDirectory() as tmp:
        cluster, start_s = start_cluster(workers)
        try:
            for k in range(repeat):
                for what, walls in (("pool", pool_s), ("cluster", cluster_s)):
                    t0 = time.perf_counter()
                    rows = run_all(scenario, seed_range, duration_s=duration, jobs=workers,
                                   out=Path(tmp) / f"{what}{k}",
                                   cluster=cluster.scheduler_address if what == "cluster"
                                   else None)
                    walls.append(time.perf_counter() - t0)
                    reference = reference if reference is not None else strip(rows)
                    same = same and strip(rows) == reference
                    errors += sum(bool(r.get("error")) for r in rows)
                    idle[what].append(walls[-1] - own(rows) / workers)
                    print(f"pass {k + 1} {what}: {walls[-1]:.1f} s, the runs' own wall time "
                          f"{own(rows):.1f} s over {len(rows)} runs, the executor's own "
                          f"{idle[what][-1]:.1f} s", flush=True)
        finally:
            cluster.close()
    print(f"compare {scenario}: {len(reference or [])} runs ({seeds} seeds x presets x "
          f"estimators), {workers} workers, {repeat} passes of each executor, alternating; "
          f"runs with an error: {errors}; cluster start-up {start_s:.1f} s")
    cold = (cluster_s[0] + start_s - pool_s[0]) / pool_s[0]
    best = (min(cluster_s) - min(pool_s)) / min(pool_s)
    print(f"engine overhead, first passes (the cluster's start-up counted): {cold:+.1%} of the "
          f"pool's wall time; best pass against best pass: {best:+.1%}; target < {TARGET:.0%}: "
          f"{'met' if cold < TARGET else 'NOT met'} (on the first passes)")
    # The executor's own time (wall time less the runs' own wall time spread over the
    # workers: start-up, hand-out, results, idle workers at the end) does not grow with the
    # machine's load the way the runs do.
    engine = (idle["cluster"][0] + start_s - idle["pool"][0]) / pool_s[0]
    print(f"the executor's own time, first passes: pool {idle['pool'][0]:.1f} s, cluster "
          f"{idle['cluster'][0]:.1f} s + {start_s:.1f} s start-up: the engine's overhead "
          f"{engine:+.1%} of the pool's wall time (target < {TARGET:.0%}: "
          f"{'met' if engine < TARGET else 'NOT met'})")
    print(f"same results.csv on every pass, wall times aside: {'yes' if same else 'NO'}")
    return 0 if same and not errors else 1


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=12)
    ap.add_argument("--scenario", default="paper-15")
    ap.add_argument("--duration", type=float, default=4.0, help="scenario time per run (s)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=2, help="passes of each executor")
    ap.add_argument("--suite", default=None, help="a fault suite instead (e.g. full, smoke)")
    ap.add_argument("--seeds", type=int, default=None,
                    help="with --suite: seeds per case; with --compare: seeds (default 20)")
    ap.add_argument("--keep", type=Path, default=None, metavar="DIR",
                    help="with --suite: keep the runs' outputs in DIR (pool/, cluster/)")
    ap.add_argument("--compare", default=None, metavar="SCENARIO",
                    help="issue 13's comparison of SCENARIO instead")
    a = ap.parse_args()
    try:
        import distributed  # noqa: F401 - the cluster engine is needed for every bench here
    except ImportError:
        print("needs Dask distributed: pip install '.[cluster]'", file=sys.stderr)
        return 2
    if a.suite is not None:
        return suite_bench(a.suite, a.seeds, a.workers, a.keep)
    if a.compare is not None:
        duration = a.duration if "--duration" in sys.argv else None  # the scenario's own
        return compare_bench(a.compare, a.seeds or 20, duration, a.workers, a.repeat)
    runs = [LockstepRun(a.scenario, seed, a.duration) for seed in range(a.runs)]
    quiet = lambda text: None  # noqa: E731
    pool_s, cluster_s, same = [], [], True
    with tempfile.TemporaryDirectory() as tmp:
        cluster, start_s = start_cluster(a.workers)
        try:
            for k in range(a.repeat):  # alternating, so that a load change hits both
                t0 = time.perf_counter()
                local = execute(lockstep_tasks(runs), Path(tmp) / f"pool{k}", jobs=a.workers,
                                say=quiet)
                pool_s.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                remote = execute(lockstep_tasks(runs), Path(tmp) / f"cluster{k}",
                                 cluster=cluster.scheduler_address, say=quiet)
                cluster_s.append(time.perf_counter() - t0)
                same = same and _table(local) == _table(remote)
        finally:
            cluster.close()
    print(f"campaign: {a.runs} lockstep runs of {a.scenario}, {a.duration:g} s each, "
          f"{a.workers} workers, {a.repeat} passes each (alternating)")
    print("local pool (--jobs, baseline; starts its workers each pass): "
          + ", ".join(f"{x:.1f} s" for x in pool_s))
    print("Dask cluster (--cluster):  " + ", ".join(f"{x:.1f} s" for x in cluster_s)
          + f"; the cluster took {start_s:.1f} s to start (once, before the first pass)")
    # Like for like: both cold (the pool's first pass starts its workers, the cluster's first
    # pass is counted with the cluster's start-up); later cluster passes have warm workers.
    first = (cluster_s[0] + start_s - pool_s[0]) / pool_s[0]
    warm = (min(cluster_s) - min(pool_s)) / min(pool_s)
    print(f"engine overhead, both cold (first pass, the cluster's start-up counted): "
          f"{first:+.1%} of the pool's wall time; target < {TARGET:.0%}: "
          f"{'met' if first < TARGET else 'NOT met'}")
    print(f"best pass against best pass (the cluster's workers warm): {warm:+.1%}")
    print(f"same results.csv (wall times aside): {'yes' if same else 'NO'}")
    return 0 if same else 1

if __name__ == "__main__":
    sys.exit(main())
