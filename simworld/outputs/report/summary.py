"""The run summary (``summary.json`` content) built from a Recording. Pure: no file access."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from simworld.outputs.report.ratios import (
    first_over_others,
    neutral_ratio,
    paper_first_over_others,
    region_ratios_from_areas,
)
from simworld.outputs.report.settling import settling_times

SUMMARY_VERSION = 1
"""Bumped when a key of the summary changes meaning or disappears."""


def _num(x: Any) -> float | None:
    """A JSON-safe float: NaN and infinities become None."""
    v = float(x)
    return v if math.isfinite(v) else None


def _vec(a: np.ndarray) -> list[float | None]:
    return [_num(v) for v in np.ravel(a)]


def agent_rows(rec) -> list[dict[str, Any]]:
    """Final per-agent values of a Recording, one dict per agent in scenario order.

    region_ratio: final cell area / area(S); mass_ratio: final cell mass / mass(S) (equal to
    region_ratio for a uniform density); position: the final generator point P (m);
    position_error: final |C - P| (m); true_gain: the K that K_hat must converge to (1/s).
    """
    ws_area = float(rec.workspace.area)
    ratios = region_ratios_from_areas(rec.areas[-1], ws_area)
    mass_ratios = np.asarray(rec.masses[-1], dtype=float) / float(rec.workspace_mass)
    rows = []
    for i, agent_id in enumerate(np.asarray(rec.ids)):
        rows.append({
            "id": int(agent_id),
            "true_gain": _vec(rec.true_gain[i]),
            "k_hat": _vec(rec.k_hat[-1, i]),
            "weight": _num(rec.weights[-1, i]),
            "delta": _num(rec.deltas[-1, i]),
            "position": _vec(rec.points[-1, i]),
            "radius": _num(rec.radii[i]),
            "area_m2": _num(rec.areas[-1, i]),
            "region_ratio": _num(ratios[i]),
            "mass_ratio": _num(mass_ratios[i]),
            "position_error": _num(rec.position_error[-1, i]),
        })
    return rows


def build_summary(rec, weight_law: str = "paper") -> dict[str, Any]:
    """The summary of a run: settling times, final cost and ratios, per-agent values.

    Times in s, lengths in m, areas and weights in m^2; keys are documented in docs/results.md.
    """
    sc = rec.scenario
    ws_area = float(rec.workspace.area)
    st = settling_times(rec.t, rec.position_error, rec.radii, rec.k_hat, rec.true_gain,
                        rec.deltas)
    ratios = region_ratios_from_areas(rec.areas[-1], ws_area)
    sim_time = float(rec.t[-1])
    wall = float(rec.wall_time_s)
    return {
        "summary_version": SUMMARY_VERSION,
        "scenario": sc.name,
        "description": sc.description,
        "estimator": rec.estimator,
        "weight_law": weight_law,
        "seed": int(sc.seed),
        "n_agents": int(len(rec.ids)),
        "control_dt_s": float(sc.dt),
        "n_steps": int(len(rec.t) - 1),
        "sim_time_s": sim_time,
        "wall_time_s": wall,
        "real_time_factor": _num(sim_time / wall) if wall > 0 else None,
        "settling_time_s": {k: (None if v is None else round(float(v), 9))
                            for k, v in st.times().items()},
        "settling_bands": st.bands(),
        "initial_cost": _num(rec.cost[0]),
        "final_cost": _num(rec.cost[-1]),
        "workspace_area_m2": ws_area,
        "neutral_region_ratio": _num(neutral_ratio(rec.areas[-1], ws_area)),
        "robot1_ratio_over_others": {
            "agent_id": int(rec.ids[0]),
            "value": _num(first_over_others(ratios)),
            "paper": paper_first_over_others(sc.name),
        },
        "diagnostics": {k: int(v) for k, v in rec.diagnostics.items()},
        "agents": agent_rows(rec),
    }
