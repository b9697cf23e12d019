"""Campaigns: the executor's result files, resuming after a SIGKILL of the driver, results.csv,
and the same table from a real two-worker Dask cluster as from the local pool."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from simworld.experiments.executor import Task, execute, read_result, result_path
from simworld.experiments.lockstep_task import LockstepRun, lockstep_result, lockstep_tasks
from simworld.experiments.table import read_table, table_text, write_table

#: Scenario time of each lockstep run of the tests (s): a few control steps.
RUN_S = 0.3


def _runs(n: int) -> list[LockstepRun]:
    return [LockstepRun("faults-4", seed, RUN_S) for seed in range(n)]


def _double(x: int) -> dict:
    return {"value": 2 * x}


def _fails(x: int) -> dict:
    raise ValueError(f"bad {x}")


# -- the table --------------------------------------------------------------------------------

def test_table_has_the_parameters_as_columns_and_reads_back(tmp_path):
    rows = [{"run_id": "loss-0.1-s0", "case": "loss", "fault": "loss", "seed_index": 0,
             "seed": 4, "dir": "/x", "passed": True, "wall_s": 31.5,
             "parameters": {"severity": 0.1, "at_s": 6.0, "robot": None,
                            "groups": [[1, 2], [3, 4]]},
             "metrics": {"final_cost": 1.25, "crashes": 0, "reconverge_s": None,
                         "rejected_by_reason": {"nan": 3}, "region_ratio_final": [0.2, 0.3]},
             "checks": [{"check": "crashes = 0", "ok": True, "value": 0},
                        {"check": "cost", "ok": False, "value": 1.3}]},
            {"run_id": "kill-s0", "case": "kill", "fault": "kill", "seed_index": 0,
             "passed": False, "error": "FleetError: timeout", "parameters": {"severity": None},
             "raw": {"crashes": 1}}]
    path = write_table(rows, tmp_path)
    assert path == tmp_path / "results.csv"
    assert [p.name for p in tmp_path.iterdir()] == ["results.csv"]  # no temporary file left
    with open(path, newline="") as f:
        header = next(csv.reader(f))
    assert header[0] == "run_id" and "dir" not in header
    assert {"severity", "at_s", "robot", "groups", "final_cost", "rejected_by_reason.nan",
            "failed_checks", "error"} <= set(header)
    assert "region_ratio_final" not in header  # lists stay in results.json
    a, b = read_table(path)
    assert a["severity"] == 0.1 and a["seed"] == 4 and a["passed"] is True
    assert a["robot"] is None and a["reconverge_s"] is None and a["error"] is None
    assert json.loads(str(a["groups"])) == [[1, 2], [3, 4]]
    assert a["rejected_by_reason.nan"] == 3 and a["failed_checks"] == "cost"
    assert b["passed"] is False and b["crashes"] == 1 and b["error"] == "FleetError: timeout"
    assert b["final_cost"] is None
    assert table_text(rows) == path.read_text()  # the same rows, the same text


def test_table_loads_with_pandas(tmp_path):
    pd = pytest.importorskip("pandas")
    rows = [{"run_id": f"r{k}", "passed": k % 2 == 0, "parameters": {"seed": k},
             "raw": {"final_cost": 0.5 * k}} for k in range(3)]
    df = pd.read_csv(write_table(rows, tmp_path))
    assert list(df["seed"]) == [0, 1, 2] and df["passed"].dtype == bool


# -- the executor -----------------------------------------------------------------------------

def test_execute_writes_one_result_file_per_run_and_reuses_them(tmp_path):
    tasks = [Task(f"t{k}", _double, k) for k in range(4)]
    res = execute(tasks, tmp_path, say=lambda s: None)
    assert [r["value"] for r in res] == [0, 2, 4, 6]
    assert read_result(tmp_path, "t2")["value"] == 4
    assert not list(tmp_path.rglob("*.tmp"))
    seen = []
    tasks2 = tasks + [Task("t4", _double, 4)]
    res2 = execute(tasks2, tmp_path, reuse=True, say=lambda s: None,
                   on_result=lambda t, r, k: seen.append((t.task_id, k)))
    assert seen == [("t4", 5)] and [r["value"] for r in res2] == [0, 2, 4, 6, 8]
    seen.clear()
    execute(tasks2, tmp_path, reuse=True, fresh=("t1",), say=lambda s: None,
            on_result=lambda t, r, k: seen.append(t.task_id))
    assert seen == ["t1"]


def test_execute_reports_a_raising_run_and_runs_it_again_on_reuse(tmp_path):
    res = execute([Task("a", _fails, 1), Task("b", _double, 1)], tmp_path, say=lambda s: None)
    assert res[0]["error"] == "ValueError: bad 1" and res[1]["value"] == 2
    assert "error" in read_result(tmp_path, "a")
    ran = []
    execute([Task("a", _double, 1), Task("b", _double, 1)], tmp_path, reuse=True,
            say=lambda s: None, on_result=lambda t, r, k: ran.append(t.task_id))
    assert ran == ["a"] and read_result(tmp_path, "a")["value"] == 2


def test_a_fresh_campaign_drops_older_result_files_of_its_runs(tmp_path):
    execute([Task("a", _double, 1)], tmp_path, say=lambda s: None)
    res = execute([Task("a", _fails, 1)], tmp_path, say=lambda s: None)
    assert "error" in res[0] and "error" in read_result(tmp_path, "a")


def test_execute_rejects_repeated_ids(tmp_path):
    with pytest.raises(ValueError, match="unique"):
        execute([Task("a", _double, 1), Task("a", _double, 2)], tmp_path)


def test_a_lockstep_run_gives_the_same_result_in_a_pool_and_in_process(tmp_path):
    runs = _runs(3)
    pooled = execute(lockstep_tasks(runs), tmp_path, jobs=2, say=lambda s: None)
    here = [lockstep_result(r) for r in runs]
    assert [p["raw"] for p in pooled] == [h["raw"] for h in here]
    assert pooled[1]["parameters"] == {"scenario": "faults-4", "seed": 1, "duration_s": RUN_S,
                                       "estimator": "wls"}  # the default
    assert len({p["raw"]["final_cost"] for p in pooled}) == 3  # the seed is the run's own


# -- SIGKILL of the driver, then --resume -----------------------------------------------------

DRIVER = textwrap.dedent("""
    import sys
    from pathlib import Path
    from simworld.experiments.executor import execute
    from simworld.experiments.lockstep_task import LockstepRun, lockstep_tasks

    if __name__ == "__main__":
        out, n, reuse = Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3] == "resume"
        runs = [LockstepRun("faults-4", seed, {run_s}) for seed in range(n)]
        log = open(out / ("resume.log" if reuse else "first.log"), "a", buffering=1)
        execute(lockstep_tasks(runs), out, jobs=2, reuse=reuse, say=lambda s: None,
                on_result=lambda t, r, k: log.write(t.task_id + "\\n"))
""")


def _killed_and_resumed(tmp_path: Path, n: int, kill_after: int, timeout_s: float) -> None:
    """Run a campaign of n lockstep runs, SIGKILL its driver once kill_after results are
    stored, resume it, and check that no run was lost or repeated."""
    script = tmp_path / "driver.py"
    script.write_text(DRIVER.format(run_s=RUN_S))
    out = tmp_path / "camp"
    out.mkdir()
    ids = [r.run_id for r in _runs(n)]
    proc = subprocess.Popen([sys.executable, str(script), str(out), str(n), "first"],
                            start_new_session=True)
    try:
        deadline = time.monotonic() + timeout_s
        while sum(result_path(out, i).is_file() for i in ids) < kill_after:
            assert proc.poll() is None, "the driver ended before it was killed"
            assert time.monotonic() < deadline, "too few runs finished"
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # the pool's workers, started by this test
        except ProcessLookupError:
            pass
    done = {i: result_path(out, i).read_bytes() for i in ids if result_path(out, i).is_file()}
    assert kill_after <= len(done) < n, "kill the driver mid-way"
    subprocess.run([sys.executable, str(script), str(out), str(n), "resume"], check=True,
                   timeout=timeout_s)
    again = (out / "resume.log").read_text().split()
    assert not set(again) & set(done), "a finished run was run again"
    assert sorted(again) == sorted(set(ids) - set(done)) and len(again) == len(set(again))
    for i in ids:
        res = read_result(out, i)
        assert res is not None and "error" not in res, i
    assert all(result_path(out, i).read_bytes() == b for i, b in done.items())


def test_a_killed_campaign_resumes_without_losing_or_repeating_a_run(tmp_path):
    _killed_and_resumed(tmp_path, 24, 6, timeout_s=240)


@pytest.mark.slow
def test_a_killed_campaign_of_200_lockstep_runs_resumes_exactly(tmp_path):
    _killed_and_resumed(tmp_path, 200, 60, timeout_s=900)


# -- a real Dask cluster of two workers -------------------------------------------------------

def _kill_worker_once(marker: str) -> dict:
    """Kill the worker process running this the first time (a worker dying mid-run)."""
    if not os.path.exists(marker):
        Path(marker).write_text(str(os.getpid()))
        os._exit(1)
    return {"pid": os.getpid()}


def _kill_worker_always(marker: str) -> dict:
    os._exit(1)


def _interval(arg: tuple[str, float]) -> dict:
    """Sleep ``arg[1]`` s and report when (monotonic s) the run started and ended."""
    t0 = time.monotonic()
    time.sleep(arg[1])
    return {"start": t0, "end": time.monotonic(), "pid": os.getpid()}


def _alone_tasks() -> list[Task]:
    return [Task("fleet-a", _interval, ("a", 0.4), alone=True),
            Task("short-1", _interval, ("1", 0.3)),
            Task("fleet-b", _interval, ("b", 0.4), alone=True),
            Task("short-2", _interval, ("2", 0.3)),
            Task("short-3", _interval, ("3", 0.3))]


def _check_alone(tasks: list[Task], res: list[dict]) -> None:
    """The ``alone`` runs started after every other run ended and overlapped nothing."""
    spans = {t.task_id: (r["start"], r["end"]) for t, r in zip(tasks, res, strict=True)}
    shared_end = max(spans[t.task_id][1] for t in tasks if not t.alone)
    alone = sorted(spans[t.task_id] for t in tasks if t.alone)
    assert alone[0][0] >= shared_end
    assert all(b[0] >= a[1] for a, b in zip(alone, alone[1:]))


def test_runs_marked_alone_run_after_the_others_one_at_a_time_in_the_pool(tmp_path):
    tasks = _alone_tasks()
    res = execute(tasks, tmp_path, jobs=2, say=lambda s: None)
    assert [r["task_id"] for r in res] == [t.task_id for t in tasks]  # the tasks' order
    _check_alone(tasks, res)


def test_a_suite_runs_its_big_fleets_alone():
    from simworld.experiments.runner import runs_alone
    from simworld.experiments.suite import expand, load_suite

    suite = load_suite("full")
    alone = {r.run_id for r in expand(suite, None) if runs_alone(suite, r)}
    assert {"hostile-stranger-50-s0", "baseline-paper-15-s0", "swap-freeze-10-s0"} <= alone
    assert "loss-0.1-s0" not in alone and "serial-2-s0" not in alone


@pytest.fixture(scope="module")
def dask_cluster():
    pytest.importorskip("distributed")
    import cloudpickle
    import dask
    from distributed import LocalCluster

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers get these tests
    with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                               dashboard_address=None)
    try:
        yield cluster
    finally:
        cluster.close()


def test_a_two_worker_cluster_gives_the_same_table_as_the_local_pool(tmp_path, dask_cluster):
    runs = _runs(6)
    local = execute(lockstep_tasks(runs), tmp_path / "local", jobs=2, say=lambda s: None)
    remote = execute(lockstep_tasks(runs), tmp_path / "cluster",
                     cluster=dask_cluster.scheduler_address, say=lambda s: None)

    def table(rows):
        return table_text([{k: v for k, v in r.items() if k != "wall_s"} for r in rows])

    assert table(remote) == table(local)
    assert read_result(tmp_path / "cluster", runs[3].run_id) == remote[3]


def test_a_run_whose_worker_dies_is_retried_or_reported(tmp_path, dask_cluster):
    marker = str(tmp_path / "killed-once")
    res = execute([Task("once", _kill_worker_once, marker), Task("ok", _double, 3)],
                  tmp_path / "a", cluster=dask_cluster.scheduler_address, say=lambda s: None)
    assert Path(marker).read_text() != str(res[0]["pid"])  # run again on another process
    assert res[1]["value"] == 6
    res = execute([Task("always", _kill_worker_always, marker)], tmp_path / "b",
                  cluster=dask_cluster.scheduler_address, say=lambda s: None)
    assert res[0]["error"].startswith("lost_worker: KilledWorker")
    assert "lost_worker" in read_result(tmp_path / "b", "always")["error"]


def test_runs_marked_alone_run_after_the_others_one_at_a_time_on_the_cluster(tmp_path,
                                                                           dask_cluster):
    tasks = _alone_tasks()
    res = execute(tasks, tmp_path, cluster=dask_cluster.scheduler_address, say=lambda s: None)
    _check_alone(tasks, res)


def test_an_unreachable_cluster_is_a_clear_error(tmp_path):
    pytest.importorskip("distributed")
    from simworld.experiments.executor import ClusterError

    with pytest.raises(ClusterError, match="cannot reach the scheduler"):
        execute([Task("a", _double, 1)], tmp_path, cluster="tcp://127.0.0.1:9",
                say=lambda s: None)


def test_suite_runs_are_stored_per_run_and_taken_back_on_resume(tmp_path, monkeypatch):
    from simworld.experiments import runner
    from simworld.experiments.suite import expand, parse_suite

    suite = parse_suite({"name": "t", "scenario": "faults-4", "duration_s": 5.0,
                         "cases": [{"name": "loss", "kind": "loss", "severity": [0.1, 0.3]}]})
    runs = expand(suite, 1)
    ran = []

    def fake(job):
        ran.append(job["run"].run_id)
        return {"run_id": job["run"].run_id, "seed_index": job["run"].seed_index, "raw": {}}

    monkeypatch.setattr(runner, "run_one", fake)
    rows = runner.run_runs(suite, runs[:2], tmp_path, say=lambda s: None)
    assert ran == ["baseline-s0", "loss-0.1-s0"] and read_result(tmp_path, "loss-0.1-s0") == \
        rows[1]
    ran.clear()
    rows = runner.run_runs(suite, runs, tmp_path, say=lambda s: None, reuse=True)
    assert ran == ["loss-0.3-s0"] and [r["run_id"] for r in rows] == [r.run_id for r in runs]


def test_experiments_cluster_option_fails_clearly_without_a_scheduler(tmp_path, capsys):
    from simworld.cli import main

    assert main(["experiments", "smoke", "--out", str(tmp_path / "o"),
                 "--cluster", "tcp://127.0.0.1:9"]) == 2
    err = capsys.readouterr().err
    assert "cannot reach the scheduler" in err or "needs Dask distributed" in err
    assert not list((tmp_path / "o").rglob("result.json"))


# -- simworld compare --seeds on the executor ---------------------------------------------------

def _compare(out: Path, *extra: str) -> int:
    from simworld.cli import main

    return main(["compare", "turtlebot-2", "--seeds", "2", "--sensing", "kobuki",
                 "--estimators", "wls", "--duration", str(RUN_S), "--quiet", "--out", str(out),
                 *extra])


def test_compare_seeds_writes_result_files_and_results_csv_and_resumes(tmp_path, capsys):
    from simworld import sensing_compare as sc_cmp

    out = tmp_path / "cmp"
    assert _compare(out) == 0
    printed = capsys.readouterr().out
    ids = ["ideal-wls-seed2", "kobuki-wls-seed2", "ideal-wls-seed3", "kobuki-wls-seed3"]
    rows = read_table(out / "results.csv")
    assert [r["run_id"] for r in rows] == ids
    assert {(r["preset"], r["seed"], r["scenario"]) for r in rows} == {
        (p, s, "turtlebot-2") for p in ("ideal", "kobuki") for s in (2, 3)}
    # The printed table is the one of the table read back from results.csv.
    assert sc_cmp.table(sc_cmp.summarise(rows)) in printed
    kept = result_path(out, ids[1]).read_bytes()
    result_path(out, ids[2]).unlink()  # as if the driver had died before this run's end
    assert _compare(out, "--resume") == 0
    assert result_path(out, ids[1]).read_bytes() == kept  # not run again
    again = read_table(out / "results.csv")
    assert [{k: v for k, v in r.items() if k != "wall_s"} for r in again] == \
        [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]  # the same seeds, again


def test_compare_seeds_on_a_two_worker_cluster_gives_the_local_table(tmp_path, dask_cluster,
                                                                     capsys):
    assert _compare(tmp_path / "local", "--jobs", "2") == 0
    assert _compare(tmp_path / "cluster", "--cluster", dask_cluster.scheduler_address) == 0

    def table(folder):
        return [{k: v for k, v in r.items() if k != "wall_s"}
                for r in read_table(tmp_path / folder / "results.csv")]

    assert table("cluster") == table("local") and len(table("local")) == 4
