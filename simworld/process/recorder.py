"""Recording a fleet run from outside: the world's truth and what every agent gossips.

The simworld process subscribes to every agent's state (``swarm/F/*/state``) like any peer,
validates it, and once per control period stores the true poses and each robot's newest state
(``FleetRecorder.sample``). ``recording()`` turns that into the same ``simworld.lockstep.Recording``
the lockstep world produces, so summary.json, the figures and the MCAP replay are written by the
same code. Rows before an agent's first state hold its initial values (point from the true pose,
weight 0, K_hat the estimator's initial output); afterwards the newest state is carried forward,
and ``age`` says how old it was (s), so a dead robot's frozen values are visible as such.
The cells drawn for replays are the global GPVD of the live robots' newest gossip; in a room
(a workspace with obstacles) the room's cells of the scenario's kind (``swarm.rooms.room_partition``:
geodesic, or Euclidean clipped to the free space), computed when the recording is made rather than
in the world's loop (a geodesic diagram of 15 robots takes some 0.2 s, its outlines 0.3 s, on an
idle machine), and kept every ``ROOM_FRAME_EVERY_S`` at most, so that the world writes its outputs
within the launcher's grace period.
A state must also be plausible for the scenario's fleet (``swarm.plausibility``, weights and
deltas around the initial weight 0) to be recorded; rejections are counted by reason.
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter
from collections.abc import Iterable
from typing import Any

import numpy as np

from simworld.lockstep import FRAME_TOL, Recording
from swarm import wire
from swarm.agent import Agent
from swarm.config import DEFAULT_ESTIMATOR
from swarm.control import offset_point
from swarm.geometry import gpvd_cells, workspace_mass
from swarm.mission.build import agent_params_of, density_of, workspace_of
from swarm.mission.scenario import Scenario
from swarm.plausibility import PeerBounds, screen_sample
from swarm.ratelog import RejectionLog
from swarm.rooms import room_partition

log = logging.getLogger(__name__)

#: The shortest interval (s of scenario time) between two recorded frames in a room.
ROOM_FRAME_EVERY_S = 2.0


class FleetRecorder:
    """Newest validated state per robot, sampled into time series."""

    def __init__(self, sc: Scenario, fleet: str, estimator: str = DEFAULT_ESTIMATOR,
                 live_timeout_s: float = 1.0, frame_every_s: float = 0.5,
                 r_max: float | None = None) -> None:
        self.sc = sc
        self.fleet = fleet
        self.estimator = estimator
        self.ids = [int(i) for i in sc.ids()]
        self.index = {rid: k for k, rid in enumerate(self.ids)}
        self.live_timeout_s = float(live_timeout_s)
        self.ws = workspace_of(sc)
        self.frame_every_s = float(frame_every_s)
        if self.ws.has_obstacles and self.frame_every_s > 0:
            self.frame_every_s = max(self.frame_every_s, ROOM_FRAME_EVERY_S)
        self.density = density_of(sc)
        params = agent_params_of(sc, estimator)
        probe = Agent(self.ids[0], params, self.ws, self.density)
        self._k0 = np.asarray(probe.initial_state(0.0).k_hat, dtype=float)
        self.bounds = PeerBounds.for_scenario(sc, probe, r_max=r_max)  # r_max: as the agents'

        self.seq = wire.SequenceFilter(stale_s=live_timeout_s)
        self.latest: dict[int, tuple[wire.State, float]] = {}
        self.rejected = 0
        self.rejections: Counter[str] = Counter()  # by reason (their sum is ``rejected``)
        self.frame_errors = 0  # global cells that could not be computed (drawn as absent)
        self._errors = RejectionLog(log)
        self.rows: list[dict] = []
        self.frames: dict[int, list | None] = {}  # None: a room's frame not yet computed
        self._next_frame = 0.0
        self.started = time.perf_counter()

    def screen(self, key: str, payload) -> wire.State | None:
        """The validated state of a received sample, or None (counted): the states inbox's
        screen, so that a flood cannot supersede genuine gossip."""
        if isinstance(payload, wire.State):
            return payload
        msg, reason = screen_sample(key, payload, self.fleet, "state", time.time(), self.index,
                                    self.bounds, self._errors)
        if isinstance(msg, wire.State):  # a "state" key decodes to a State or is rejected
            return msg
        self.rejected += 1
        self.rejections[reason or "internal"] += 1
        return None

    def ingest(self, items: Iterable[tuple[str, bytes, float]]) -> None:
        """Validate gossip and keep each robot's newest state with its arrival time (s)."""
        for key, payload, at in items:
            msg = self.screen(key, payload)
            if msg is None:
                continue
            if self.seq.accept(msg, at):
                self.latest[msg.header.id] = (msg, at)

    def sample(self, t: float, true_poses: np.ndarray, commands: np.ndarray) -> None:
        """One row at scenario time ``t`` (s)."""
        n = len(self.ids)
        pts = offset_point(true_poses, self.sc.params.l)
        row: dict[str, Any] = {"t": float(t), "poses": np.array(true_poses, dtype=float),
               "commands": np.array(commands, dtype=float), "points": pts.copy(),
               "targets": pts.copy(), "k_hat": np.tile(self._k0, (n, 1)),
               "weights": np.zeros(n), "deltas": np.full(n, -math.hypot(*self._k0)),
               "areas": np.zeros(n), "masses": np.zeros(n), "cost": np.zeros(n),
               "age": np.full(n, np.inf), "neighbours": [()] * n}
        for rid, (s, at) in self.latest.items():
            k = self.index[rid]
            row["points"][k] = s.point
            row["targets"][k] = s.target
            row["k_hat"][k] = s.k_hat
            row["weights"][k] = s.weight
            row["deltas"][k] = s.delta
            row["areas"][k] = s.area
            row["masses"][k] = s.mass
            row["cost"][k] = s.cost
            row["age"][k] = t - at
            row["neighbours"][k] = s.neighbours
        self.rows.append(row)
        if self.frame_every_s > 0 and t + 1e-9 >= self._next_frame:
            self.frames[len(self.rows) - 1] = None if self.ws.has_obstacles \
                else self._global_cells(row, boundary=True)
            self._next_frame += self.frame_every_s

    def live(self, row: dict) -> np.ndarray:
        """Robots whose newest state in ``row`` is fresh."""
        return row["age"] <= self.live_timeout_s

    def _global_cells(self, row: dict, boundary: bool):
        """The live robots' global cells (their boundaries with ``boundary``); all absent, and
        counted in ``frame_errors``, if they cannot be computed."""
        live = self.live(row)
        out: list = [None] * len(self.ids)
        idx = np.flatnonzero(live)
        if len(idx) == 0:
            return out
        try:
            cells = self._cells(row["points"][idx], np.asarray(self.sc.radii())[idx],
                                row["weights"][idx])
        except Exception as exc:  # the world's loop must go on: this frame shows no cells
            self.frame_errors += 1
            self._errors.reject("frame_error", f"{type(exc).__name__}: {exc}")
            return out
        for k, c in zip(idx, cells):
            if c.is_empty:
                continue
            out[k] = c.boundary_points(FRAME_TOL) if boundary else c
        return out

    def _cells(self, points: np.ndarray, radii: np.ndarray, weights: np.ndarray) -> list:
        """The global cells of one configuration: the GPVD, or a room's cells."""
        if self.ws.has_obstacles:
            return room_partition(self.ws, points, radii, weights, self.sc.cells,
                                  self.density if self.sc.cells == "geodesic" else None)
        return gpvd_cells(points, radii, weights, self.ws)

    def recording(self, wall_time_s: float | None = None) -> Recording:
        """The run so far as a ``Recording`` (rows at the sampling times)."""
        if not self.rows:
            raise ValueError("nothing recorded: the run produced no rows")
        rows = self.rows
        stack = lambda name: np.array([r[name] for r in rows])  # noqa: E731
        pts, tg = stack("points"), stack("targets")
        sc = self.sc
        rec = Recording(
            scenario=sc, estimator=self.estimator, ids=sc.ids(), radii=sc.radii(),
            true_gain=sc.gains() * np.broadcast_to(np.asarray(sc.params.kp, dtype=float), (2,)),
            workspace=self.ws, t=stack("t"), poses=stack("poses"), points=pts, targets=tg,
            k_hat=stack("k_hat"), weights=stack("weights"), deltas=stack("deltas"),
            areas=stack("areas"), masses=stack("masses"),
            position_error=np.hypot(*(tg - pts).transpose(2, 0, 1)),
            # Only the live robots' terms: a dead robot's last report is not coverage.
            cost=(stack("cost") * (stack("age") <= self.live_timeout_s)).sum(axis=1),
            commands=stack("commands"),
            workspace_mass=self.ws.area if self.density is None
            else workspace_mass(self.ws, self.density),
            wall_time_s=time.perf_counter() - self.started if wall_time_s is None
            else wall_time_s)
        for k, frame in self.frames.items():
            if frame is None:  # a room's, computed once
                self.frames[k] = self._global_cells(rows[k], boundary=True)
        rec.frames = dict(self.frames)
        if self.ws.has_obstacles:
            rec.cells = []  # as the lockstep world: a room's cells are drawn from the frames
        else:
            last = self._global_cells(rows[-1], boundary=False)
            rec.cells = [c for c in last] if any(c is not None for c in last) else []
            if rec.cells and any(c is None for c in rec.cells):
                rec.cells = []  # the final-cells figure then draws the last frame's boundaries
        rec.frames.setdefault(len(rows) - 1, self._global_cells(rows[-1], boundary=True))
        rec.diagnostics = {"rejected_by_recorder": self.rejected}
        return rec

    def ideal_cover(self, row: int, mask: np.ndarray) -> float:
        """Area (m^2) of the global GPVD of the robots in ``mask`` at row ``row``, from their
        newest gossip (the partition they should converge to)."""
        r = self.rows[row]
        idx = np.flatnonzero(mask)
        cells = self._cells(r["points"][idx], np.asarray(self.sc.radii())[idx],
                            r["weights"][idx])
        return float(sum(c.area for c in cells))

    def ages(self) -> np.ndarray:
        """(T, n) age of each robot's newest state at each row (s; inf before the first)."""
        return np.array([r["age"] for r in self.rows])

    def neighbour_lists(self) -> list[list[tuple[int, ...]]]:
        """Per row, per robot, the ids its newest state lists as bounding its cell."""
        return [r["neighbours"] for r in self.rows]
