"""Outcomes of process faults, measured on a fleet recording (pure).

For each kill, freeze or restart of robot d at scenario time a (s):

- ``detect_s``: time from a until no live robot lists d as bounding its cell any more (the peers
  dropped it: liveliness DELETE after a kill, lease expiry after a freeze). None if that never
  happened; 0 if nobody listed d just before the fault.
- ``absorbed_s`` (kill, and restart while down): time from a until the live robots' cells cover
  at least ``ABSORBED_FRACTION`` of the area the live robots' cells covered just before the fault (d's area
  re-partitioned among the others). None if never.
- ``reconverged_s`` (kill): time from a until every live robot is within ``RECONVERGED_M`` of
  the centroid of its cell (|C_i - P_i|): the survivors have spread over d's area.
- ``rejoin_s`` (freeze, restart): time from the end of the fault window until some live robot
  lists d again. None if never.

And the safety of every run, from the world's true poses (the robots' bodies are disks of
radius r_robot around the axle centres; the workspace is convex):

- ``body_clearance``: per row, the smallest gap between two bodies (m; <= 0: touching) and the
  largest distance a body reaches beyond the workspace (m; <= 0: every body inside);
- ``window_safety``: the same over a time window, and how far one robot drove in it (m), for
  the hostile peer's attack phases;
- ``true_coverage_cost``: the coverage cost of where the robots really are, which nothing the
  agents report can change (a corrupted state can make the recorded cost meaningless: weights
  of 1e300 leave H + sum_i w_i M_i to rounding).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from swarm.geometry import Workspace, gpvd_cells
from swarm.mission.faults import ProcessFault

#: Fraction of the pre-fault covered area the survivors must cover for "absorbed".
ABSORBED_FRACTION = 0.98
#: Distance to the centroid (m) under which a robot counts as re-converged after a kill.
RECONVERGED_M = 0.1


def _first(ts: np.ndarray, ok: np.ndarray, start: float) -> float | None:
    idx = np.flatnonzero((ts >= start) & ok)
    return None if len(idx) == 0 else float(ts[idx[0]])


def fault_outcomes(t: np.ndarray, areas: np.ndarray, ages: np.ndarray,
                   neighbours: Sequence[Sequence[Sequence[int]]], ids: Sequence[int],
                   faults: Sequence[ProcessFault], live_timeout_s: float,
                   position_error: np.ndarray | None = None,
                   ideal_cover: Callable[[int, np.ndarray], float] | None = None) -> list[dict]:
    """One dict per fault (see the module docstring). Arrays are rows of the recording:
    t (T,), areas (T, n) m^2, ages (T, n) s, neighbours[T][n] id lists, position_error (T, n)
    |C - P| in m. ``ideal_cover(row, live_mask)``: area (m^2) of the ideal partition among the
    robots of the mask at that row (needed for ``absorbed_s``)."""
    t = np.asarray(t, dtype=float)
    areas = np.asarray(areas, dtype=float)
    live = np.asarray(ages, dtype=float) <= live_timeout_s
    index = {int(r): k for k, r in enumerate(ids)}
    out = []
    for f in faults:
        if f.kind not in ("kill", "freeze", "restart"):
            out.append({"kind": f.kind, "robot": f.robot, "at_s": f.at_s,
                        "duration_s": f.duration_s, "rate": f.rate})
            continue
        assert f.robot is not None  # swarm.mission.faults requires it of kill, freeze, restart
        d = index[f.robot]
        listed = np.array([any(f.robot in neighbours[r][k] for k in range(len(ids))
                               if k != d and live[r, k]) for r in range(len(t))], dtype=bool)
        before = np.flatnonzero(t < f.at_s)
        row: dict = {"kind": f.kind, "robot": f.robot, "at_s": f.at_s,
                     "duration_s": f.duration_s}
        if len(before) == 0:
            row["error"] = "the fault happened before the first recorded row"
            out.append(row)
            continue
        b = before[-1]
        row["listed_before"] = int(sum(f.robot in neighbours[b][k] for k in range(len(ids))
                                       if k != d))
        gone = _first(t, ~listed, f.at_s)
        row["detect_s"] = None if gone is None else round(gone - f.at_s, 4)
        if f.kind in ("kill", "restart"):
            others = live.copy()
            others[:, d] = False
            covered = (areas * others).sum(axis=1)
            end = f.at_s + (f.duration_s if f.kind == "restart" else np.inf)
            hit = None
            if ideal_cover is not None:
                for r in np.flatnonzero((t >= f.at_s) & (t < end)):
                    if others[r].any() and covered[r] >= ABSORBED_FRACTION * \
                            ideal_cover(int(r), others[r]):
                        hit = float(t[r])
                        break
            row["absorbed_s"] = None if hit is None else round(hit - f.at_s, 4)
            row["covered_final_m2"] = round(float((areas[-1] * live[-1]).sum()), 6)
            if f.kind == "kill" and position_error is not None:
                err = np.where(others, np.asarray(position_error, dtype=float), 0.0).max(axis=1)
                near = _first(t, err <= RECONVERGED_M, f.at_s + 1e-9)
                row["reconverged_s"] = None if near is None else round(near - f.at_s, 4)
        if f.kind in ("freeze", "restart"):
            end = f.at_s + f.duration_s
            back = _first(t, listed, end)
            row["rejoin_s"] = None if back is None else round(back - end, 4)
        out.append(row)
    return out


def body_clearance(poses: np.ndarray, r_robot: float, workspace: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(gap (T,), outside (T,)) of true poses (T, n, 3) (x, y m, theta rad): the smallest
    distance between two bodies, |c_i - c_j| - 2 r_robot (m; inf for one robot), and the
    largest distance a body reaches beyond the convex workspace with vertices (m, 2), the
    largest edge violation n_k . c_i - b_k plus r_robot (m)."""
    c = np.asarray(poses, dtype=float)[..., :2]
    n = c.shape[1]
    if n > 1:
        i, j = np.triu_indices(n, k=1)
        gap = np.linalg.norm(c[:, i] - c[:, j], axis=-1).min(axis=1) - 2.0 * r_robot
    else:
        gap = np.full(len(c), np.inf)
    outside = np.asarray(Workspace(workspace).signed_distance(c), dtype=float).max(axis=1) \
        + r_robot
    return gap, outside


def true_coverage_cost(poses: np.ndarray, l: float, ws: Workspace, density=None) -> float | None:
    """sum_i int_(V_i) |q - P_i|^2 phi(q) dq over the Voronoi cells V_i (no weights, no
    uncertainty radii) of the true generator points P_i = (x, y) + l (cos th, sin th) of one
    row of true poses (n, 3); m^4 under a uniform density. None if the cells cannot be built
    (e.g. two points on top of each other)."""
    pose = np.asarray(poses, dtype=float)
    p = pose[:, :2] + l * np.column_stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])])
    zeros = np.zeros(len(p))
    try:
        cells = gpvd_cells(p, zeros, zeros, ws)
    except ValueError:
        return None
    return float(sum(c.moments(density).second for c in cells if not c.is_empty))


def path_length(t: np.ndarray, poses: np.ndarray, k: int, start: float, end: float) -> float:
    """Distance robot column ``k`` drove between scenario times start and end (s), m."""
    rows = np.flatnonzero((np.asarray(t) >= start) & (np.asarray(t) <= end))
    if len(rows) < 2:
        return 0.0
    xy = np.asarray(poses, dtype=float)[rows, k, :2]
    return float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())


def window_safety(t: np.ndarray, gap: np.ndarray, outside: np.ndarray, start: float,
                  end: float) -> dict:
    """The smallest body gap and the largest distance outside (m) between scenario times
    start and end (s); None for both when no row falls in the window."""
    rows = np.flatnonzero((np.asarray(t) >= start) & (np.asarray(t) <= end))
    if len(rows) == 0:
        return {"min_gap_m": None, "max_outside_m": None}
    return {"min_gap_m": round(float(np.min(gap[rows])), 4),
            "max_outside_m": round(float(np.max(outside[rows])), 4)}


def cover_range(t: np.ndarray, cover: np.ndarray, start: float, end: float
                ) -> tuple[float | None, float | None]:
    """(min, max) of ``cover`` (T,) between scenario times start and end (s)."""
    rows = np.flatnonzero((np.asarray(t) >= start) & (np.asarray(t) <= end))
    if len(rows) == 0:
        return None, None
    return round(float(cover[rows].min()), 4), round(float(cover[rows].max()), 4)


def cells_cover(areas: np.ndarray, live: np.ndarray, workspace_area: float,
                exclude: int | None = None) -> np.ndarray:
    """(T,) sum of the live robots' reported cell areas over the workspace's area: below 1 by
    the neutral region of the guaranteed cells, 0 when every cell is empty, above 1 when cells
    overlap. Column ``exclude`` (an impersonated member, whose entries are the impostor's) is
    left out."""
    a = np.where(np.asarray(live, dtype=bool), np.asarray(areas, dtype=float), 0.0)
    if exclude is not None:
        a = np.delete(a, exclude, axis=1)
    return a.sum(axis=1) / float(workspace_area)


def hostile_outcomes(phases: Sequence[dict], start_wall: float, time_scale: float,
                     t: np.ndarray, poses: np.ndarray, gap: np.ndarray, outside: np.ndarray,
                     target: int | None, cover: np.ndarray | None = None) -> list[dict]:
    """One row per attack phase of the hostile peer (its ``hostile-phase`` records, wall-clock
    times): the window in scenario time (``at_s`` first message, ``end_s`` last, ``settled_s``
    end of the quiet after it), what it sent and moved (the record's ``rejected`` counters and
    ``silent`` agents), and from the true poses over [at_s, settled_s]: the smallest body gap
    and the largest distance outside (m), and how far robot column ``target`` drove (m); with
    ``cover`` (``cells_cover``), its smallest and largest value in the window."""
    out = []
    for p in phases:
        at, end, settled = ((float(p[k]) - start_wall) * time_scale
                            for k in ("start_wall", "end_wall", "settled_wall"))
        row = {"attack": p["attack"], "at_s": round(at, 3), "end_s": round(end, 3),
               "settled_s": round(settled, 3), "sent": int(p["sent"]),
               "complete": bool(p.get("complete", True)), "rejected": dict(p["rejected"]),
               "agents_reporting": int(p["agents_reporting"]), "silent": list(p["silent"]),
               "claimed_id": p.get("claimed_id")}
        row.update(window_safety(t, gap, outside, at, settled))
        row["target_moved_m"] = None if target is None else \
            round(path_length(t, poses, target, at, settled), 4)
        if cover is not None:
            row["cover_min"], row["cover_max"] = cover_range(t, cover, at, settled)
        out.append(row)
    return out
