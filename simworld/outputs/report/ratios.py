"""Region ratios of the final cells and the robot-1 comparison (pure functions)."""

from __future__ import annotations

import numpy as np

from simworld.outputs.report.paper import paper_table


def region_ratios_from_areas(areas: np.ndarray, workspace_area: float) -> np.ndarray:
    """Area of each cell over the area of S (n,), from the cell areas (n,) in m^2."""
    if not workspace_area > 0:
        raise ValueError(f"workspace_area: must be > 0, got {workspace_area!r}")
    return np.asarray(areas, dtype=float) / float(workspace_area)


def neutral_ratio(areas: np.ndarray, workspace_area: float) -> float:
    """Share of S claimed by no cell: 1 - sum(areas) / area(S), clipped at 0."""
    return max(0.0, 1.0 - float(np.sum(region_ratios_from_areas(areas, workspace_area))))


def first_over_others(ratios: np.ndarray) -> float:
    """Ratio of agent 1 (the first in the scenario) over the mean ratio of the others.

    NaN for a single agent or when the others' mean is 0.
    """
    r = np.asarray(ratios, dtype=float)
    if len(r) < 2:
        return float("nan")
    rest = float(np.mean(r[1:]))
    return float(r[0] / rest) if rest > 0 else float("nan")


def paper_first_over_others(scenario: str) -> float | None:
    """The paper's value of :func:`first_over_others` (first table column), or None.

    paper-15: 0.0349 over the mean of agents 2-15 of Table 1 (0.58); turtlebot-2: 0.1950 / 0.6484
    of Table 2 (0.30).
    """
    table = paper_table(scenario)
    if table is None:
        return None
    ids = sorted(table.values)
    return first_over_others(np.array([table.values[i][0] for i in ids]))
