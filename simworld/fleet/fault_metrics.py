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
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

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
