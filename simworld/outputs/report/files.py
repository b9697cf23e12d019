"""Writing the outputs of one run into a folder (the only file access of simworld.outputs.report).

Every file is written to a temporary file in the same folder and renamed over its final name
(``atomic_path``), so a process killed while writing leaves either no file or a complete one,
never a truncated one. ``summary.json`` is written last: it is the run's index, and a folder
without it holds no finished run. ``read_summary`` says when a run was cut short.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from simworld.outputs.report import figures, maps
from simworld.outputs.report.summary import build_summary, summary_gaps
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

OUTPUT_FILES = ("summary.json", "timeseries.npz", "region_ratios.md", *FIGURES, "run.mcap",
                "state_age.npy", "world.json")
"""Every file a run writes into its folder (the fleet's world adds state_age.npy, or world.json
when it recorded nothing); ``clear_outputs`` removes them before a new run writes."""

PARTIAL_MARK = ".partial-"
"""In the name of a temporary file that is renamed when complete (``atomic_path``)."""


class IncompleteRunError(ValueError):
    """A run folder without a finished run: no summary, an unreadable one, or a run cut short.
    The message names the folder and what is missing."""


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path to write ``path`` through: in the same folder, with the same suffix (the
    writers choose the format by it), hidden and named ``.STEM.partial-PID.SUFFIX``. When the
    block ends normally the file is flushed to disk and renamed over ``path`` (one atomic step);
    when it raises, the temporary file is removed. A process killed inside the block leaves
    ``path`` as it was (absent, after ``clear_outputs``) and a stale partial file, which the
    next ``clear_outputs`` removes."""
    final = Path(path)
    tmp = final.with_name(f".{final.stem}{PARTIAL_MARK}{os.getpid()}{final.suffix}")
    try:
        yield tmp
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, final)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (``atomic_path``)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def write_json(path: str | Path, data: dict[str, Any]) -> Path:
    """Write ``data`` as indented JSON, atomically (NaN is not allowed: summaries hold None
    instead)."""
    return write_text(path, json.dumps(data, indent=2, allow_nan=False) + "\n")


def write_array(path: str | Path, array: np.ndarray) -> Path:
    """Write one array as ``.npy``, atomically."""
    with atomic_path(path) as tmp:
        np.save(tmp, array)
    return Path(path)


def clear_outputs(out_dir: str | Path) -> None:
    """Remove a previous run's outputs (``OUTPUT_FILES``, summary.json first) and stale partial
    files from ``out_dir``, so that what a new run leaves is all its own."""
    out = Path(out_dir)
    for name in OUTPUT_FILES:
        (out / name).unlink(missing_ok=True)
    for stale in out.glob(f".*{PARTIAL_MARK}*"):
        stale.unlink(missing_ok=True)


def read_summary(path: str | Path, require_complete: bool = False) -> dict[str, Any]:
    """Read a ``summary.json`` (or the one in folder ``path``).

    IncompleteRunError, naming the folder, when there is none or it is not valid JSON, and with
    ``require_complete`` also when the run was cut short (``summary_gaps``: a stop before the
    end, a dead launcher, outputs or sections not written).
    """
    p = Path(path)
    if p.is_dir():
        p = p / "summary.json"
    if not p.is_file():
        raise IncompleteRunError(f"{p.parent}: no summary.json: the run did not finish writing "
                                 "its outputs (killed, failed, or still running)")
    try:
        data = json.loads(p.read_text())
    except (OSError, ValueError) as exc:
        raise IncompleteRunError(f"{p}: not a readable summary ({exc})") from None
    if not isinstance(data, dict):
        raise IncompleteRunError(f"{p}: not a summary (a JSON object)")
    if require_complete:
        gaps = summary_gaps(data)
        if gaps:
            raise IncompleteRunError(f"{p.parent}: the run was cut short: " + "; ".join(gaps))
    return data


def write_run_outputs(rec, out_dir: str | Path, weight_law: str = "paper", mcap: bool = True,
                      summary: dict[str, Any] | None = None, draw: bool = True,
                      arrays: Mapping[str, np.ndarray] | None = None,
                      mcap_log: list | None = None
                      ) -> tuple[dict[str, Any], dict[str, Path]]:
    """Write timeseries.npz, region_ratios.md, the figures, run.mcap and then summary.json.

    ``summary``: the summary to write (default: ``build_summary`` of ``rec``); ``draw=False``
    skips the figures and ``mcap=False`` the MCAP file; ``arrays``: more ``.npy`` files by name;
    ``mcap_log``: more ``/log`` lines for the MCAP (``simworld.outputs.mcap.LogEntry``).
    The previous run's outputs are removed first (``clear_outputs``). Returns the summary and
    the written files by name.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    clear_outputs(out)
    if summary is None:
        summary = build_summary(rec, weight_law)
    files: dict[str, Path] = {}
    for name, array in (arrays or {}).items():
        files[name] = write_array(out / name, array)
    with atomic_path(out / "timeseries.npz") as tmp:
        # mypy matches **arrays against allow_pickle (bool) too, although no array has that name
        np.savez_compressed(tmp, **timeseries_arrays(rec))  # type: ignore[arg-type]
    files["timeseries.npz"] = out / "timeseries.npz"
    files["region_ratios.md"] = write_text(out / "region_ratios.md",
                                           region_ratio_document(summary))
    if draw:
        for name, fig in FIGURES.items():
            with atomic_path(out / name) as tmp:
                fig(rec, tmp)
            files[name] = out / name
    if mcap:
        from simworld.outputs.mcap import write_mcap

        with atomic_path(out / "run.mcap") as tmp:
            write_mcap(rec, tmp, log_entries=mcap_log)
        files["run.mcap"] = out / "run.mcap"
    files["summary.json"] = write_json(out / "summary.json", summary)
    return summary, files
