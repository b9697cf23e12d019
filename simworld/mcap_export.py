"""Write a run as an MCAP file that replays in Foxglove (3D panel and Plot panel).

Uses the foxglove-sdk package (import ``foxglove``) and its well-known schemas; everything is in
the frame ``world`` (m, the workspace frame). Topics:

- ``/workspace`` (foxglove.SceneUpdate, once at t = 0): the boundary of S;
- ``/robots`` (SceneUpdate, every control step): per robot a body disk of radius r_robot at the
  true axle centre, a heading arrow and its id;
- ``/uncertainty`` (SceneUpdate, every step): the uncertainty circle of radius r_i around the
  measured generator point P_i;
- ``/centroids`` (SceneUpdate, every step): the cell centroid C_i and the segment P_i -> C_i;
- ``/cells`` (SceneUpdate, at every recorded frame): the cell boundaries; an empty cell deletes
  its entity;
- ``/metrics`` (JSON, every step): t, cost and per agent K_hat, K_hat - K, w, delta, |C - P|,
  area, for the Plot panel (e.g. ``/metrics.agents[0].weight``).

Log times are simulation times (t = 0 at the epoch), so the file is the same for the same run.
"""

from __future__ import annotations

import math
from pathlib import Path

import foxglove
import numpy as np
from foxglove.channels import SceneUpdateChannel
from foxglove.messages import (ArrowPrimitive, Color, CylinderPrimitive, LinePrimitive,
                               LinePrimitiveLineType, Point3, Pose, Quaternion, SceneEntity,
                               SceneEntityDeletion, SceneEntityDeletionType, SceneUpdate,
                               SpherePrimitive, TextPrimitive, Timestamp, Vector3)
from matplotlib.colors import to_rgba

from .report.plotting import agent_colour

TOPICS = ("/workspace", "/robots", "/uncertainty", "/centroids", "/cells", "/metrics")
FRAME = "world"
CIRCLE_SEGMENTS = 48

METRICS_SCHEMA = {
    "type": "object",
    "title": "simworld.Metrics",
    "properties": {
        "t": {"type": "number", "description": "simulation time, s"},
        "cost": {"type": "number", "description": "coverage cost H, eq. 7"},
        "agents": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    name: {"type": "number"} for name in (
                        "id", "k_hat_x", "k_hat_y", "k_err_x", "k_err_y", "weight", "delta",
                        "position_error", "area")
                },
            },
        },
    },
}


def _ns(t: float) -> int:
    return int(round(t * 1e9))


def _colour(i: int, n: int, alpha: float = 1.0):
    """The agent's colour in the figures (simworld.report.plotting), as a foxglove Color."""
    r, g, b, _ = to_rgba(agent_colour(i, n))
    return Color(r=r, g=g, b=b, a=alpha)


def _pose(x: float, y: float, yaw: float = 0.0, z: float = 0.0):
    return Pose(position=Vector3(x=float(x), y=float(y), z=z),
                orientation=Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))


def _points(xy: np.ndarray) -> list:
    return [Point3(x=x, y=y, z=0.0) for x, y in np.asarray(xy, dtype=float).tolist()]


def _loop(points: np.ndarray | list, colour, thickness: float = 0.02, pose=None):
    pts = points if isinstance(points, list) else _points(points)
    return LinePrimitive(type=LinePrimitiveLineType.LineLoop, pose=pose or _pose(0.0, 0.0),
                         thickness=thickness, color=colour, points=pts)


def _timestamp(t: float):
    ns = _ns(t)
    return Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


class _Scene:
    """Builds the SceneUpdate messages of one run (precomputed colours and circle shapes)."""

    def __init__(self, rec) -> None:
        self.rec = rec
        self.n = len(rec.ids)
        self.colours = [_colour(i, self.n) for i in range(self.n)]
        self.faint = [_colour(i, self.n, 0.35) for i in range(self.n)]
        phi = np.linspace(0.0, 2.0 * np.pi, CIRCLE_SEGMENTS, endpoint=False)
        unit = np.column_stack([np.cos(phi), np.sin(phi)])
        self.circles = [_points(unit * max(float(r), 1e-3)) for r in rec.radii]
        self.r_robot = float(rec.scenario.params.r_robot)

    def _entity(self, t: float, name: str, i: int, **primitives):
        return SceneEntity(timestamp=_timestamp(t), frame_id=FRAME,
                           id=f"{name}-{int(self.rec.ids[i])}", **primitives)

    def workspace(self):
        v = np.asarray(self.rec.workspace.vertices)
        line = _loop(v, Color(r=0.1, g=0.1, b=0.1, a=1.0), 0.03)
        return SceneUpdate(entities=[SceneEntity(timestamp=_timestamp(0.0), frame_id=FRAME,
                                                 id="workspace", lines=[line])])

    def robots(self, k: int):
        t = float(self.rec.t[k])
        d = 2.0 * max(self.r_robot, 0.02)
        ents = []
        for i in range(self.n):
            x, y, th = (float(v) for v in self.rec.poses[k, i])
            ents.append(self._entity(
                t, "robot", i,
                cylinders=[CylinderPrimitive(pose=_pose(x, y, th, 0.03),
                                             size=Vector3(x=d, y=d, z=0.06), bottom_scale=1.0,
                                             top_scale=1.0, color=self.faint[i])],
                arrows=[ArrowPrimitive(pose=_pose(x, y, th, 0.07), shaft_length=0.6 * d,
                                       shaft_diameter=0.02, head_length=0.3 * d,
                                       head_diameter=0.06, color=self.colours[i])],
                texts=[TextPrimitive(pose=_pose(x, y, 0.0, 0.2), billboard=True, font_size=14,
                                     scale_invariant=True, color=self.colours[i],
                                     text=str(int(self.rec.ids[i])))]))
        return SceneUpdate(entities=ents)

    def uncertainty(self, k: int):
        t = float(self.rec.t[k])
        ents = [self._entity(t, "uncertainty", i, lines=[_loop(
            self.circles[i], self.colours[i], 0.015,
            _pose(*self.rec.points[k, i]))]) for i in range(self.n)]
        return SceneUpdate(entities=ents)

    def centroids(self, k: int):
        t = float(self.rec.t[k])
        ents = []
        for i in range(self.n):
            (px, py), (cx, cy) = self.rec.points[k, i], self.rec.targets[k, i]
            if not (math.isfinite(cx) and math.isfinite(cy)):
                cx, cy = px, py
            seg = LinePrimitive(type=LinePrimitiveLineType.LineList, pose=_pose(0.0, 0.0),
                                thickness=0.01, color=self.colours[i],
                                points=[Point3(x=float(px), y=float(py)),
                                        Point3(x=float(cx), y=float(cy))])
            dot = SpherePrimitive(pose=_pose(cx, cy), size=Vector3(x=0.06, y=0.06, z=0.06),
                                  color=self.colours[i])
            ents.append(self._entity(t, "centroid", i, spheres=[dot], lines=[seg]))
        return SceneUpdate(entities=ents)

    def cells(self, k: int):
        t = float(self.rec.t[k])
        ents, gone = [], []
        for i, pts in enumerate(self.rec.frames[k]):
            if pts is None or len(pts) < 3:
                gone.append(SceneEntityDeletion(timestamp=_timestamp(t),
                                                type=SceneEntityDeletionType.MatchingId,
                                                id=f"cell-{int(self.rec.ids[i])}"))
            else:
                ents.append(self._entity(t, "cell", i, lines=[_loop(pts, self.colours[i])]))
        return SceneUpdate(entities=ents, deletions=gone)


def metrics_message(rec, k: int) -> dict:
    """The ``/metrics`` JSON message of step ``k`` (plain floats; NaN becomes None). Pure."""
    def num(x) -> float | None:
        v = float(x)
        return v if math.isfinite(v) else None

    err = rec.k_hat[k] - rec.true_gain
    return {"t": num(rec.t[k]), "cost": num(rec.cost[k]), "agents": [
        {"id": int(rec.ids[i]), "k_hat_x": num(rec.k_hat[k, i, 0]),
         "k_hat_y": num(rec.k_hat[k, i, 1]), "k_err_x": num(err[i, 0]),
         "k_err_y": num(err[i, 1]), "weight": num(rec.weights[k, i]),
         "delta": num(rec.deltas[k, i]), "position_error": num(rec.position_error[k, i]),
         "area": num(rec.areas[k, i])} for i in range(len(rec.ids))]}


def write_mcap(rec, path: str | Path) -> dict[str, int]:
    """Write the Recording to ``path`` (overwritten) as MCAP; returns messages per topic."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    scene = _Scene(rec)
    ctx = foxglove.Context()
    counts = dict.fromkeys(TOPICS, 0)
    with foxglove.open_mcap(path, allow_overwrite=True, context=ctx):
        ch = {name: SceneUpdateChannel(name, context=ctx) for name in TOPICS[:-1]}
        metrics = foxglove.Channel("/metrics", schema=METRICS_SCHEMA, context=ctx)

        def log(topic: str, msg, t: float) -> None:
            (metrics if topic == "/metrics" else ch[topic]).log(msg, log_time=_ns(t))
            counts[topic] += 1

        log("/workspace", scene.workspace(), 0.0)
        for k in range(len(rec.t)):
            t = float(rec.t[k])
            log("/robots", scene.robots(k), t)
            log("/uncertainty", scene.uncertainty(k), t)
            log("/centroids", scene.centroids(k), t)
            if k in rec.frames:
                log("/cells", scene.cells(k), t)
            log("/metrics", metrics_message(rec, k), t)
    return counts
