"""Dask distributed against Ray on this machine: the figures the campaign engine was chosen by.

Usage: python bench/cluster_engines.py dask|ray

Starts a local cluster of two workers, runs 100 tiny tasks, prints the resident memory of every
process the engine started (MB), then runs a task that kills its worker process the first time
it runs and prints what the engine did, and the shut-down time. Needs the engine installed
(``pip install distributed`` or ``pip install ray``); psutil comes with both. Timings on a
shared machine are noisy: run it a few times.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time


def _children_mb() -> list[tuple[int, float, str]]:
    import psutil

    return [(c.pid, c.memory_info().rss / 2**20, " ".join(c.cmdline()[:3])[:70])
            for c in psutil.Process(os.getpid()).children(recursive=True)]


def die_once(marker: str) -> int:
    """Kill this worker process the first time (the marker file then exists)."""
    if not os.path.exists(marker):
        open(marker, "w").close()
        os._exit(1)
    return os.getpid()


def square(x: int) -> int:
    return x * x


def _memory() -> None:
    total = 0.0
    for pid, mb, cmd in _children_mb():
        print(f"  process {pid}: {mb:.0f} MB  {cmd}")
        total += mb
    print(f"  all processes the engine started: {total:.0f} MB")


def dask() -> None:
    from distributed import Client, LocalCluster

    t = time.perf_counter()
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                           dashboard_address=None)
    client = Client(cluster)
    print(f"dask: start-up of 2 workers {time.perf_counter() - t:.2f} s")
    t = time.perf_counter()
    client.gather(client.map(square, range(100)))
    print(f"dask: 100 tiny tasks {time.perf_counter() - t:.2f} s")
    _memory()
    t = time.perf_counter()
    fut = client.submit(die_once, tempfile.mktemp(), pure=False)
    try:
        print(f"dask: worker killed mid-task -> rerun, result from pid {fut.result(timeout=120)}"
              f" after {time.perf_counter() - t:.2f} s")
    except Exception as exc:  # noqa: BLE001 - what the engine did is the figure
        print(f"dask: worker killed mid-task -> {type(exc).__name__}: {exc}")
    t = time.perf_counter()
    client.close()
    cluster.close()
    print(f"dask: shut-down {time.perf_counter() - t:.2f} s")


def ray() -> None:
    import ray

    t = time.perf_counter()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    sq, die = ray.remote(square), ray.remote(max_retries=2)(die_once)
    print(f"ray: init {time.perf_counter() - t:.2f} s")
    t = time.perf_counter()
    ray.get([sq.remote(i) for i in range(100)])
    print(f"ray: 100 tiny tasks (its workers start here) {time.perf_counter() - t:.2f} s")
    _memory()
    t = time.perf_counter()
    try:
        pid = ray.get(die.remote(tempfile.mktemp()), timeout=120)
        print(f"ray: worker killed mid-task -> retried, result from pid {pid} after "
              f"{time.perf_counter() - t:.2f} s")
    except Exception as exc:  # noqa: BLE001 - what the engine did is the figure
        print(f"ray: worker killed mid-task -> {type(exc).__name__}: {str(exc)[:200]}")
    t = time.perf_counter()
    ray.shutdown()
    print(f"ray: shut-down {time.perf_counter() - t:.2f} s")


if __name__ == "__main__":
    if len(sys.argv) != 2 or sys.argv[1] not in ("dask", "ray"):
        sys.exit(__doc__)
    dask() if sys.argv[1] == "dask" else ray()
