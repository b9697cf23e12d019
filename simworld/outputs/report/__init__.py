"""Outputs of a simulated run: summary, time series, figures, tables, settling times.

Pure builders (``settling``, ``ratios``, ``summary``, ``timeseries``, ``tables``, ``docs``) with
the paper's reference values (``paper``), figure drawing (``figures``, ``maps``, on the shared
setup of ``plotting``), the one module that writes a run folder (``files``) and the progress line
of long runs (``progress``).
"""

from simworld.outputs.report.files import (
    FIGURES,
    IncompleteRunError,
    read_summary,
    write_run_outputs,
)
from simworld.outputs.report.settling import Settling, settling_time, settling_times
from simworld.outputs.report.summary import build_summary, summary_gaps

__all__ = ["FIGURES", "IncompleteRunError", "Settling", "build_summary", "read_summary",
           "settling_time", "settling_times", "summary_gaps", "write_run_outputs"]
