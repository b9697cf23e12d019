"""Lockstep runs as campaign tasks: one scenario, seed and estimator in, its end metrics out.

``LockstepRun`` is the data of one run (picklable, so a local pool or a cluster worker can take
it); ``lockstep_result`` runs it in the deterministic lockstep world (``simworld.lockstep``) and
returns what a seed sweep compares: the final coverage cost (eq. 7), the largest distance of a
generator from its centroid, the gain estimate's largest relative error, and the diagnostics
counts. The run's seed is in its data, so its result is the same on whichever worker runs it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np

from simworld.experiments.executor import Task
from swarm.config import DEFAULT_ESTIMATOR


@dataclass(frozen=True)
class LockstepRun:
    """One lockstep run: a bundled scenario name or path, the seed it runs with (replacing
    the scenario's), its scenario time (s; None: the scenario's) and the estimator."""

    scenario: str
    seed: int
    duration_s: float | None = None
    estimator: str = DEFAULT_ESTIMATOR

    @property
    def run_id(self) -> str:
        """A folder name: ``<scenario stem>-<estimator>-seed<seed>``."""
        from pathlib import Path

        return f"{Path(self.scenario).stem}-{self.estimator}-seed{self.seed}"


def lockstep_result(run: LockstepRun) -> dict:
    """Run ``run`` and return its parameters and end metrics (JSON-able)."""
    from simworld.lockstep import run_lockstep
    from swarm.mission.scenario import load_scenario

    sc = replace(load_scenario(run.scenario), seed=int(run.seed))
    rec = run_lockstep(sc, run.estimator, run.duration_s, frame_every_s=0.0)
    gain_err = np.abs(rec.k_hat[-1] - rec.true_gain) / np.abs(rec.true_gain)
    return {
        "run_id": run.run_id,
        "parameters": asdict(run),
        "raw": {
            "sim_time_s": float(rec.t[-1]),
            "final_cost": float(rec.cost[-1]),
            "final_max_position_error_m": float(rec.position_error[-1].max()),
            "final_max_gain_error": float(gain_err.max()),
            **{k: int(v) for k, v in rec.diagnostics.items()},
        },
    }


def lockstep_tasks(runs: list[LockstepRun]) -> list[Task]:
    """The executor's tasks of ``runs`` (their ids are the runs' ``run_id``)."""
    return [Task(r.run_id, lockstep_result, r) for r in runs]
