"""The cluster engine's overhead against the local pool on the same campaign of lockstep runs.

Usage: python bench/campaigns.py [--runs N] [--scenario NAME] [--duration S] [--workers W]

Runs the campaign (N seeds of the scenario, S s of scenario time each) twice, in fresh
folders: on the local process pool (``--jobs W``, the baseline) and on a Dask LocalCluster of W
worker processes started here (``--cluster``). Both pay for starting their workers. Prints each
wall time, the cluster's start-up (apart), the overhead of the engine against the pool as a
share of the pool's wall time (target < 10 %), and whether both gave the same results.csv
(wall times left out). Needs the ``[cluster]`` extra.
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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=12)
    ap.add_argument("--scenario", default="paper-15")
    ap.add_argument("--duration", type=float, default=4.0, help="scenario time per run (s)")
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    try:
        from distributed import LocalCluster
    except ImportError:
        print("needs Dask distributed: pip install '.[cluster]'", file=sys.stderr)
        return 2
    runs = [LockstepRun(a.scenario, seed, a.duration) for seed in range(a.runs)]
    quiet = lambda text: None  # noqa: E731
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        local = execute(lockstep_tasks(runs), Path(tmp) / "pool", jobs=a.workers, say=quiet)
        pool_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        cluster = LocalCluster(n_workers=a.workers, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        start_s = time.perf_counter() - t0
        try:
            t0 = time.perf_counter()
            remote = execute(lockstep_tasks(runs), Path(tmp) / "cluster",
                             cluster=cluster.scheduler_address, say=quiet)
            cluster_s = time.perf_counter() - t0
        finally:
            cluster.close()
    same = _table(local) == _table(remote)
    over = (cluster_s - pool_s) / pool_s
    over_all = (cluster_s + start_s - pool_s) / pool_s
    print(f"campaign: {a.runs} lockstep runs of {a.scenario}, {a.duration:g} s each, "
          f"{a.workers} workers")
    print(f"local pool (--jobs {a.workers}, baseline): {pool_s:.1f} s")
    print(f"Dask cluster (--cluster):  {cluster_s:.1f} s, plus {start_s:.1f} s to start the "
          "cluster (once per cluster, not per campaign)")
    print(f"engine overhead: {over:+.1%} of the pool's wall time "
          f"({over_all:+.1%} with the cluster's start-up); target < {TARGET:.0%}: "
          f"{'met' if over < TARGET else 'NOT met'}")
    print(f"same results.csv (wall times aside): {'yes' if same else 'NO'}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
