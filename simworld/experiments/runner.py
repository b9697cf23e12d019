"""Running a suite: one fleet (or serial rig) per run, in a process pool, then the metrics.

Each run gets its own folder ``OUT/runs/<run id>/`` with the scenario it ran (``scenario.toml``)
and the fleet's outputs (summary.json, timeseries.npz, logs/). ``run_one`` measures what a single
run can tell by itself (``raw``); ``finish`` then adds what needs the fault-free run of the same
seed (final cost ratio, re-convergence) and judges the run (``criteria``).
"""

from __future__ import annotations

import json
import math
import re
import sys
import time
import tomllib
import traceback
from pathlib import Path
from typing import Any

import numpy as np
from tomli_w import dumps

from simworld.experiments.criteria import COST_TOL, judge
from simworld.experiments.executor import Task, execute, write_json_atomic
from simworld.experiments.suite import Run, Suite, baseline_of, expand, fault_tables
from simworld.experiments.table import write_table
from simworld.fleet.fault_metrics import (
    RECONVERGED_M,
    body_clearance,
    cells_cover,
    cover_range,
    hostile_outcomes,
    path_length,
    true_coverage_cost,
    window_safety,
)

#: The final cost is the mean of the recorded cost over this last stretch of the run (s).
FINAL_WINDOW_S = 1.0
#: A hostile attack's cost is the mean over this stretch before the end of its quiet (s).
PHASE_COST_WINDOW_S = 0.25


def coverage_series(ts) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, H, H0) of a run's time series: H is eq. 7 as recorded, sum_i int_{V_i}
    (|q - p_i|^2 - w_i) phi; H0 = H + sum_i w_i M_i = sum_i int_{V_i} |q - p_i|^2 phi, the same
    cost without the weights' constant term. A common offset of all weights leaves the cells,
    hence H0, unchanged but shifts H by -offset x mass(S); the fleet's total weight drifts
    from run to run (the paper's law conserves it only with symmetric neighbour sets), so the
    comparisons between runs use H0."""
    t = np.asarray(ts["t"], dtype=float)
    h = np.asarray(ts["cost"], dtype=float)
    h0 = h + (np.asarray(ts["weights"], dtype=float) * np.asarray(ts["masses"], dtype=float)
              ).sum(axis=1)
    return t, h, h0


def final_value(t: np.ndarray, x: np.ndarray) -> float:
    """Mean of ``x`` over the last FINAL_WINDOW_S of the run."""
    return float(np.mean(x[t >= t[-1] - FINAL_WINDOW_S]))


def true_cost_at(sc, t: np.ndarray, poses: np.ndarray, start: float, end: float,
                 every: int = 4) -> float | None:
    """Mean ``true_coverage_cost`` of the rows between scenario times start and end (s), every
    ``every``-th row (m^4); None when none could be computed."""
    from swarm.mission.build import density_of, workspace_of

    ws, density = workspace_of(sc), density_of(sc)
    rows = np.flatnonzero((t >= start) & (t <= end))[::-1][::every]
    vals = [v for v in (true_coverage_cost(poses[r], sc.params.l, ws, density) for r in rows)
            if v is not None]
    return float(np.mean(vals)) if vals else None


def scenario_table(suite: Suite, run: Run) -> dict:
    """The scenario mapping of one run: the suite's base scenario with its own ``[network]`` and
    ``[[faults]]`` removed (a perfect network unless the run's fault says otherwise), the seed
    offset by the run's seed index, the suite's duration, and the run's fault."""
    from swarm.mission.scenario import resolve_scenario

    path = resolve_scenario(run.scenario or suite.scenario)
    data = tomllib.loads(path.read_text())
    data.pop("network", None)
    data.pop("faults", None)
    data["name"] = f"{data['name']}-{run.run_id}"
    data["seed"] = int(data["seed"]) + run.seed_index
    duration = run.duration_s if run.duration_s is not None else suite.duration_s
    if duration is not None:
        data["duration_s"] = duration
    dens = data.get("density")
    if isinstance(dens, dict) and "file" in dens and not Path(dens["file"]).is_absolute():
        dens["file"] = str((path.parent / dens["file"]).resolve())
    faults, _ = fault_tables(run)
    if faults:
        data["faults"] = faults
    return data


def _injector_rate(logs: Path) -> float | None:
    """Messages per second the injector process reported (its last line), if any."""
    rates = []
    for p in sorted(logs.glob("injector-*.log")):
        m = re.findall(r"sent (\d+) \w+ messages in ([0-9.]+) s \(([0-9.]+) per second\)",
                       p.read_text(errors="replace"))
        if m:
            rates.append(float(m[-1][2]))
    return min(rates) if rates else None


def hostile_phases(logs: Path) -> list[dict]:
    """The hostile peer's phase records: the ``hostile-phase {json}`` lines of its log."""
    phases = []
    for p in sorted(logs.glob("injector-*.log")):
        for line in p.read_text(errors="replace").splitlines():
            if line.startswith("hostile-phase "):
                try:
                    phases.append(json.loads(line[len("hostile-phase "):]))
                except ValueError:
                    continue  # a line cut short when the process was killed
    return phases


def _start_wall(out: Path) -> float | None:
    """Wall time of scenario time 0 (the launcher's start file), if there."""
    try:
        return float((out / "start_time").read_text())
    except (OSError, ValueError):
        return None


def fleet_metrics(summary: dict, ts: dict, run: Run, sc, out: Path) -> dict:
    """What one fleet run tells by itself (no baseline needed)."""
    f = summary["fleet"]
    agents = f.get("agents", {})
    world = f.get("world", {})
    safety = summary.get("safety") or {}
    reasons: dict[str, int] = {}
    for a in agents.values():
        for k, v in a.items():
            if k.startswith("rej_"):
                reasons[k[4:]] = reasons.get(k[4:], 0) + int(v)
    for k, v in world.get("rejected", {}).items():
        reasons[f"world_{k}"] = reasons.get(f"world_{k}", 0) + int(v)
    t, cost, h0 = coverage_series(ts)
    areas = np.asarray(ts["areas"], dtype=float)
    ws_area = float(summary["workspace_area_m2"])
    r_robot = float(sc.params.r_robot)
    gap, outside = body_clearance(ts["poses"], r_robot, ts["workspace"])
    m = {
        "crashes": int(f["crashes"]),
        "unexpected_exits": f.get("unexpected_exits", []),
        "messages_rejected": int(f["messages_rejected_by_validation"]),
        "rejected_by_reason": reasons,
        "messages_dropped": int(f["messages_dropped_by_impairment"]),
        "duplicate_id_seen": int(sum(int(a.get("duplicate_id", 0)) for a in agents.values())),
        "max_speed_m_s": float(world.get("max_speed_m_s", 0.0)),
        "v_max_m_s": float(sc.params.v_max),
        "moved_after_watchdog": int(world.get("moved_after_watchdog", 0)),
        "watchdog_events": int(sum(int(v) for v in world.get("watchdog_events", {}).values())),
        "deadline_misses": int(f.get("deadline_misses", 0)),
        "late_ticks": int(world.get("late_ticks", 0)),
        "max_lag_ms": float(world.get("max_lag_ms", 0.0)),
        "gossip_latency_p50_ms": f["gossip_latency_ms"]["p50"],
        "gossip_latency_p99_ms": f["gossip_latency_ms"]["p99"],
        "startup_s": f.get("startup_s"),
        "sim_time_s": summary["sim_time_s"],
        "final_cost": final_value(t, h0),
        "final_cost_eq7": final_value(t, cost),
        "final_cost_last_row": summary["final_cost"],
        "region_ratio_final": (areas[-1] / ws_area).round(5).tolist(),
        "final_true_cost": true_cost_at(sc, t, np.asarray(ts["poses"]), t[-1] - FINAL_WINDOW_S,
                                        t[-1]),
        "r_robot_m": r_robot,
        "min_gap_m": round(float(np.min(gap)), 4),
        "contacts": safety.get("contacts"),
        "min_true_distance_m": safety.get("min_true_distance_m"),
        # goal mode (the swaps): how many robots ended at their goal (issue 15)
        "goals": safety.get("goals"),
        "goals_reached": safety.get("goals_reached"),
        "max_outside_m": round(float(np.max(outside)), 4),
        "gossip": summary.get("gossip", "all"),
        "uncertified_steps": int(summary.get("uncertified_steps", 0)),
        # what the agents themselves rejected (their totals: the status lists only the first
        # reasons by name; the world's rejections left out)
        "agent_rejections": int(sum(int(a.get("rejected", 0)) for a in agents.values())),
    }
    if run.at_s is not None:
        before = np.flatnonzero(t < run.at_s)
        if len(before):
            m["region_ratio_before"] = (areas[before[-1]] / ws_area).round(5).tolist()
    outcome = next((o for o in f.get("fault_outcomes", []) if o.get("kind") in
                    ("kill", "freeze", "restart")), None)
    if outcome is not None:
        for k in ("detect_s", "absorbed_s", "reconverged_s", "rejoin_s"):
            if k in outcome:
                m[k] = outcome[k]
    if run.kind in ("flood", "spoof", "nan_state"):
        m["injector_rate_per_s"] = _injector_rate(out / "logs")
    if run.kind == "hostile":
        ids = [int(i) for i in np.asarray(ts["ids"])]
        start = _start_wall(out)
        phases = hostile_phases(out / "logs")
        claimed = phases[0].get("claimed_id") if phases else None
        m["hostile_phases"] = [] if start is None else hostile_outcomes(
            phases, start, float(f.get("time_scale", 1.0)), t, ts["poses"], gap, outside,
            ids.index(run.robot) if run.robot in ids else None,
            run_cover(out, ts, ids.index(claimed) if claimed in ids else None))
        for p in m["hostile_phases"]:
            p["true_cost"] = true_cost_at(sc, t, np.asarray(ts["poses"]),
                                          p["settled_s"] - PHASE_COST_WINDOW_S, p["settled_s"],
                                          every=1)
    return m


def run_cover(out: Path, ts, exclude: int | None = None) -> np.ndarray:
    """``cells_cover`` of a run folder (robots live by ``state_age.npy``; all of them without
    it)."""
    areas = np.asarray(ts["areas"], dtype=float)
    ages = out / "state_age.npy"
    live = np.load(ages) <= LIVE_TIMEOUT_S if ages.is_file() else np.ones(areas.shape, bool)
    return cells_cover(areas, live, float(ts["workspace_area"]), exclude)


def run_fleet_case(suite: Suite, run: Run, out: Path) -> dict:
    """One fleet run in ``out``; returns its raw metrics."""
    from simworld.fleet.launcher import Fleet
    from swarm.mission.scenario import load_scenario

    out.mkdir(parents=True, exist_ok=True)
    path = out / "scenario.toml"
    path.write_text(dumps(scenario_table(suite, run)))
    sc = load_scenario(path)
    fleet = Fleet(sc, str(path), out, duration_s=sc.duration_s, lease_ms=suite.lease_ms,
                  mcap=False, figures=suite.figures, say=lambda text: None,
                  gossip=suite.gossip)
    summary = fleet.run()
    ts = dict(np.load(out / "timeseries.npz"))
    return fleet_metrics(summary, ts, run, sc, out)


#: A fleet run of this many robots or more (one process each, and the world's) runs alone:
#: two such fleets side by side overfill a 2-core host, the world falls behind real time and
#: the verdict then says more about the neighbour run than about the fault.
ALONE_ROBOTS = 8


def runs_alone(suite: Suite, run: Run) -> bool:
    """Whether ``run`` is a fleet run that the executor should give the host to itself."""
    if run.kind == "serial_loss":
        return False
    return len(scenario_table(suite, run).get("robots", [])) >= ALONE_ROBOTS


def run_one(job: dict) -> dict:
    """Pool entry point: one run (fleet or serial rig). Never raises: an exception becomes a
    row with ``error`` (and counts as a failed run)."""
    suite: Suite = job["suite"]
    run: Run = job["run"]
    out = Path(job["out"]) / "runs" / run.run_id
    t0 = time.monotonic()
    row: dict[str, Any] = {"run_id": run.run_id, "case": run.case, "fault": run.kind,
           "parameters": {"severity": run.severity, "at_s": run.at_s, "window_s": run.window_s,
                          "robot": run.robot, **run.extra},
           "seed_index": run.seed_index, "dir": str(out)}
    if run.scenario is not None or run.duration_s is not None:
        row["scenario"] = run.scenario or suite.scenario
        row["duration_s"] = run.duration_s if run.duration_s is not None else suite.duration_s
    try:
        if run.kind == "serial_loss":
            from simworld.experiments.serial import run_serial

            row["raw"] = run_serial(run, out, suite)
        else:
            row["raw"] = run_fleet_case(suite, run, out)
            row["seed"] = int(tomllib.loads((out / "scenario.toml").read_text())["seed"])
    except Exception as exc:  # noqa: BLE001 - reported in the row, the suite goes on
        row["error"] = f"{type(exc).__name__}: {exc}"
        row["traceback"] = traceback.format_exc()
        try:
            (out / "error.txt").write_text(row["traceback"])
        except OSError:
            pass
    row["wall_s"] = round(time.monotonic() - t0, 1)
    return row


# -- after all runs ---------------------------------------------------------------------------

def reconverge_time(t: np.ndarray, cost: np.ndarray, t_base: np.ndarray, cost_base: np.ndarray,
                    start: float, tol: float = COST_TOL) -> float | None:
    """Seconds from ``start`` until the cost is within ``tol`` of the baseline's cost (at the
    same scenario time) and stays there to the end; None if it never settles."""
    ref = np.interp(t, t_base, cost_base)
    ok = cost <= (1.0 + tol) * ref
    idx = np.flatnonzero(t >= start)
    if len(idx) == 0 or not ok[idx[-1]]:
        return None
    bad = idx[~ok[idx]]
    first = idx[0] if len(bad) == 0 else bad[-1] + 1
    return round(float(t[first] - start), 3)


#: A robot whose newest state is older than this (s) at the end is gone (the recorder's live
#: timeout): its final region ratio is None.
LIVE_TIMEOUT_S = 1.0


def kill_reconverge_time(ts, run: Run, detect_s: float | None) -> float | None:
    """Seconds from the kill until every survivor is within RECONVERGED_M of its centroid and
    stays so to the end, counted only after the peers dropped the robot (before that the old
    cells still hold, and the survivors sit at their old centroids). None if never."""
    if detect_s is None:
        return None
    assert run.at_s is not None  # only the baseline runs have no fault time
    t = np.asarray(ts["t"], dtype=float)
    ids = [int(i) for i in np.asarray(ts["ids"])]
    keep = [k for k, r in enumerate(ids) if r != run.robot]
    err = np.asarray(ts["position_error"], dtype=float)[:, keep].max(axis=1)
    start = run.at_s + detect_s
    idx = np.flatnonzero(t > start)
    if len(idx) == 0 or not err[idx[-1]] <= RECONVERGED_M:
        return None
    bad = idx[~(err[idx] <= RECONVERGED_M)]
    first = idx[0] if len(bad) == 0 else bad[-1] + 1
    return round(float(t[first] - run.at_s), 3)


def finish(rows: list[dict], runs: dict[str, Run], lease_s: float = 1.0) -> list[dict]:
    """Add the baseline comparisons and the verdicts to every row (in place; returned)."""

    done = {r["run_id"]: r for r in rows if r["fault"] == "none" and "raw" in r}
    for row in rows:
        run = runs[row["run_id"]]
        metrics = dict(row.get("raw", {}))
        ref = baseline_of(run, list(runs.values()))
        b = None if ref is None else done.get(ref.run_id)
        if ref is not None and run.kind != "none":
            row["baseline_run"] = ref.run_id
        if "raw" in row and run.kind not in ("serial_loss",) and b is not None:
            t, h, h0 = coverage_series(np.load(Path(row["dir"]) / "timeseries.npz"))
            tb, hb, h0b = coverage_series(np.load(Path(b["dir"]) / "timeseries.npz"))
            metrics["final_cost"] = final_value(t, h0)
            metrics["final_cost_eq7"] = final_value(t, h)
            metrics["baseline_final_cost"] = final_value(tb, h0b)
            metrics["cost_ratio"] = round(metrics["final_cost"] / metrics["baseline_final_cost"],
                                          5)
            metrics["cost_ratio_eq7"] = round(metrics["final_cost_eq7"] / final_value(tb, hb), 5)
            own, ref = metrics.get("final_true_cost"), b["raw"].get("final_true_cost")
            metrics["true_cost_ratio"] = round(own / ref, 5) if own is not None and ref else None
            ages = Path(row["dir"]) / "state_age.npy"
            if ages.is_file() and metrics.get("region_ratio_final") is not None:
                stale = np.load(ages)[-1] > LIVE_TIMEOUT_S  # gone robots keep their last state
                metrics["region_ratio_final"] = [None if x else v for v, x in
                                                 zip(metrics["region_ratio_final"], stale)]
            if run.kind == "kill":
                metrics["reconverge_s"] = kill_reconverge_time(
                    np.load(Path(row["dir"]) / "timeseries.npz"), run,
                    metrics.get("detect_s"))
                metrics["reconverge_from"] = "fault start"
            elif run.kind != "none":
                assert run.at_s is not None  # only the baseline runs have no fault time
                start = run.fault_end_s if run.fault_end_s is not None else run.at_s
                if run.kind == "hostile" and metrics.get("hostile_phases"):
                    metrics["hostile_phases"] = _phases_against_baseline(
                        metrics["hostile_phases"], t, h0, tb, h0b, Path(b["dir"]), run)
                    start = max(p["settled_s"] for p in metrics["hostile_phases"])
                metrics["reconverge_s"] = reconverge_time(t, h0, tb, h0b, start)
                metrics["reconverge_from"] = "fault end" if run.fault_end_s is not None \
                    else "fault start"
        row["metrics"] = metrics
        row["checks"] = judge(run, metrics, row.get("error"), lease_s)
        row["passed"] = all(c["ok"] for c in row["checks"])
    return rows


def _phases_against_baseline(phases: list[dict], t: np.ndarray, h0: np.ndarray,
                             tb: np.ndarray, h0b: np.ndarray, base_dir: Path, run: Run
                             ) -> list[dict]:
    """Each hostile phase with its cost against the fault-free run's at the same time (H0 over
    the last PHASE_COST_WINDOW_S of the phase's quiet), and how far the target drove, the
    smallest cover of the cells (the same columns), the smallest body gap and the largest
    distance outside there in the fault-free run (m)."""
    from swarm.mission.scenario import load_scenario

    ts = np.load(base_dir / "timeseries.npz")
    sc = load_scenario(base_dir / "scenario.toml")
    ids = [int(i) for i in np.asarray(ts["ids"])]
    claimed = phases[0].get("claimed_id") if phases else None
    cover = run_cover(base_dir, ts, ids.index(claimed) if claimed in ids else None)
    gap, outside = body_clearance(ts["poses"], float(sc.params.r_robot), ts["workspace"])
    out = []
    for p in phases:
        p = dict(p)
        lo, hi = p["settled_s"] - PHASE_COST_WINDOW_S, p["settled_s"]
        own, ref = h0[(t >= lo) & (t <= hi)], h0b[(tb >= lo) & (tb <= hi)]
        p["cost_ratio"] = round(float(own.mean() / ref.mean()), 5) \
            if len(own) and len(ref) and ref.mean() > 0 else None
        p["target_moved_fault_free_m"] = None if run.robot not in ids else round(
            path_length(tb, ts["poses"], ids.index(run.robot), p["at_s"], p["settled_s"]), 4)
        p["cover_min_fault_free"] = cover_range(tb, cover, p["at_s"], p["settled_s"])[0]
        p.update({f"{k}_fault_free": v for k, v in
                  window_safety(tb, gap, outside, p["at_s"], p["settled_s"]).items()})
        ref_true = true_cost_at(sc, tb, np.asarray(ts["poses"]), lo, hi, every=1)
        p["true_cost_ratio"] = round(p["true_cost"] / ref_true, 5) \
            if p.get("true_cost") is not None and ref_true else None
        out.append(p)
    return out


def refinish(doc: dict, suite: Suite) -> dict:
    """Recompute the baseline comparisons and verdicts of a results.json document with the
    current code (``--report-only``): the runs' raw metrics and time series are kept."""
    rows = doc["rows"]
    seeds = 1 + max((r["seed_index"] for r in rows), default=0)
    by_id = {r.run_id: r for r in expand(suite, seeds)}
    for r in rows:
        if "raw" not in r and "error" not in r:
            r["raw"] = r.get("metrics", {})
        if r["run_id"] not in by_id:
            raise ValueError(f"results.json: run {r['run_id']} is not in suite {suite.name}")
    finish(rows, by_id, suite.lease_ms / 1000.0)
    doc["passed"] = all(r["passed"] for r in rows)
    return doc


def run_suite(suite: Suite, out: Path, seeds: int | None = None, jobs: int = 1,
              say=None, cluster: str | None = None, reuse: bool = False) -> list[dict]:
    """Every run of the suite (``jobs`` at a time, or on the Dask scheduler at ``cluster``);
    returns the finished rows. ``reuse``: keep the runs whose ``runs/<id>/result.json`` is
    already there (a campaign whose driver was killed)."""
    runs = expand(suite, seeds)
    rows = run_runs(suite, runs, out, jobs, say, cluster=cluster, reuse=reuse)
    finish(rows, {r.run_id: r for r in runs}, suite.lease_ms / 1000.0)
    return rows


def run_runs(suite: Suite, runs: list[Run], out: Path, jobs: int = 1, say=None,
             cluster: str | None = None, reuse: bool = False,
             fresh: tuple[str, ...] = ()) -> list[dict]:
    """The raw rows of ``runs`` (in their order), ``jobs`` at a time or on the Dask scheduler
    at ``cluster``, with progress lines; each row is also ``runs/<id>/result.json``
    (``executor.execute``; ``reuse`` and ``fresh`` as there)."""
    say = say or (lambda text: print(text, file=sys.stderr, flush=True))
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    tasks = [Task(r.run_id, run_one, {"suite": suite, "run": r, "out": str(out)},
                  alone=runs_alone(suite, r)) for r in runs]
    t0 = time.monotonic()
    where = f"on the cluster at {cluster}" if cluster else f"{jobs} at a time"
    say(f"experiments {suite.name}: {len(runs)} runs, {where}, outputs in {out}")
    if cluster is None and jobs > 1 and any(r.kind != "serial_loss" for r in runs):
        _warm(suite)
    return execute(tasks, out, jobs, cluster, reuse, say, fresh=fresh,
                   on_result=lambda task, row, k: say(_line(row, k, len(runs), t0)))


def resume(doc: dict, suite: Suite, out: Path, seeds: int | None = None, jobs: int = 1,
           rerun: tuple[str, ...] = (), say=None, cluster: str | None = None) -> list[str]:
    """Bring a results.json document up to the suite, in place: run the suite's runs that are
    missing or did not complete (an ``error``, e.g. a start-up timeout on a busy machine), and
    the runs whose id matches a glob of ``rerun``; drop rows that are no longer in the suite.
    A replaced row is kept under ``previous`` of the new one (its error, or its failed checks).
    A run to do whose ``runs/<id>/result.json`` completed after results.json was written (an
    earlier ``--resume`` killed mid-way) is taken from that file, except for ``rerun``'s.
    Returns the ids to do."""
    from fnmatch import fnmatch

    n = seeds or 1 + max((r["seed_index"] for r in doc["rows"]), default=0)
    runs = expand(suite, n)
    old = {r["run_id"]: r for r in doc["rows"]}
    todo = [r for r in runs if r.run_id not in old or old[r.run_id].get("error")
            or any(fnmatch(r.run_id, g) for g in rerun)]
    again = tuple(r.run_id for r in todo if any(fnmatch(r.run_id, g) for g in rerun))
    new = {r["run_id"]: r for r in run_runs(suite, todo, out, jobs, say, cluster=cluster,
                                            reuse=True, fresh=again)} if todo else {}
    rows = []
    for r in runs:
        row = new.get(r.run_id, old.get(r.run_id))
        prev = old.get(r.run_id)
        if r.run_id in new and prev is not None:
            what = prev.get("error") or "; ".join(
                f"{c['check']} (got {c['value']})" for c in prev.get("checks", [])
                if not c["ok"]) or "passed"
            if prev.get("previous"):
                what = f"{prev['previous']}; then {what}"
            row = {**new[r.run_id], "previous": what}
        rows.append(row)
    doc["rows"] = rows
    return [r.run_id for r in todo]


def _warm(suite: Suite) -> None:
    """Compile or load the numeric kernels once before the pool starts, so that parallel
    workers do not all compile them at the same time on a fresh machine."""
    from simworld.fleet.launcher import warm_caches
    from swarm.config import DEFAULT_ESTIMATOR
    from swarm.mission.scenario import load_scenario

    warm_caches(load_scenario(suite.scenario), DEFAULT_ESTIMATOR)  # the fleets' estimator


def _line(row: dict, k: int, n: int, t0: float) -> str:
    raw = row.get("raw", {})
    what = f"error: {row['error']}" if "error" in row else (
        f"crashes {raw.get('crashes', 0)}, final cost {raw['final_cost']:.4g}"
        if "final_cost" in raw else
        f"stop {_ms(raw.get('watchdog_stop_ms'))} after the watchdog, reconnect "
        f"{'yes' if raw.get('reconnected') else 'no'}")
    return (f"[{k}/{n}] {row['run_id']}: {what} ({row['wall_s']:.0f} s; "
            f"{time.monotonic() - t0:.0f} s elapsed)")


def _ms(v) -> str:
    return "-" if v is None else f"{v:.0f} ms"


def write_results(rows: list[dict], suite: Suite, out: Path, command: str,
                  wall_s: float) -> Path:
    """``OUT/results.json``: the suite, the command and one row per case and seed; and the same
    rows as the table ``OUT/results.csv`` (``table.write_table``). Both written atomically."""
    kept = [{k: v for k, v in r.items() if k != "traceback"} for r in rows]
    doc = {"suite": suite.name, "description": suite.description, "scenario": suite.scenario,
           "duration_s": suite.duration_s, "gossip": suite.gossip, "command": command, "wall_s": round(wall_s, 1),
           "passed": all(r["passed"] for r in rows), "rows": kept}
    path = Path(out) / "results.json"
    write_json_atomic(path, _clean(doc))
    write_table(kept, Path(out))
    return path


def _clean(obj):
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, np.generic):
        return _clean(obj.item())
    return obj
