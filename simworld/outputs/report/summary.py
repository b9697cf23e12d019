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

SUMMARY_VERSION = 2
"""Bumped when a key of the summary changes meaning or disappears (2: ``wall_time_s`` without the
kernels' compilation, which ``compile_time_s`` reports)."""

GOAL_REACHED_M = 0.05
"""A robot in goal mode has reached its goal when its true P ends within this (m)."""

SUMMARY_KEYS = ("summary_version", "scenario", "description", "estimator", "weight_law", "seed",
                "n_agents", "control_dt_s", "n_steps", "sim_time_s", "wall_time_s",
                "compile_time_s", "real_time_factor", "settling_time_s", "settling_bands",
                "initial_cost", "final_cost", "workspace_area_m2", "neutral_region_ratio",
                "robot1_ratio_over_others", "diagnostics", "safety", "gossip", "uncertified_steps",
                "range_cut_steps", "deliveries_per_agent_s", "agents", "sensing", "complete", "cut_short", "missing")
"""Every top-level key of a summary that ``build_summary`` writes (the fleet adds ``fleet``)."""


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


def true_clearance(poses: np.ndarray) -> np.ndarray:
    """The smallest true distance between two robots' centres (axle centres, m) at each row of
    ``poses`` (T, n, 3) (m, m, rad): (T,), inf for fewer than two robots."""
    p = np.asarray(poses, dtype=float)[..., :2]
    if p.shape[1] < 2:
        return np.full(p.shape[0], math.inf)
    i, j = np.triu_indices(p.shape[1], 1)
    return np.min(np.linalg.norm(p[:, i] - p[:, j], axis=-1), axis=1)


def min_obstacle_clearance(ws, poses: np.ndarray, r_robot: float) -> float:
    """The smallest true distance (m) of a robot body (a disk of radius r_robot about the axle
    centre) to an obstacle or the outer wall over ``poses`` (T, n, 3): the exact clearance of
    the centres (``Workspace.clearance``) minus r_robot; negative for a body in an obstacle."""
    p = np.asarray(poses, dtype=float)[..., :2].reshape(-1, 2)
    return float(np.min(ws.clearance(p))) - r_robot


def safety_section(rec) -> dict[str, Any]:
    """What the world saw of safety: ``min_true_distance_m`` (the smallest true centre distance
    over the run, m; None for one robot), ``contacts`` (steps at which two bodies touched: a true
    centre distance below 2 r_robot), ``contact_distance_m`` (that 2 r_robot), and the agent
    steps whose command the safety layer changed (``filtered_steps``) or, finding no safe
    velocity, stopped (``braked_steps``; None where the run does not report them). With goals
    (goal mode): ``goals`` (robots with one), ``goals_reached`` (their true P within
    GOAL_REACHED_M of it at the end) and ``max_goal_error_m``. In a workspace with obstacles:
    ``min_obstacle_clearance_m`` (``min_obstacle_clearance``) and ``cells``, the agents' cell
    kind."""
    clearance = true_clearance(rec.poses)
    sc = rec.scenario
    contact = 2.0 * float(sc.params.r_robot)
    diag = rec.diagnostics
    out: dict[str, Any] = {
        "min_true_distance_m": _num(np.min(clearance)) if len(clearance) else None,
        "contacts": int(np.sum(clearance < contact)),
        "contact_distance_m": contact,
        "filtered_steps": int(diag["guarded"]) if "guarded" in diag else None,
        "braked_steps": int(diag["braked"]) if "braked" in diag else None,
    }
    ws = getattr(rec, "workspace", None)
    if ws is not None and ws.has_obstacles and len(rec.poses):
        out["min_obstacle_clearance_m"] = _num(min_obstacle_clearance(
            ws, rec.poses, float(sc.params.r_robot)))
        out["cells"] = sc.cells
    goals = [(i, r.goal) for i, r in enumerate(sc.robots) if getattr(r, "goal", None) is not None]
    if goals and len(rec.poses):
        final = np.asarray(rec.poses[-1], dtype=float)
        l = float(sc.params.l)
        err = [math.hypot(final[i, 0] + l * math.cos(final[i, 2]) - g[0],
                          final[i, 1] + l * math.sin(final[i, 2]) - g[1]) for i, g in goals]
        out.update(goals=len(goals), goals_reached=int(sum(e <= GOAL_REACHED_M for e in err)),
                   max_goal_error_m=_num(max(err)))
    return out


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
        "compile_time_s": float(getattr(rec, "compile_time_s", 0.0)),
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
        "safety": safety_section(rec),
        **gossip_keys(rec),
        "agents": agent_rows(rec),
        "sensing": sc.sensing.as_dict(),
        **completeness(None, ()),
    }


def gossip_keys(rec) -> dict[str, Any]:
    """``gossip`` ("all" or "local"), ``uncertified_steps`` (agent steps whose locality
    certificate failed on what was heard), ``range_cut_steps`` (steps of the limited-range law:
    a cell cut at the radio's range, docs/fleet.md) and ``deliveries_per_agent_s`` (neighbour rows handed
    to one agent per simulated second) of a run; a recording without them heard everyone."""
    n = len(rec.ids)
    sim = float(rec.t[-1])
    deliveries = getattr(rec, "deliveries", None)
    return {
        "gossip": getattr(rec, "gossip", "all"),
        "uncertified_steps": int(getattr(rec, "uncertified_steps", 0)),
        "range_cut_steps": int(getattr(rec, "range_cut_steps", 0)),
        "deliveries_per_agent_s": (_num(deliveries / n / sim)
                                   if deliveries is not None and n and sim > 0 else None),
    }


def completeness(cut_short: str | None, missing: tuple[str, ...] | list[str]) -> dict[str, Any]:
    """The summary's completeness keys: ``complete`` (the run reached its end and wrote every
    output and section), ``cut_short`` (why it ended early, None if it did not) and ``missing``
    (the outputs or sections it did not write)."""
    return {"complete": cut_short is None and not missing, "cut_short": cut_short,
            "missing": list(missing)}


def summary_gaps(summary: dict[str, Any]) -> list[str]:
    """What a summary says, or shows, is missing from its run: absent keys, the reason the run
    was cut short, outputs or sections not written. Empty for a complete run (also for a
    summary older than the completeness keys that has every other key)."""
    gaps = []
    absent = [k for k in SUMMARY_KEYS if k not in summary
              and k not in ("complete", "cut_short", "missing", "gossip", "uncertified_steps",
                            "range_cut_steps", "deliveries_per_agent_s", "safety")]
    if absent:
        gaps.append("the summary has no " + ", ".join(absent))
    if summary.get("cut_short"):
        gaps.append(str(summary["cut_short"]))
    missing = summary.get("missing") or []
    if missing:
        gaps.append("not written: " + ", ".join(map(str, missing)))
    if summary.get("complete") is False and not gaps:
        gaps.append("marked incomplete")
    return gaps
