"""Writing the outputs of one run into a folder (the only file access of simworld.outputs.report)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from simworld.outputs.report import figures, maps
from simworld.outputs.report.summary import build_summary
from simworld.outputs.report.tables import region_ratio_document
from simworld.outputs.report.timeseries import timeseries_arrays

FIGURES = {
    "fig4_position_error.png": figures.fig_position_error,
    "fig5_cost.png": figures.fig_cost,
    "fig6_estimation_error.png": figures.fig_estimation_error,
    "fig7_delta.png": figures.fig_delta,
    "fig8_weights.png": figures.fig_weights,
    "fig9_trajectories.png": maps.fig_trajectories,
    "fig16_final_cells.png": maps.fig_final_cells,
}
"""PNG file name -> drawing function (paper figure number in the name)."""


def write_json(path: Path, data: dict[str, Any]) -> Path:
    """Write ``data`` as indented JSON (NaN is not allowed: summaries hold None instead)."""
    path.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n")
    return path


def read_summary(path: str | Path) -> dict[str, Any]:
    """Read a ``summary.json``."""
    return json.loads(Path(path).read_text())


def write_run_outputs(rec, out_dir: str | Path, weight_law: str = "paper",
                      mcap: bool = True) -> tuple[dict[str, Any], dict[str, Path]]:
    """Write summary.json, timeseries.npz, region_ratios.md, the figures and run.mcap.

    Returns the summary and the written files by name. ``mcap=False`` skips the MCAP file.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = build_summary(rec, weight_law)
    files = {"summary.json": write_json(out / "summary.json", summary)}
    # mypy matches **arrays against allow_pickle (bool) too, although no array has that name
    np.savez_compressed(out / "timeseries.npz", **timeseries_arrays(rec))  # type: ignore[arg-type]
    files["timeseries.npz"] = out / "timeseries.npz"
    files["region_ratios.md"] = out / "region_ratios.md"
    files["region_ratios.md"].write_text(region_ratio_document(summary))
    for name, draw in FIGURES.items():
        files[name] = draw(rec, out / name)
    if mcap:
        from simworld.outputs.mcap import write_mcap

        write_mcap(rec, out / "run.mcap")
        files["run.mcap"] = out / "run.mcap"
    return summary, files
