"""The world's running safety figures (issue 15): what summary.json's ``safety`` section reports
at the end of a run, kept one sample of true poses at a time so that the world can publish them
while it runs (``keys.world_status``, role "world"), and their check on the receiving side.

Pure: no I/O, no clock. The figures are those of ``simworld.outputs.report.summary``
(``true_clearance``, ``min_obstacle_clearance``) on the same samples, so at the end of a run they
equal the summary's (tests/test_safety_figures.py).
"""

from __future__ import annotations

import math

import numpy as np

from simworld.outputs.report.summary import min_obstacle_clearance, true_clearance

#: The values of the world's status (``values`` of a wire.Status, role "world"): the scenario
#: time of the last sample (s), samples so far, the smallest true centre distance so far (m),
#: samples with a contact, the contact distance 2 r_robot (m) and, in a room, the smallest
#: body clearance to an obstacle or the wall so far (m). A figure not yet defined (one robot, no
#: sample) is left out.
WORLD_VALUES = ("t", "samples", "min_true_distance_m", "contacts", "contact_distance_m",
                "min_obstacle_clearance_m")
_COUNTS = ("samples", "contacts")


class RunningSafety:
    """The safety figures of the true poses sampled so far (``update`` per recorded sample)."""

    def __init__(self, r_robot: float, workspace=None) -> None:
        """``r_robot``: body radius (m); ``workspace``: a ``Workspace`` (its obstacles and wall
        give the clearance, only when it has obstacles, as in the summary)."""
        self.r_robot = float(r_robot)
        self.contact_m = 2.0 * self.r_robot
        self.ws = workspace if workspace is not None and workspace.has_obstacles else None
        self.t = math.nan
        self.samples = 0
        self.contacts = 0
        self.min_distance_m = math.inf
        self.min_obstacle_m = math.inf

    def update(self, t: float, poses: np.ndarray) -> None:
        """Take the true poses (n, 3) (m, m, rad) at scenario time ``t`` (s)."""
        p = np.asarray(poses, dtype=float)[None]
        d = float(true_clearance(p)[0])
        self.min_distance_m = min(self.min_distance_m, d)
        self.contacts += int(d < self.contact_m)
        if self.ws is not None:
            self.min_obstacle_m = min(self.min_obstacle_m,
                                      min_obstacle_clearance(self.ws, p, self.r_robot))
        self.samples += 1
        self.t = float(t)

    def values(self) -> dict[str, float | int]:
        """The status values (``WORLD_VALUES``; the undefined ones left out)."""
        out: dict[str, float | int] = {"samples": self.samples, "contacts": self.contacts,
                                       "contact_distance_m": self.contact_m}
        for name, v in (("t", self.t), ("min_true_distance_m", self.min_distance_m),
                        ("min_obstacle_clearance_m", self.min_obstacle_m)):
            if math.isfinite(v):
                out[name] = v
        return out


def world_values_problem(values: dict) -> str | None:
    """Why a received world status's ``values`` are not the world's figures (a name not in
    ``WORLD_VALUES``, a count that is not a non-negative int, a negative distance), or None.
    The values are already finite numbers (``wire.decode``)."""
    for name, v in values.items():
        if name not in WORLD_VALUES:
            return f"unknown value {name!r}"
        if name in _COUNTS and not (isinstance(v, int) and v >= 0):
            return f"{name} {v!r} is not a count"
        if name in ("min_true_distance_m", "contact_distance_m") and v < 0:
            return f"{name} {v!r} < 0"
    return None
