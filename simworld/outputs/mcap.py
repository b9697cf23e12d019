"""Write a run as an MCAP file that replays in Foxglove (3D panel and Plot panel).

Uses the foxglove-sdk package (import ``foxglove``) and its well-known schemas; everything is in
the frame ``world`` (m, the workspace frame). Topics:

- ``/workspace`` (foxglove.SceneUpdate, once at t = 0): the boundary of S and, in a room, the
  obstacles (entity ``obstacles``: their union's rings as lines, filled by a triangle list);
- ``/robots`` (SceneUpdate, every control step): per robot a body disk of radius r_robot at the
  true axle centre, a heading arrow and its id;
- ``/uncertainty`` (SceneUpdate, every step): the uncertainty circle of radius r_i around the
  measured generator point P_i;
- ``/centroids`` (SceneUpdate, every step): the cell centroid C_i and the segment P_i -> C_i;
- ``/cells`` (SceneUpdate, at every recorded frame): the cell boundaries; an empty cell deletes
  its entity;
- ``/metrics`` (JSON, every step): t, cost and per agent K_hat, K_hat - K, w, delta, |C - P|,
  area, for the Plot panel (e.g. ``/metrics.agents[0].weight``);
- ``/tf`` (foxglove.FrameTransforms, every step): a frame ``robot_<id>`` per robot at its true
  base pose in ``world``, so a panel can follow a robot;
- ``/log`` (foxglove.Log, for the Log panel): the run's start and end, the faults the run went
  through (``fault_log``: each start and end, for a fleet run whose world enacts them; the
  lockstep world does not), the diagnostics counted over the run (empty cells, fallbacks,
  saturations) and, given by the caller, the messages rejected by reason.

``layouts/swarm.foxglove-layout.json`` next to this module is a Foxglove layout for these
topics (3D scene, cost and weight plots, Log panel).

Log times are simulation times (t = 0 at the epoch), so the file is the same for the same run.
"""

from __future__ import annotations

import math
from pathlib import Path

import foxglove
import numpy as np
from foxglove.channels import FrameTransformsChannel, LogChannel, SceneUpdateChannel
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CylinderPrimitive,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    TriangleListPrimitive,
    Vector3,
)
from matplotlib.colors import to_rgba

from simworld.outputs.report.plotting import agent_colour

#: The Foxglove topics of a replay (and of the live view), ``/metrics`` last.
SCENE_TOPICS = ("/workspace", "/robots", "/uncertainty", "/centroids", "/cells", "/metrics")
FRAME = "world"
#: The transforms and log topics of a replay (and of the live view).
TF_TOPIC, LOG_TOPIC = "/tf", "/log"
#: One line of ``/log``: (time s, level "info" / "warning" / "error", name, message).
LogEntry = tuple[float, str, str, str]
_LEVELS = {"info": LogLevel.Info, "warning": LogLevel.Warning, "error": LogLevel.Error}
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
        # The live view only (simworld.outputs.live.LiveState.safety_figures).
        "safety": {
            "type": "object",
            "properties": {
                "min_true_distance_m": {"type": "number", "description": "world, so far, m"},
                "contacts": {"type": "integer", "description": "world samples with a contact"},
                "contact_distance_m": {"type": "number", "description": "2 r_robot, m"},
                "min_obstacle_clearance_m": {"type": "number", "description": "rooms, m"},
                "world_t": {"type": "number", "description": "world's last sample, s"},
                "filtered_steps": {"type": "integer", "description": "summed over agents"},
                "braked_steps": {"type": "integer", "description": "summed over agents"},
                "agents_reporting": {"type": "integer"},
            },
        },
    },
}


def _ns(t: float) -> int:
    return int(round(t * 1e9))


def _colour(i: int, n: int, alpha: float = 1.0):
    """The agent's colour in the figures (simworld.outputs.report.plotting), as a foxglove Color."""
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


def obstacle_triangles(obstacles) -> np.ndarray:
    """Triangles (m, 3, 2) that tile the union of the obstacles (shapely Polygons, m) exactly:
    its constrained Delaunay triangulation. Pure."""
    import shapely

    if not len(obstacles):
        return np.empty((0, 3, 2))
    tri = shapely.get_parts(shapely.constrained_delaunay_triangles(
        shapely.union_all(list(obstacles))))
    return np.array([np.asarray(t.exterior.coords)[:3] for t in tri]).reshape(-1, 3, 2)


def _obstacle_entity(obstacles) -> tuple[list, list] | None:
    """The lines (every ring of the obstacles' union) and the fill (one triangle list,
    ``obstacle_triangles``) of the obstacles (shapely Polygons, m); None for none."""
    import shapely

    if not len(obstacles):
        return None
    union = shapely.union_all(list(obstacles))
    edge, fill = Color(r=0.1, g=0.1, b=0.1, a=1.0), Color(r=0.35, g=0.35, b=0.35, a=0.8)
    lines = [_loop(np.asarray(ring.coords)[:-1], edge, 0.02)
             for poly in shapely.get_parts(union) for ring in [poly.exterior, *poly.interiors]]
    corners = obstacle_triangles(obstacles).reshape(-1, 2)
    return lines, [TriangleListPrimitive(pose=_pose(0.0, 0.0), points=_points(corners),
                                         color=fill)]


def _timestamp(t: float):
    ns = _ns(t)
    return Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


class SceneBuilder:
    """Builds the SceneUpdate messages of a fleet (colours and circle shapes precomputed).

    Shared by the MCAP replay (``write_mcap``) and the live view (``simworld.outputs.live``). The robots
    are fixed at construction (their ids, in the scenario's order, which sets the colours); every
    method takes the time ``t`` (s) and arrays with one row per robot. ``present`` (optional, a
    bool per robot) leaves out the robots not known at ``t`` and deletes their entities.
    """

    def __init__(self, ids, radii, r_robot: float, workspace_vertices, obstacles=()) -> None:
        self.ids = [int(i) for i in ids]
        self.obstacles = _obstacle_entity(obstacles)
        self.n = len(self.ids)
        self.vertices = np.asarray(workspace_vertices, dtype=float)
        self.colours = [_colour(i, self.n) for i in range(self.n)]
        self.faint = [_colour(i, self.n, 0.35) for i in range(self.n)]
        phi = np.linspace(0.0, 2.0 * np.pi, CIRCLE_SEGMENTS, endpoint=False)
        self.unit = np.column_stack([np.cos(phi), np.sin(phi)])
        self.radii = [float(r) for r in radii]
        self.circles = [self._circle(r) for r in self.radii]
        self.r_robot = float(r_robot)

    @classmethod
    def of_recording(cls, rec) -> SceneBuilder:
        return cls(rec.ids, rec.radii, rec.scenario.params.r_robot, rec.workspace.vertices,
                   rec.workspace.obstacles)

    def _circle(self, r: float) -> list:
        return _points(self.unit * max(float(r), 1e-3))

    def _entity(self, t: float, name: str, i: int, **primitives):
        return SceneEntity(timestamp=_timestamp(t), frame_id=FRAME,
                           id=f"{name}-{self.ids[i]}", **primitives)

    def _update(self, t: float, name: str, present, make) -> SceneUpdate:
        ents, gone = [], []
        for i in range(self.n):
            if present is None or present[i]:
                ents.append(make(i))
            else:
                gone.append(SceneEntityDeletion(timestamp=_timestamp(t),
                                                type=SceneEntityDeletionType.MatchingId,
                                                id=f"{name}-{self.ids[i]}"))
        return SceneUpdate(entities=ents, deletions=gone) if gone else SceneUpdate(entities=ents)

    def workspace(self, t: float = 0.0):
        line = _loop(self.vertices, Color(r=0.1, g=0.1, b=0.1, a=1.0), 0.03)
        ents = [SceneEntity(timestamp=_timestamp(t), frame_id=FRAME, id="workspace",
                            lines=[line])]
        if self.obstacles is not None:
            lines, triangles = self.obstacles
            ents.append(SceneEntity(timestamp=_timestamp(t), frame_id=FRAME, id="obstacles",
                                    lines=lines, triangles=triangles))
        return SceneUpdate(entities=ents)

    def robots(self, t: float, poses, present=None):
        """Body disk, heading arrow and id at each base pose (x, y, theta)."""
        d = 2.0 * max(self.r_robot, 0.02)

        def make(i):
            x, y, th = (float(v) for v in poses[i])
            return self._entity(
                t, "robot", i,
                cylinders=[CylinderPrimitive(pose=_pose(x, y, th, 0.03),
                                             size=Vector3(x=d, y=d, z=0.06), bottom_scale=1.0,
                                             top_scale=1.0, color=self.faint[i])],
                arrows=[ArrowPrimitive(pose=_pose(x, y, th, 0.07), shaft_length=0.6 * d,
                                       shaft_diameter=0.02, head_length=0.3 * d,
                                       head_diameter=0.06, color=self.colours[i])],
                texts=[TextPrimitive(pose=_pose(x, y, 0.0, 0.2), billboard=True, font_size=14,
                                     scale_invariant=True, color=self.colours[i],
                                     text=str(self.ids[i]))])
        return self._update(t, "robot", present, make)

    def uncertainty(self, t: float, points, present=None, radii=None):
        """The uncertainty circle around each generator point; ``radii`` (optional) replaces
        the radii given at construction."""
        def make(i):
            circle = self.circles[i] if radii is None or float(radii[i]) == self.radii[i] \
                else self._circle(radii[i])
            return self._entity(t, "uncertainty", i, lines=[_loop(
                circle, self.colours[i], 0.015, _pose(*points[i]))])
        return self._update(t, "uncertainty", present, make)

    def centroids(self, t: float, points, targets, present=None):
        """Each cell centroid C_i and the segment P_i -> C_i."""
        def make(i):
            (px, py), (cx, cy) = points[i], targets[i]
            if not (math.isfinite(cx) and math.isfinite(cy)):
                cx, cy = px, py
            seg = LinePrimitive(type=LinePrimitiveLineType.LineList, pose=_pose(0.0, 0.0),
                                thickness=0.01, color=self.colours[i],
                                points=[Point3(x=float(px), y=float(py)),
                                        Point3(x=float(cx), y=float(cy))])
            dot = SpherePrimitive(pose=_pose(cx, cy), size=Vector3(x=0.06, y=0.06, z=0.06),
                                  color=self.colours[i])
            return self._entity(t, "centroid", i, spheres=[dot], lines=[seg])
        return self._update(t, "centroid", present, make)

    def cells(self, t: float, boundaries):
        """Each cell's boundary (an (m, 2) array); None or fewer than 3 points deletes it."""
        ents, gone = [], []
        for i, pts in enumerate(boundaries):
            if pts is None or len(pts) < 3:
                gone.append(SceneEntityDeletion(timestamp=_timestamp(t),
                                                type=SceneEntityDeletionType.MatchingId,
                                                id=f"cell-{self.ids[i]}"))
            else:
                ents.append(self._entity(t, "cell", i, lines=[_loop(pts, self.colours[i])]))
        return SceneUpdate(entities=ents, deletions=gone)


def frame_transforms(t: float, ids, poses, present=None) -> FrameTransforms:
    """A ``robot_<id>`` frame in ``world`` at each base pose (x, y m, theta rad)."""
    ts = _timestamp(t)
    out = []
    for i, rid in enumerate(ids):
        if present is not None and not present[i]:
            continue
        x, y, th = (float(v) for v in poses[i])
        out.append(FrameTransform(timestamp=ts, parent_frame_id=FRAME,
                                  child_frame_id=f"robot_{int(rid)}",
                                  translation=Vector3(x=x, y=y, z=0.0),
                                  rotation=Quaternion(x=0.0, y=0.0, z=math.sin(th / 2),
                                                      w=math.cos(th / 2))))
    return FrameTransforms(transforms=out)


def log_message(entry: LogEntry) -> Log:
    """The foxglove.Log of one entry."""
    t, level, name, message = entry
    return Log(timestamp=_timestamp(t), level=_LEVELS.get(level, LogLevel.Info),
               message=str(message), name=str(name), file="", line=0)


def fault_log(faults) -> list[LogEntry]:
    """The scenario's faults (``swarm.mission.faults``) as log entries: a warning at each start
    (kind, robot, duration), an info at each end. Pure."""
    out: list[LogEntry] = []
    for f in faults:
        kind = getattr(f, "kind", type(f).__name__)
        at = float(getattr(f, "at_s", 0.0))
        robot = getattr(f, "robot", None)
        dur = float(getattr(f, "duration_s", 0.0) or 0.0)
        who = "the fleet" if robot is None else f"robot {robot}"
        out.append((at, "warning", "fault", f"{kind} of {who} starts"
                    + (f" for {dur:g} s" if dur > 0 else "")))
        if dur > 0:
            out.append((at + dur, "info", "fault", f"{kind} of {who} ends"))
    return out


def rejection_log(t: float, rejections) -> list[LogEntry]:
    """Messages rejected by reason (a mapping reason -> count) as warnings at ``t``. Pure."""
    return [(t, "warning", "rejected", f"{n} message(s) rejected: {reason}")
            for reason, n in sorted(dict(rejections).items()) if n]


def run_log(rec) -> list[LogEntry]:
    """The run's own log entries: its start, the diagnostics counted over it, its end. Pure."""
    t0, t1 = float(rec.t[0]), float(rec.t[-1])
    sc = rec.scenario
    out: list[LogEntry] = [(t0, "info", "run", f"{sc.name} with {rec.estimator}: "
                                               f"{len(rec.ids)} robots")]
    for key, n in sorted(rec.diagnostics.items()):
        if isinstance(n, (int, float)) and not isinstance(n, bool) and n:
            out.append((t1, "warning", "diagnostics", f"{key}: {n:g} over the run"))
    out.append((t1, "info", "run", f"end at {t1:g} s: cost {float(rec.cost[-1]):.4g} "
                                   f"(start {float(rec.cost[0]):.4g})"))
    return out


def metrics_fields(t: float, cost: float, ids, k_hat, k_err, weights, deltas, position_error,
                   areas) -> dict:
    """The ``/metrics`` JSON message (plain floats; NaN becomes None). ``k_err`` (K_hat - K per
    robot) may be None when the true gains are unknown. Pure."""
    def num(x) -> float | None:
        if x is None:
            return None
        v = float(x)
        return v if math.isfinite(v) else None

    return {"t": num(t), "cost": num(cost), "agents": [
        {"id": int(ids[i]), "k_hat_x": num(k_hat[i][0]),
         "k_hat_y": num(k_hat[i][1]), "k_err_x": None if k_err is None else num(k_err[i][0]),
         "k_err_y": None if k_err is None else num(k_err[i][1]), "weight": num(weights[i]),
         "delta": num(deltas[i]), "position_error": num(position_error[i]),
         "area": num(areas[i])} for i in range(len(ids))]}


def metrics_message(rec, k: int) -> dict:
    """The ``/metrics`` JSON message of step ``k`` of a Recording. Pure."""
    return metrics_fields(rec.t[k], rec.cost[k], rec.ids, rec.k_hat[k],
                          rec.k_hat[k] - rec.true_gain, rec.weights[k], rec.deltas[k],
                          rec.position_error[k], rec.areas[k])


def write_mcap(rec, path: str | Path, log_entries: list[LogEntry] | None = None
               ) -> dict[str, int]:
    """Write the Recording to ``path`` (overwritten) as MCAP; returns messages per topic.
    ``log_entries``: lines for ``/log`` beside the run's own (``run_log``), such as
    ``fault_log`` and ``rejection_log``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    scene = SceneBuilder.of_recording(rec)
    ctx = foxglove.Context()
    counts = dict.fromkeys((*SCENE_TOPICS, TF_TOPIC, LOG_TOPIC), 0)
    with foxglove.open_mcap(path, allow_overwrite=True, context=ctx):
        ch: dict = {name: SceneUpdateChannel(name, context=ctx) for name in SCENE_TOPICS[:-1]}
        ch["/metrics"] = foxglove.Channel("/metrics", schema=METRICS_SCHEMA, context=ctx)
        ch[TF_TOPIC] = FrameTransformsChannel(TF_TOPIC, context=ctx)
        ch[LOG_TOPIC] = LogChannel(LOG_TOPIC, context=ctx)

        def log(topic: str, msg, t: float) -> None:
            ch[topic].log(msg, log_time=_ns(t))
            counts[topic] += 1

        for entry in sorted([*run_log(rec), *(log_entries or [])], key=lambda e: e[0]):
            log(LOG_TOPIC, log_message(entry), entry[0])

        log("/workspace", scene.workspace(), 0.0)
        for k in range(len(rec.t)):
            t = float(rec.t[k])
            log("/robots", scene.robots(t, rec.poses[k]), t)
            log("/uncertainty", scene.uncertainty(t, rec.points[k]), t)
            log("/centroids", scene.centroids(t, rec.points[k], rec.targets[k]), t)
            if k in rec.frames:
                log("/cells", scene.cells(t, rec.frames[k]), t)
            log("/metrics", metrics_message(rec, k), t)
            log(TF_TOPIC, frame_transforms(t, rec.ids, rec.poses[k]), t)
    return counts
