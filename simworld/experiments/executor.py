"""The campaign executor: runs described as data in, one result file per run out.

Every campaign (``simworld experiments``, and the seed comparisons and benchmark sweeps that
call it) hands ``execute`` a list of ``Task``: an id (a folder name), a top-level function and
the picklable data it takes. ``execute`` runs them on a local process pool (``jobs``) or on an
existing Dask distributed cluster (``cluster="tcp://host:8786"``), writes each result as it
arrives to ``OUT/runs/<id>/result.json`` (atomically: a temporary file, then ``os.replace``),
and returns the results in the tasks' order. Tasks marked ``alone`` run after the others, one at
a time (on the pool and on the cluster alike). With ``reuse=True`` a task whose result file is
already there (and holds no ``error``) is not run again, so a campaign whose driver was killed
resumes without losing or repeating a finished run. Each task carries its own seed in its data:
the results do not depend on which worker, or how many, ran it.

A task's function must never raise for a bad run (it returns ``{"error": ...}``); if it does
raise, or its worker dies more often than the engine retries, the result is an ``error`` row
(``lost_worker`` when the engine gave up on it), never a missing one.
"""

from __future__ import annotations

import json
import math
import os
import sys
import tempfile
import time
import traceback
import uuid
from collections.abc import Callable, Collection, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

#: Name of each run's result file inside ``OUT/runs/<id>/``.
RESULT_FILE = "result.json"


@dataclass(frozen=True)
class Task:
    """One run of a campaign: ``fn(arg)`` returns a JSON-able dict; ``task_id`` names its
    folder (``OUT/runs/<task_id>``) and must be unique in the campaign."""

    task_id: str
    fn: Callable[[Any], dict]
    arg: Any
    #: The run wants the host to itself (a real-time fleet of many processes): it runs after
    #: the others, one at a time, on either executor, so that its measurements and verdict do
    #: not depend on which other run shared the cores with it.
    alone: bool = False


class ClusterError(RuntimeError):
    """The cluster engine is missing or its scheduler cannot be reached."""


def result_path(out: Path, task_id: str) -> Path:
    """``OUT/runs/<task_id>/result.json``."""
    return Path(out) / "runs" / task_id / RESULT_FILE


def write_text_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` so that a reader (or a crash) sees the old file or the new
    one, never a part: a temporary file in the same folder, fsync, then ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", newline="") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json_atomic(path: Path, doc: Any) -> None:
    """``doc`` as indented JSON (``clean_json``) to ``path``, atomically."""
    write_text_atomic(path, json.dumps(clean_json(doc), indent=1) + "\n")


def read_result(out: Path, task_id: str) -> dict | None:
    """The stored result of a task, or None when there is none (or it cannot be read)."""
    try:
        doc = json.loads(result_path(out, task_id).read_text())
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


def clean_json(obj: Any) -> Any:
    """``obj`` with numpy scalars made Python ones and non-finite floats None (JSON-able)."""
    if isinstance(obj, dict):
        return {str(k): clean_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [clean_json(v) for v in obj]
    if isinstance(obj, np.generic):
        return clean_json(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _call(task: Task) -> dict:
    """Run one task in a worker; an exception becomes an ``error`` result."""
    t0 = time.monotonic()
    try:
        res = dict(task.fn(task.arg))
    except Exception as exc:  # noqa: BLE001 - reported in the result, the campaign goes on
        res = {"error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}
    res.setdefault("task_id", task.task_id)
    res.setdefault("wall_s", round(time.monotonic() - t0, 3))
    return res


def execute(tasks: list[Task], out: Path, jobs: int = 1, cluster: str | None = None,
            reuse: bool = False, say: Callable[[str], None] | None = None,
            on_result: Callable[[Task, dict, int], None] | None = None,
            fresh: Collection[str] = ()) -> list[dict]:
    """Run ``tasks`` and return their results in the tasks' order.

    ``jobs``: local runs at a time (1: in this process, one after the other; more: a spawned
    process pool). ``cluster``: the address of a running Dask scheduler; the tasks then go to
    its workers and ``jobs`` is ignored. ``reuse``: keep the stored result of a task that has
    one without an ``error`` (except the ids in ``fresh``); without it, or for a task run
    again, the stored result is removed before the runs start, so that a campaign killed
    half-way never mixes an older campaign's results into its own. ``on_result(task, result,
    k)`` is called in this process as each result is stored (k = results so far, reused ones
    included).
    """
    say = say or (lambda text: print(text, file=sys.stderr, flush=True))
    out = Path(out).resolve()
    ids = [t.task_id for t in tasks]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})
        raise ValueError(f"task ids must be unique, repeated: {', '.join(dup)}")
    results: dict[str, dict] = {}
    if reuse:
        for t in tasks:
            old = None if t.task_id in fresh else read_result(out, t.task_id)
            if old is not None and "error" not in old:
                results[t.task_id] = old
    todo = [t for t in tasks if t.task_id not in results]
    for t in todo:
        result_path(out, t.task_id).unlink(missing_ok=True)
    if reuse and results:
        say(f"{len(results)} of {len(tasks)} runs already done, {len(todo)} to run")
    k = len(results)
    for task, res in _run(todo, jobs, cluster):
        write_json_atomic(result_path(out, task.task_id), res)
        results[task.task_id] = res
        k += 1
        if on_result is not None:
            on_result(task, res, k)
    return [results[i] for i in ids]


def _run(todo: list[Task], jobs: int, cluster: str | None) -> Iterator[tuple[Task, dict]]:
    """(task, result) pairs as the runs finish, on the chosen executor: the shared tasks
    ``jobs`` at a time (or all handed to the cluster), then the ``alone`` ones one by one."""
    if not todo:
        return
    shared = [t for t in todo if not t.alone]
    alone = [t for t in todo if t.alone]
    if cluster is not None:
        yield from _run_dask([shared] + [[t] for t in alone], cluster)
    elif jobs <= 1:
        for t in shared + alone:
            yield t, _call(t)
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as ex:
            futs = {ex.submit(_call, t): t for t in shared}
            for fut in as_completed(futs):
                yield futs[fut], _future_result(fut)
            for t in alone:
                yield t, _future_result(ex.submit(_call, t))


def _future_result(fut) -> dict:
    """A local future's result; a broken pool (a worker killed) becomes an error result."""
    try:
        return fut.result()
    except Exception as exc:  # noqa: BLE001 - BrokenProcessPool and the like: report the run
        return {"error": f"lost_worker: {type(exc).__name__}: {exc}"}


def connect(address: str):
    """A Dask client of the scheduler at ``address``; ClusterError if that cannot be."""
    try:
        from distributed import Client
    except ImportError:
        raise ClusterError("--cluster needs Dask distributed: pip install 'swarm-gpvd[cluster]'"
                           " (or pip install distributed)") from None
    try:
        return Client(address, timeout="10s", set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise ClusterError(f"--cluster {address}: cannot reach the scheduler ({exc})") from None


def _run_dask(batches: list[list[Task]], address: str) -> Iterator[tuple[Task, dict]]:
    """The tasks on a Dask cluster, one future each, one batch after the other (a batch's
    tasks all at once). When a worker dies mid-run the scheduler runs the task again on
    another worker, until ``distributed.scheduler.allowed-failures`` workers (Dask's default
    3) died with it; then it raises KilledWorker, which becomes a ``lost_worker`` error
    result."""
    client = connect(address)  # first: it says clearly when distributed is not installed
    from distributed import as_completed

    token = uuid.uuid4().hex[:12]  # keys unique to this call on a shared scheduler
    try:
        for batch in batches:
            futs = {client.submit(_call, t, key=f"{t.task_id}-{token}", pure=False): t
                    for t in batch}
            for fut in as_completed(list(futs), loop=client.loop):
                t = futs[fut]
                try:
                    res = fut.result()
                except Exception as exc:  # noqa: BLE001 - KilledWorker and the like: report it
                    res = {"error": f"lost_worker: {type(exc).__name__}: {exc}",
                           "task_id": t.task_id}
                fut.release()
                yield t, res
    finally:
        client.close()
