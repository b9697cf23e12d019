"""Estimators under each sensing preset over many seeds: ``simworld compare SCENARIO --seeds N``.

Every (preset, estimator, seed) is one lockstep run (the scenario with its ``seed`` replaced and
its ``[sensing]`` table set to the preset), described as data (:class:`CompareRun`) and run by
the campaign executor (``simworld.experiments.executor``: a local pool of ``jobs`` processes or
a Dask cluster; one ``OUT/runs/<run_id>/result.json`` per run, so ``--resume`` keeps the finished
ones). Per run (:func:`run_metrics`, pure on the Recording):

- settling: per robot, the earliest time after which |K_hat - K| / K stays within 2 % on both
  axes (``ESTIMATE_BAND``), None if the run ends outside;
- steady-state error: the final |K_hat - K| / K of every robot and axis;
- the weak robot's final region ratio (robot index 0, the degraded one of the paper's runs) and,
  in the table, its ratio against the same estimator and seed under ``ideal`` sensing;
- the weak robot's final weight offset w_0 - mean(w) (m^2) and, in the table, its relative
  deviation from the same estimator and seed under ``ideal`` sensing. Unlike the region ratio it
  does not depend on which centroidal configuration the fleet reached: the weight law (eqs.
  30-31) drives every delta_i = w_i - f(K_hat_i) to one value and conserves sum w, so the
  offsets are set by the estimates alone;
- the weak robot's held-configuration area ratio: at the run's final generator points and
  radii, robot 0's cell area with the run's final weights over its area with the true-gain
  weights w*_i = f(K_i) - mean_j f(K_j) + mean_j w_j (what the weights converge to with exact
  estimates, eqs. 30-31 and 38, sum w kept): the configuration is held fixed, so the figure
  measures the weights (estimates and consensus), not which centroidal configuration the fleet
  reached (:func:`held_area_ratio`; None for a workspace with obstacles);
- final position error max_i |C_i - P_i| (m) and final coverage cost (eq. 7, m^4);
- wall time of the run (s; noisy on a shared machine).

The campaign's table is ``OUT/results.csv`` (``simworld.experiments.table``), a row per run with
its parameters (scenario, preset, estimator, seed, duration_s) and these figures as columns
(``settling_s.<i>`` and ``final_error.<i><axis>`` per robot index i). Everything after the runs
is made from that table only: :func:`summarise` pools robots, axes and seeds per (preset,
estimator): settling median and IQR (and how many robots never settled), error median and 95th
percentile, the weak robot's ratio over its ideal value (median and worst deviation), median
position error, cost and wall time; :func:`write` saves ``table.md`` and a box plot of the error
distributions, :func:`doc_section` the generated part of docs/results.md.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from simworld.experiments.executor import Task, execute
from simworld.experiments.table import read_table, write_table
from simworld.outputs.report.ratios import region_ratios_from_areas
from simworld.outputs.report.settling import ESTIMATE_BAND, settling_time

DEFAULT_ESTIMATORS = ("hnn", "base", "wls")
DEFAULT_PRESETS = ("ideal", "kobuki", "kobuki-harsh")
#: Column prefixes of the per-robot figures in results.csv.
SETTLING, ERROR = "settling_s.", "final_error."

Row = dict[str, Any]


@dataclass(frozen=True)
class CompareRun:
    """One run of the comparison: scenario (bundled name or path), sensing preset, estimator,
    the seed it runs with (replacing the scenario's) and its scenario time (s; None: the
    scenario's)."""

    scenario: str
    preset: str
    estimator: str
    seed: int
    duration_s: float | None = None

    @property
    def run_id(self) -> str:
        """A folder name: ``<preset>-<estimator>-seed<seed>``."""
        return f"{self.preset}-{self.estimator}-seed{self.seed}"


def true_gain_weights(weights: np.ndarray, true_gain: np.ndarray) -> np.ndarray:
    """The weights (m^2) the weight law converges to with exact estimates, with the same sum as
    ``weights``: w*_i = f(K_i) - mean f(K) + mean w, f(K) = |K| (eq. 30); true_gain (n, 2)."""
    f = np.hypot(true_gain[:, 0], true_gain[:, 1])
    return f - np.mean(f) + float(np.mean(weights))


def held_area_ratio(rec, robot: int = 0) -> float | None:
    """Robot ``robot``'s final cell area with the run's final weights over its area with the
    true-gain weights (:func:`true_gain_weights`), both at the final generator points and radii
    (eq. 1); None when the workspace has obstacles or the true-gain cell is empty."""
    from swarm.geometry import gpvd_cells

    ws = rec.workspace
    if ws.has_obstacles:
        return None
    points, w = np.asarray(rec.points[-1]), np.asarray(rec.weights[-1])
    own = gpvd_cells(points, rec.radii, w, ws)[robot].area
    ref = gpvd_cells(points, rec.radii, true_gain_weights(w, np.asarray(rec.true_gain)), ws)
    area = ref[robot].area
    return float(own / area) if area > 0 else None


def run_metrics(rec) -> dict[str, Any]:
    """The per-run figures of the module docstring from a lockstep Recording, as scalars and
    tables of scalars (so that each is a column of results.csv)."""
    err = np.abs(rec.k_hat - rec.true_gain) / rec.true_gain  # (T, n, 2)
    settle = [settling_time(rec.t, err[:, i, :], ESTIMATE_BAND) for i in range(err.shape[1])]
    ratios = region_ratios_from_areas(rec.areas[-1], float(rec.workspace.area))
    return {
        "settling_s": {str(i): s for i, s in enumerate(settle)},
        "final_error": {f"{i}{'xy'[a]}": float(err[-1, i, a])
                        for i in range(err.shape[1]) for a in range(2)},
        "weak_ratio": float(ratios[0]),
        "weak_weight": float(rec.weights[-1, 0] - np.mean(rec.weights[-1])),
        "weak_held": held_area_ratio(rec),
        "position_error_m": float(np.max(rec.position_error[-1])),
        "cost": float(rec.cost[-1]),
    }


def compare_result(run: CompareRun) -> dict[str, Any]:
    """Run ``run`` in the lockstep world (a worker of the executor) and return its parameters
    and figures; a run that fails returns its ``error`` instead."""
    from simworld.lockstep import run_lockstep
    from swarm.mission.scenario import load_scenario
    from swarm.mission.sensing import sensing_preset

    head = {"run_id": run.run_id, "parameters": asdict(run)}
    try:
        sc = replace(load_scenario(run.scenario), seed=int(run.seed),
                     sensing=sensing_preset(run.preset))
        rec = run_lockstep(sc, run.estimator, duration_s=run.duration_s, frame_every_s=0)
    except Exception as exc:  # noqa: BLE001 - one bad run is reported, the campaign goes on
        return {**head, "error": f"{type(exc).__name__}: {exc}"}
    return {**head, "wall_s": float(rec.wall_time_s), "raw": run_metrics(rec)}


def compare_runs(ref: str, seeds: Sequence[int], presets: Sequence[str] = DEFAULT_PRESETS,
                 estimators: Sequence[str] = DEFAULT_ESTIMATORS,
                 duration_s: float | None = None) -> list[CompareRun]:
    """Every (seed, preset, estimator) run of scenario ``ref``; ``ideal`` is always included
    (the weak robot's ratio is measured against it)."""
    presets = list(dict.fromkeys(["ideal", *presets]))
    return [CompareRun(ref, p, e, int(s), duration_s)
            for s in seeds for p in presets for e in estimators]


def run_all(ref: str, seeds: Sequence[int], presets: Sequence[str] = DEFAULT_PRESETS,
            estimators: Sequence[str] = DEFAULT_ESTIMATORS, duration_s: float | None = None,
            jobs: int = 1, progress: Callable[[int, int, CompareRun, dict], None] | None = None,
            out: Path | None = None, cluster: str | None = None, resume: bool = False
            ) -> list[Row]:
    """Run the campaign of :func:`compare_runs` through the executor (``jobs`` local processes,
    or the Dask scheduler at ``cluster``), each result in ``out/runs/<run_id>/result.json``
    (``resume``: the finished ones are kept), the table in ``out/results.csv``; returns the
    table's rows as read back from that file. ``out`` None: a temporary folder."""
    runs = compare_runs(ref, seeds, presets, estimators, duration_s)
    by_id = {r.run_id: r for r in runs}
    if out is None:
        with tempfile.TemporaryDirectory(prefix="compare-") as tmp:
            return run_all(ref, seeds, presets, estimators, duration_s, jobs, progress,
                           Path(tmp), cluster, resume)

    def done(task: Task, res: dict, k: int) -> None:
        if progress is not None:
            progress(k, len(runs), by_id[task.task_id], res)

    tasks = [Task(r.run_id, compare_result, r) for r in runs]
    results = execute(tasks, out, jobs, cluster, reuse=resume, say=lambda _text: None,
                      on_result=done)
    for run, res in zip(runs, results):  # a lost worker's row still names its run
        res.setdefault("run_id", run.run_id)
        res.setdefault("parameters", asdict(run))
    return read_table(write_table(results, out))


def failed(rows: list[Row]) -> list[Row]:
    """The rows of runs that gave an error instead of figures."""
    return [r for r in rows if r.get("error")]


def _per_robot(row: Row, prefix: str) -> list[float | None]:
    return [v for k, v in row.items() if k.startswith(prefix)]


def _pct(values: Iterable[float | None], q: float) -> float | None:
    v = [x for x in values if x is not None and math.isfinite(x)]
    return float(np.percentile(v, q)) if v else None


def summarise(rows: list[Row]) -> list[dict[str, Any]]:
    """One line per (preset, estimator) from the rows of results.csv (runs with an error left
    out): the pooled statistics of the module docstring."""
    rows = [r for r in rows if not r.get("error")]
    ideal_ratio = {(r["estimator"], r["seed"]): r["weak_ratio"] for r in rows
                   if r["preset"] == "ideal"}
    ideal_weight = {(r["estimator"], r["seed"]): r["weak_weight"] for r in rows
                    if r["preset"] == "ideal" and r.get("weak_weight") is not None}
    keys = list(dict.fromkeys((r["preset"], r["estimator"]) for r in rows))
    out = []
    for preset, est in keys:
        group = [r for r in rows if r["preset"] == preset and r["estimator"] == est]
        settle = [s for r in group for s in _per_robot(r, SETTLING)]
        settled = [s for s in settle if s is not None]
        errors = [e for r in group for e in _per_robot(r, ERROR)]
        rel = [r["weak_ratio"] / ideal_ratio[(est, r["seed"])] for r in group
               if ideal_ratio.get((est, r["seed"]))]
        dev = [abs(r["weak_weight"] / ideal_weight[(est, r["seed"])] - 1.0) for r in group
               if ideal_weight.get((est, r["seed"])) and r.get("weak_weight") is not None]
        held = [r["weak_held"] for r in group if r.get("weak_held") is not None]
        out.append({
            "preset": preset, "estimator": est, "seeds": len(group),
            "settling_median_s": _pct(settled, 50) if len(settled) * 2 > len(settle) else None,
            "settling_iqr_s": (_pct(settled, 25), _pct(settled, 75)),
            "not_settled": len(settle) - len(settled), "robots": len(settle),
            "error_median": _pct(errors, 50), "error_p95": _pct(errors, 95),
            "weak_ratio_vs_ideal_median": _pct(rel, 50),
            "weak_ratio_vs_ideal_worst": max((abs(x - 1.0) for x in rel), default=None),
            "weak_weight_vs_ideal_median": _pct(dev, 50),
            "weak_weight_vs_ideal_worst": max(dev, default=None),
            "weak_held_median": _pct(held, 50),
            "weak_held_worst": max((abs(x - 1.0) for x in held), default=None),
            "position_error_median_m": _pct([r["position_error_m"] for r in group], 50),
            "cost_median": _pct([r["cost"] for r in group], 50),
            "wall_median_s": _pct([r["wall_s"] for r in group], 50),
        })
    return out


def _f(v: float | None, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def table(lines: list[dict[str, Any]]) -> str:
    """The Markdown table of :func:`summarise`'s lines."""
    head = ("| sensing | estimator | seeds | settling median (IQR) s | not settled | "
            "error median | error p95 | weak ratio / ideal (worst) | "
            "weak weight offset vs ideal (worst) | weak area, own / true-gain weights (worst) | "
            "position error m | cost | wall s |")
    out = [head, "|" + " --- |" * 13]
    for s in lines:
        lo, hi = s["settling_iqr_s"]
        out.append(
            f"| {s['preset']} | {s['estimator']} | {s['seeds']} | "
            f"{_f(s['settling_median_s'], '.2f')} ({_f(lo, '.2f')}-{_f(hi, '.2f')}) | "
            f"{s['not_settled']}/{s['robots']} | {_f(_mul(s['error_median']), '.2f')} % | "
            f"{_f(_mul(s['error_p95']), '.2f')} % | "
            f"{_f(s['weak_ratio_vs_ideal_median'], '.3f')} "
            f"({_f(_mul(s['weak_ratio_vs_ideal_worst']), '.1f')} %) | "
            f"{_f(_mul(s['weak_weight_vs_ideal_median']), '.2f')} % "
            f"({_f(_mul(s['weak_weight_vs_ideal_worst']), '.2f')} %) | "
            f"{_f(s.get('weak_held_median'), '.4f')} "
            f"({_f(_mul(s.get('weak_held_worst')), '.2f')} %) | "
            f"{_f(s['position_error_median_m'], '.3f')} | {_f(s['cost_median'], '.1f')} | "
            f"{_f(s['wall_median_s'], '.1f')} |")
    return "\n".join(out)


def _mul(v: float | None) -> float | None:
    return None if v is None else 100.0 * v


def error_plot(rows: list[Row], path: Path, title: str) -> Path:
    """Box plot of the final |K_hat - K| / K per (preset, estimator) of the rows of
    results.csv, log scale (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in rows if not r.get("error")]
    keys = list(dict.fromkeys((r["preset"], r["estimator"]) for r in rows))
    data = [[max(e, 1e-6) * 100 for r in rows if (r["preset"], r["estimator"]) == k
             for e in _per_robot(r, ERROR) if e is not None] for k in keys]
    fig, ax = plt.subplots(figsize=(max(6.0, 0.8 * len(keys)), 4.0))
    ax.boxplot(data, whis=(5, 95), showfliers=True)
    ax.set_xticks(range(1, len(keys) + 1), [f"{p}\n{e}" for p, e in keys], fontsize=8)
    ax.set_yscale("log")
    ax.set_ylabel("final |K_hat - K| / K (%)")
    ax.axhline(0.5, color="tab:green", lw=0.8, ls="--")
    ax.axhline(1.5, color="tab:orange", lw=0.8, ls="--")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write(rows: list[Row], out_dir: Path, name: str, command: str) -> dict[str, Path]:
    """table.md and errors.png in ``out_dir``, from the rows of its results.csv."""
    out_dir.mkdir(parents=True, exist_ok=True)
    files = {"table": out_dir / "table.md", "plot": out_dir / "errors.png",
             "results": out_dir / "results.csv"}
    files["table"].write_text(f"{name}: `{command}`\n\n{table(summarise(rows))}\n")
    error_plot(rows, files["plot"], f"{name}: final gain error per sensing and estimator")
    return files


TARGETS = {"settling_median_s": 2.0, "error_median": 0.005, "error_p95": 0.015,
           "harsh_error_median": 0.015, "weak_ratio_vs_ideal": 0.02, "weak_held": 0.02}
"""The issue's targets for our estimator (wls) with kobuki sensing (harsh: error median)."""


def verdicts(lines: list[dict[str, Any]], estimator: str = "wls") -> list[tuple[str, str, bool | None]]:
    """(what, measured, met) for each target of ``TARGETS`` on ``estimator``'s lines."""
    by = {(s["preset"], s["estimator"]): s for s in lines}
    out: list[tuple[str, str, bool | None]] = []
    k = by.get(("kobuki", estimator))
    if k is not None:
        st = k["settling_median_s"]
        out.append(("kobuki: estimate settling median <= 2 s", _f(st, ".2f") + " s",
                    None if st is None else st <= TARGETS["settling_median_s"]))
        out.append(("kobuki: error median <= 0.5 %", _f(_mul(k["error_median"]), ".2f") + " %",
                    k["error_median"] is not None and k["error_median"] <= TARGETS["error_median"]))
        out.append(("kobuki: error p95 <= 1.5 %", _f(_mul(k["error_p95"]), ".2f") + " %",
                    k["error_p95"] is not None and k["error_p95"] <= TARGETS["error_p95"]))
        worst = k["weak_ratio_vs_ideal_worst"]
        out.append(("kobuki: weak robot's ratio within 2 % of ideal (worst seed)",
                    _f(_mul(worst), ".1f") + " %",
                    worst is not None and worst <= TARGETS["weak_ratio_vs_ideal"]))
        ww = k["weak_weight_vs_ideal_worst"]
        out.append(("kobuki: (equilibrium-free) weak robot's weight offset within 2 % of ideal "
                    "(worst seed)", _f(_mul(ww), ".2f") + " %",
                    None if ww is None else ww <= TARGETS["weak_ratio_vs_ideal"]))
        held = k.get("weak_held_worst")
        out.append(("kobuki: (held configuration) weak robot's area, own / true-gain weights, "
                    "within 2 % (worst seed)", _f(_mul(held), ".2f") + " %",
                    None if held is None else held <= TARGETS["weak_held"]))
    h = by.get(("kobuki-harsh", estimator))
    if h is not None:
        out.append(("kobuki-harsh: error median <= 1.5 %", _f(_mul(h["error_median"]), ".2f") + " %",
                    h["error_median"] is not None and h["error_median"] <= TARGETS["harsh_error_median"]))
    return out


def _begin(name: str) -> str:
    return f"<!-- BEGIN SENSING RESULTS {name} (simworld compare --seeds) -->"


def _end(name: str) -> str:
    return f"<!-- END SENSING RESULTS {name} -->"


def doc_section(name: str, command: str, lines: list[dict[str, Any]], plot: str) -> str:
    """The generated part of docs/results.md for one scenario: command, table, verdicts, plot."""
    rows = "\n".join(f"| {what} | {value} | {'met' if ok else ('-' if ok is None else 'not met')} |"
                     for what, value, ok in verdicts(lines))
    return "\n".join([
        _begin(name), "", f"#### {name}", "", f"`{command}`", "", table(lines), "",
        "| target (wls) | measured | |", "| --- | --- | --- |", rows, "",
        f"![final gain error per sensing and estimator, {name}]({plot})", "", _end(name)])


ANCHOR = "<!-- SENSING RESULTS: generated parts above this line -->"
"""Where a scenario's first generated part goes in the document (else at its end)."""


def splice(document: str, name: str, section: str) -> str:
    """``document`` with scenario ``name``'s generated section replaced; a new one goes before
    ``ANCHOR`` (or at the end of a document without it)."""
    b, e = _begin(name), _end(name)
    if b in document and e in document:
        head, rest = document.split(b, 1)
        _, tail = rest.split(e, 1)
        return head + section + tail
    if ANCHOR in document:
        head, tail = document.split(ANCHOR, 1)
        return head + section + "\n\n" + ANCHOR + tail
    return document.rstrip("\n") + "\n\n" + section + "\n"
