"""Estimators under each sensing preset over many seeds: ``simworld compare SCENARIO --seeds N``.

Every (preset, estimator, seed) is one lockstep run (the scenario with its ``seed`` replaced and
its ``[sensing]`` table set to the preset); runs go in parallel over ``jobs`` processes. Per run
(:func:`run_metrics`, pure on the Recording):

- settling: per robot, the earliest time after which |K_hat - K| / K stays within 2 % on both
  axes (``ESTIMATE_BAND``), None if the run ends outside;
- steady-state error: the final |K_hat - K| / K of every robot and axis;
- the weak robot's final region ratio (robot index 0, the degraded one of the paper's runs) and,
  in the table, its ratio against the same estimator and seed under ``ideal`` sensing;
- final position error max_i |C_i - P_i| (m) and final coverage cost (eq. 7, m^4);
- wall time of the run (s; noisy on a shared machine).

The table (:func:`table`) pools robots, axes and seeds per (preset, estimator): settling median
and IQR (and how many robots never settled), error median and 95th percentile, the weak robot's
ratio over its ideal value (median and worst deviation), median position error, cost and wall
time. :func:`write` saves ``runs.json``, ``table.md`` and a box plot of the error distributions.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from simworld.outputs.report.ratios import region_ratios_from_areas
from simworld.outputs.report.settling import ESTIMATE_BAND, settling_time

DEFAULT_ESTIMATORS = ("hnn", "base", "wls")
DEFAULT_PRESETS = ("ideal", "kobuki", "kobuki-harsh")


def run_metrics(rec) -> dict[str, Any]:
    """The per-run figures of the module docstring from a lockstep Recording."""
    err = np.abs(rec.k_hat - rec.true_gain) / rec.true_gain  # (T, n, 2)
    settle = [settling_time(rec.t, err[:, i, :], ESTIMATE_BAND) for i in range(err.shape[1])]
    ratios = region_ratios_from_areas(rec.areas[-1], float(rec.workspace.area))
    return {
        "settling_s": settle,
        "final_error": err[-1].ravel().tolist(),
        "weak_ratio": float(ratios[0]),
        "position_error_m": float(np.max(rec.position_error[-1])),
        "cost": float(rec.cost[-1]),
        "wall_s": float(rec.wall_time_s),
    }


def _one(job: tuple[str, str, str, int, float | None]) -> dict[str, Any]:
    """One run in a worker: (scenario ref, preset, estimator, seed, duration)."""
    from simworld.lockstep import run_lockstep
    from swarm.mission.scenario import load_scenario
    from swarm.mission.sensing import sensing_preset

    ref, preset, estimator, seed, duration = job
    sc = dataclasses.replace(load_scenario(ref), seed=seed, sensing=sensing_preset(preset))
    rec = run_lockstep(sc, estimator, duration_s=duration, frame_every_s=0)
    return {"preset": preset, "estimator": estimator, "seed": seed, **run_metrics(rec)}


def run_all(ref: str, seeds: Sequence[int], presets: Sequence[str] = DEFAULT_PRESETS,
            estimators: Sequence[str] = DEFAULT_ESTIMATORS, duration_s: float | None = None,
            jobs: int = 1, progress: Callable[[int, int, dict], None] | None = None
            ) -> list[dict[str, Any]]:
    """Every (preset, estimator, seed) run of scenario ``ref``; ``ideal`` is always included
    (the weak robot's ratio is measured against it)."""
    presets = list(dict.fromkeys(["ideal", *presets]))
    work = [(ref, p, e, int(s), duration_s) for s in seeds for p in presets for e in estimators]
    rows: list[dict[str, Any]] = []
    if jobs <= 1:
        for job in work:
            rows.append(_one(job))
            if progress is not None:
                progress(len(rows), len(work), rows[-1])
        return rows
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        for row in pool.map(_one, work):
            rows.append(row)
            if progress is not None:
                progress(len(rows), len(work), row)
    return rows


def _pct(values: Iterable[float], q: float) -> float | None:
    v = [x for x in values if x is not None and math.isfinite(x)]
    return float(np.percentile(v, q)) if v else None


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One line per (preset, estimator): the pooled statistics of the module docstring."""
    ideal_ratio = {(r["estimator"], r["seed"]): r["weak_ratio"] for r in rows
                   if r["preset"] == "ideal"}
    keys = list(dict.fromkeys((r["preset"], r["estimator"]) for r in rows))
    out = []
    for preset, est in keys:
        group = [r for r in rows if r["preset"] == preset and r["estimator"] == est]
        settle = [s for r in group for s in r["settling_s"]]
        settled = [s for s in settle if s is not None]
        errors = [e for r in group for e in r["final_error"]]
        rel = [r["weak_ratio"] / ideal_ratio[(est, r["seed"])] for r in group
               if ideal_ratio.get((est, r["seed"]))]
        out.append({
            "preset": preset, "estimator": est, "seeds": len(group),
            "settling_median_s": _pct(settled, 50) if len(settled) * 2 > len(settle) else None,
            "settling_iqr_s": (_pct(settled, 25), _pct(settled, 75)),
            "not_settled": len(settle) - len(settled), "robots": len(settle),
            "error_median": _pct(errors, 50), "error_p95": _pct(errors, 95),
            "weak_ratio_vs_ideal_median": _pct(rel, 50),
            "weak_ratio_vs_ideal_worst": max((abs(x - 1.0) for x in rel), default=None),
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
            "error median | error p95 | weak ratio / ideal (worst) | position error m | "
            "cost | wall s |")
    out = [head, "|" + " --- |" * 11]
    for s in lines:
        lo, hi = s["settling_iqr_s"]
        out.append(
            f"| {s['preset']} | {s['estimator']} | {s['seeds']} | "
            f"{_f(s['settling_median_s'], '.2f')} ({_f(lo, '.2f')}-{_f(hi, '.2f')}) | "
            f"{s['not_settled']}/{s['robots']} | {_f(_mul(s['error_median']), '.2f')} % | "
            f"{_f(_mul(s['error_p95']), '.2f')} % | "
            f"{_f(s['weak_ratio_vs_ideal_median'], '.3f')} "
            f"({_f(_mul(s['weak_ratio_vs_ideal_worst']), '.1f')} %) | "
            f"{_f(s['position_error_median_m'], '.3f')} | {_f(s['cost_median'], '.1f')} | "
            f"{_f(s['wall_median_s'], '.1f')} |")
    return "\n".join(out)


def _mul(v: float | None) -> float | None:
    return None if v is None else 100.0 * v


def error_plot(rows: list[dict[str, Any]], path: Path, title: str) -> Path:
    """Box plot of the final |K_hat - K| / K per (preset, estimator), log scale (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = list(dict.fromkeys((r["preset"], r["estimator"]) for r in rows))
    data = [[max(e, 1e-6) * 100 for r in rows if (r["preset"], r["estimator"]) == k
             for e in r["final_error"]] for k in keys]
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


def write(rows: list[dict[str, Any]], out_dir: Path, name: str, command: str) -> dict[str, Path]:
    """runs.json, table.md and errors.png in ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    lines = summarise(rows)
    files = {"runs": out_dir / "runs.json", "table": out_dir / "table.md",
             "plot": out_dir / "errors.png"}
    files["runs"].write_text(json.dumps({"scenario": name, "command": command, "runs": rows,
                                         "summary": lines}, indent=1))
    files["table"].write_text(f"{name}: `{command}`\n\n{table(lines)}\n")
    error_plot(rows, files["plot"], f"{name}: final gain error per sensing and estimator")
    return files


TARGETS = {"settling_median_s": 2.0, "error_median": 0.005, "error_p95": 0.015,
           "harsh_error_median": 0.015, "weak_ratio_vs_ideal": 0.02}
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
