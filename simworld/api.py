"""The Python API for a notebook: load a scenario, run it or step it in the lockstep world, read
a run's recording back from its folder and plot it (docs/api.md, whose example a test runs).

    from simworld import api
    sc = api.load_scenario("paper-15")            # a bundled name or a TOML path
    rec = api.run(sc, duration_s=20, out_dir="out/nb")   # a simworld.lockstep.Recording
    stepper = api.stepper(sc)                     # simworld.stepping.LockstepStepper
    view = stepper.step()                         # one control step (the paper's law)
    run = api.read_recording("out/nb")            # summary.json and timeseries.npz
    fig = api.plot_run(run)                       # paths of P, final cells, cost

Lengths in m, times in s, areas in m^2, as in the outputs (docs/results.md).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from simworld.lockstep import Recording, run_lockstep
from simworld.outputs.report.files import write_run_outputs
from simworld.outputs.report.timeseries import SERIES, frame_cells, timeseries_arrays
from simworld.stepping import LockstepStepper, StepView
from swarm.config import DEFAULT_ESTIMATOR
from swarm.mission.scenario import Scenario, bundled_scenarios, load_scenario

__all__ = ["LockstepStepper", "Recording", "RunRecord", "Scenario", "StepView",
           "bundled_scenarios", "load_scenario", "plot_run", "plot_series", "read_recording",
           "run", "stepper"]


def run(scenario: Scenario | str, estimator: str = DEFAULT_ESTIMATOR, duration_s: float | None = None,
        out_dir: str | Path | None = None, mcap: bool = False) -> Recording:
    """Simulate ``scenario`` (a Scenario, a bundled name or a TOML path) in the lockstep world for
    ``duration_s`` s (default: the scenario's); with ``out_dir``, also write the run's outputs
    there (summary.json, timeseries.npz, figures; ``mcap`` adds run.mcap) as ``simworld run``
    does."""
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    rec = run_lockstep(sc, estimator=estimator, duration_s=duration_s)
    if out_dir is not None:
        write_run_outputs(rec, out_dir, mcap=mcap)
    return rec


def stepper(scenario: Scenario | str, estimator: str = DEFAULT_ESTIMATOR, seed: int | None = None
            ) -> LockstepStepper:
    """The lockstep world of ``scenario`` at step 0, to advance one control step per
    ``.step()`` (the agents' own commands) or ``.step(point_velocities)`` (yours, (n, 2) m/s)."""
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    return LockstepStepper(sc, estimator=estimator, seed=seed)


@dataclass(frozen=True)
class RunRecord:
    """A finished run as its files hold it: ``summary`` (summary.json, or None for a Recording
    not written) and ``arrays`` (timeseries.npz: the series ``t``, ``poses``, ``points``,
    ``targets``, ``weights``, ``cost``... and the constants; see
    simworld/outputs/report/timeseries.py)."""

    summary: dict[str, Any] | None
    arrays: dict[str, np.ndarray]

    @classmethod
    def of(cls, rec: Recording) -> RunRecord:
        """The same view of a Recording still in memory."""
        return cls(None, {k: np.asarray(v) for k, v in timeseries_arrays(rec).items()})

    def __getitem__(self, name: str) -> np.ndarray:
        return self.arrays[name]

    @property
    def series(self) -> tuple[str, ...]:
        """Names of the per-step arrays (first axis: the T = steps + 1 rows of ``t``)."""
        return tuple(n for n in SERIES if n in self.arrays)

    def cells(self, frame: int = -1) -> list[np.ndarray]:
        """Boundaries (m, 2) of every cell at stored frame ``frame`` (default the last)."""
        n = len(self.arrays["frame_steps"])
        if n == 0:
            raise ValueError("this run kept no cell frames")
        return frame_cells(self.arrays, range(n)[frame])


def read_recording(out_dir: str | Path) -> RunRecord:
    """The summary and time series a run wrote into ``out_dir`` (simworld run, simworld fleet,
    swarm demo or ``run(..., out_dir=...)``)."""
    out = Path(out_dir)
    summary_file, series_file = out / "summary.json", out / "timeseries.npz"
    if not series_file.is_file():
        raise FileNotFoundError(f"{series_file}: no time series (was the run written there?)")
    summary = json.loads(summary_file.read_text()) if summary_file.is_file() else None
    with np.load(series_file) as z:
        arrays = {k: z[k] for k in z.files}
    return RunRecord(summary, arrays)


def _record(run: RunRecord | Recording) -> RunRecord:
    return run if isinstance(run, RunRecord) else RunRecord.of(run)


def _colour(i: int) -> Any:
    """Robot at position ``i``: the first (the paper's degraded robot) red, then tab20's colours.
    matplotlib's current backend is kept (a notebook's inline one); the run figures written to
    files use simworld/outputs/report/plotting.py, which selects Agg."""
    import matplotlib

    return "tab:red" if i == 0 else matplotlib.colormaps["tab20"]((i - 1) % 20)


def plot_series(run: RunRecord | Recording, name: str = "position_error", ax: Any = None) -> Any:
    """One per-step series against time, one line per robot (or one for ``cost``) on ``ax``
    (a new figure if None); returns the axes."""
    import matplotlib.pyplot as plt

    r = _record(run)
    if name not in r.series or name == "t":
        raise ValueError(f"no series {name!r}; choose from {', '.join(r.series[1:])}")
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 3.5))
    t, y = r["t"], r[name]
    if y.ndim == 1:
        ax.plot(t, y, color="k")
    else:
        ids = r["ids"]
        for i in range(y.shape[1]):
            vals = y[:, i] if y.ndim == 2 else np.linalg.norm(y[:, i], axis=-1)
            ax.plot(t, vals, color=_colour(i), lw=1, label=f"robot {ids[i]}")
    ax.set_xlabel("t (s)")
    ax.set_ylabel(name)
    return ax


def plot_run(run: RunRecord | Recording) -> Any:
    """A figure of the run: paths of the generator points P over the final cells in the
    workspace, and the coverage cost H (eq. 7) against time."""
    import matplotlib.pyplot as plt

    r = _record(run)
    fig, (ax, ax_cost) = plt.subplots(1, 2, figsize=(11, 4.8))
    ws = np.vstack([r["workspace"], r["workspace"][:1]])
    ax.plot(ws[:, 0], ws[:, 1], color="k", lw=1)
    points, ids = r["points"], r["ids"]
    cells = r.cells() if len(r["frame_steps"]) else [np.empty((0, 2))] * len(ids)
    for i in range(len(ids)):
        colour = _colour(i)
        if len(cells[i]):
            ax.fill(cells[i][:, 0], cells[i][:, 1], color=colour, alpha=0.25, lw=0)
        ax.plot(points[:, i, 0], points[:, i, 1], color=colour, lw=1)
        ax.plot(*points[-1, i], "o", color=colour, ms=4)
    ax.set_aspect("equal")
    ax.set_title("paths of P and final cells")
    plot_series(r, "cost", ax_cost)
    ax_cost.set_title("coverage cost H (eq. 7)")
    fig.tight_layout()
    return fig
