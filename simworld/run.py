"""Runs of the lockstep simulation with their outputs: ``simworld run``, ``compare``, ``report``.

Each run writes into its folder: summary.json, timeseries.npz, region_ratios.md, the figures
fig4-fig9 and fig16 (PNG) and run.mcap (see docs/results.md).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from simworld.lockstep import Recording, run_lockstep
from simworld.outputs.report.docs import results_section, splice_results_section
from simworld.outputs.report.files import write_run_outputs
from simworld.outputs.report.progress import Progress
from swarm.config import DEFAULT_ESTIMATOR
from swarm.estimation.registry import ESTIMATOR_NAMES
from swarm.mission.scenario import Scenario, load_scenario
from swarm.mission.sensing import sensing_preset

DEFAULT_OUT = Path("out")


class RunError(Exception):
    """A bad request (scenario, estimator, duration, document): a one-line message for the user."""


@dataclass
class RunResult:
    """One finished run: its summary, its folder and files, and the Recording."""

    summary: dict[str, Any]
    out_dir: Path
    files: dict[str, Path]
    recording: Recording


def load(ref: str) -> Scenario:
    """The scenario named ``ref`` (bundled) or at path ``ref``; RunError with the reason."""
    try:
        return load_scenario(ref)
    except (FileNotFoundError, ValueError, OSError) as exc:
        raise RunError(str(exc)) from None


def with_cells(sc: Scenario, cells: str | None) -> Scenario:
    """``sc`` with ``workspace.cells`` replaced by ``cells`` (None: unchanged); the name gains
    ``-clipped`` for the baseline, so that its default output folder is its own."""
    if cells is None or cells == sc.cells:
        return sc
    name = f"{sc.name}-{cells}" if cells == "clipped" else sc.name
    return dataclasses.replace(sc, cells=cells, name=name)


def with_sensing(sc: Scenario, preset: str | None) -> Scenario:
    """``sc`` with the ``[sensing]`` table replaced by ``preset`` (None: unchanged)."""
    if preset is None:
        return sc
    try:
        return dataclasses.replace(sc, sensing=sensing_preset(preset))
    except ValueError as exc:
        raise RunError(str(exc)) from None


def scenario_with_sensing(ref: str, preset: str | None, folder: str | Path,
                          cells: str | None = None) -> Path:
    """Write the scenario file of ``ref`` with ``[sensing] preset = PRESET`` (None: as it is)
    and ``[workspace] cells = CELLS`` (None: as it is) into ``folder`` (as ``scenario.toml``)
    for the processes of a fleet, which each read the file; a raster density's relative
    ``file`` and the workspace's relative ``map`` are made absolute. Returns the new file's
    path."""
    import tomli_w

    from swarm.mission.scenario import resolve_scenario
    from swarm.validation import ScenarioError, read_toml

    try:
        src = resolve_scenario(ref)
        data = read_toml(src, ScenarioError, "scenario")
    except (FileNotFoundError, ValueError, OSError) as exc:
        raise RunError(str(exc)) from None
    density = data.get("density")
    if isinstance(density, dict) and isinstance(density.get("file"), str):
        data["density"] = {**density, "file": str((src.parent / density["file"]).resolve())}
    workspace = data.get("workspace")
    if isinstance(workspace, dict):
        if isinstance(workspace.get("map"), str):
            workspace = {**workspace, "map": str((src.parent / workspace["map"]).resolve())}
        if cells is not None:
            workspace = {**workspace, "cells": cells}
        data["workspace"] = workspace
    changes = []
    if preset is not None:
        data["sensing"] = {"preset": sensing_preset(preset).preset}
        changes.append(f"[sensing] preset = {preset!r}")
    if cells is not None:
        changes.append(f"[workspace] cells = {cells!r}")
    out = Path(folder) / "scenario.toml"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(f"# {src.name} with {', '.join(changes) or 'no change'}\n\n"
                   + tomli_w.dumps(data))
    return out


def check_request(estimator: str, duration_s: float | None) -> None:
    """RunError for an unknown estimator or a non-positive duration."""
    if estimator not in ESTIMATOR_NAMES:
        raise RunError(f"unknown estimator {estimator!r} (choose from {', '.join(ESTIMATOR_NAMES)})")
    if duration_s is not None and not (duration_s > 0 and math.isfinite(duration_s)):
        raise RunError(f"--duration must be a positive number of seconds, got {duration_s:g}")


def run(sc: Scenario, estimator: str = DEFAULT_ESTIMATOR, duration_s: float | None = None,
        out_dir: str | Path | None = None, progress: bool | TextIO = True,
        mcap: bool = True, weight_law: str = "paper", gossip: str = "all",
        range_m: float | None = None) -> RunResult:
    """Simulate ``sc`` with ``estimator`` for ``duration_s`` s (default: the scenario's) and
    write its outputs to ``out_dir`` (default out/<scenario name>). ``gossip``: "all" or
    "local", ``range_m`` (m, local only): a radio of that range, under the limited-range law
    (``simworld.lockstep.run_lockstep``).

    ``progress``: True for a progress line on stderr, a stream for one there, False for none.
    """
    check_request(estimator, duration_s)
    if range_m is not None and not (gossip == "local" and math.isfinite(range_m)
                                    and range_m > 0):
        raise RunError(f"--range-m: a finite range > 0 m, with --gossip local (got {range_m:g} "
                       f"m with --gossip {gossip})")
    out = DEFAULT_OUT / sc.name if out_dir is None else Path(out_dir)
    bar = None
    if progress is not False:
        bar = Progress(f"{sc.name} {estimator}", None if progress is True else progress)
    rec = run_lockstep(sc, estimator=estimator, duration_s=duration_s, weight_law=weight_law,
                       progress=bar, gossip=gossip, range_m=range_m)
    if bar is not None:
        bar.close(float(rec.t[-1]))
    summary, files = write_run_outputs(rec, out, weight_law=weight_law, mcap=mcap)
    return RunResult(summary, out, files, rec)


def compare(sc: Scenario, duration_s: float | None = None, out_dir: str | Path | None = None,
            estimators: tuple[str, ...] = ("hnn", "base"), progress: bool | TextIO = True,
            mcap: bool = True) -> dict[str, RunResult]:
    """The same scenario and seed with each estimator, into out_dir/<estimator>
    (default out/compare-<scenario name>)."""
    root = DEFAULT_OUT / f"compare-{sc.name}" if out_dir is None else Path(out_dir)
    for est in estimators:
        check_request(est, duration_s)
    return {est: run(sc, est, duration_s, root / est, progress, mcap) for est in estimators}


def report(refs: list[str], docs: str | Path | None, duration_s: float | None = None,
           out_dir: str | Path | None = None, command: str = "",
           progress: bool | TextIO = True, mcap: bool = True, sensing: str | None = None) -> str:
    """Compare hnn and base on each scenario, write the runs under out_dir/<name>/ (default
    out/report) and return the results section; with ``docs``, replace that section there.
    ``sensing``: a preset replacing every scenario's ``[sensing]`` table (None: the files');
    the paper's results are ``"ideal"``."""
    scenarios = [with_sensing(load(r), sensing) for r in refs]
    root = DEFAULT_OUT / "report" if out_dir is None else Path(out_dir)
    document = None
    if docs is not None:
        try:
            document = Path(docs).read_text()
        except OSError as exc:
            raise RunError(f"cannot read {docs}: {exc.strerror or exc}") from None
        try:
            splice_results_section(document, "")
        except ValueError as exc:
            raise RunError(f"{docs}: {exc}") from None
    results = {}
    for sc in scenarios:
        runs = compare(sc, duration_s, root / sc.name, progress=progress, mcap=mcap)
        results[sc.name] = {est: r.summary for est, r in runs.items()}
    section = results_section(results, command or "simworld report " + " ".join(refs))
    if docs is not None and document is not None:  # read above whenever docs is given
        Path(docs).write_text(splice_results_section(document, section))
    return section
