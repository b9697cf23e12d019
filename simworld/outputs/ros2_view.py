"""The live view in ROS 2 tools (``swarm view --ros2``): markers for RViz, a pose per robot.

``RosViewSink`` is a sink of the live view (``simworld.outputs.live``, like its Foxglove and PNG
sinks). For every frame it publishes, in the frame ``frame`` (default ``map``; the workspace
frame, m):

- ``<prefix>/markers`` (visualization_msgs/MarkerArray; prefix default ``/swarm``), each kind
  its own namespace (RViz can toggle them). The kinds that are one point or segment per robot
  are one marker each for the whole fleet (id 0, a colour per point): ``points`` (SPHERE_LIST,
  the generator points P_i), ``centroids`` (SPHERE_LIST, C_i) and ``to_centroid`` (LINE_LIST,
  P_i -> C_i). The others are a marker per robot (id = the robot id): ``cells`` (LINE_STRIP, the
  robot's GPVD cell, eq. 1), ``uncertainty`` (CYLINDER of diameter 2 r_i, a flat translucent disk
  around P_i) and ``weights`` (TEXT_VIEW_FACING: the id and w_i, m^2); and ``workspace``
  (LINE_STRIP, the boundary of S); in a room, ``obstacles`` (LINE_LIST, every edge of the
  obstacles' union, as ``Workspace.obstacle_rings``); once the view has the world's or the agents'
  safety figures, ``safety`` (TEXT_VIEW_FACING above the workspace's top-left corner: min true
  distance, contacts, filtered and braked steps, in a room the obstacle clearance). A frame of
  15 robots is then 49 markers rather than 91: what a publish costs is the conversion of every
  field of every marker and point, and lists carry no per-marker header, pose and scale. A robot
  that is not present is left out of the lists and gets a DELETE of its own markers, an empty
  cell a DELETE of its cell, and a list with nothing in it a DELETE. Colours are the figures'
  (``simworld.outputs.report.plotting.agent_colour``).
- ``<prefix>/r<id>/pose`` (geometry_msgs/PoseStamped): the robot's base pose as the drive layer
  measured it (``swarm/F/N/pose``), for each robot with one.

The node (``swarm_view``) runs in its own rclpy context without signal handlers and needs no
executor: it only publishes. rclpy is imported when the sink is built, so this module imports
without it. ``bench/ros2.py`` measures the CPU cost of a 15-robot fleet at 10 Hz.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

#: The marker namespaces, in the order they are published.
NAMESPACES = ("workspace", "cells", "points", "centroids", "to_centroid", "uncertainty",
              "weights")
#: The namespace of the obstacles' edges, published after ``workspace`` in a room only.
OBSTACLE_NAMESPACE = "obstacles"
#: The namespace of the safety figures' text (``Frame.safety_line``), published once the view has
#: the world's or the agents' figures.
SAFETY_NAMESPACE = "safety"
#: The namespaces drawn as one marker for the whole fleet (id 0, a colour per point).
LIST_NAMESPACES = ("points", "centroids", "to_centroid")
#: The namespaces with a marker per robot (id = the robot id).
ROBOT_NAMESPACES = ("cells", "uncertainty", "weights")


def ros2_view_available() -> tuple[bool, str]:
    """(True, "") when rclpy and the message packages of the view import, else (False, why)."""
    try:
        import rclpy  # noqa: F401
        from geometry_msgs.msg import PoseStamped  # noqa: F401
        from visualization_msgs.msg import MarkerArray  # noqa: F401
    except Exception as exc:  # noqa: BLE001 - ImportError, or a missing shared library
        return False, (f"rclpy is not usable here ({type(exc).__name__}: {exc}); install the "
                       "extra: pip install -e '.[ros2]'")
    return True, ""


def _rgba(i: int, n: int, alpha: float) -> tuple[float, float, float, float]:
    from matplotlib.colors import to_rgba

    from simworld.outputs.report.plotting import agent_colour

    r, g, b, _ = to_rgba(agent_colour(i, n))
    return (r, g, b, alpha)


class MarkerBuilder:
    """The MarkerArray and the PoseStamped messages of a live-view frame (module docstring)."""

    def __init__(self, ids, workspace_vertices, frame: str = "map", obstacle_rings=()) -> None:
        from geometry_msgs.msg import Point, PoseStamped
        from std_msgs.msg import ColorRGBA
        from visualization_msgs.msg import Marker, MarkerArray

        self.Marker, self.MarkerArray, self.Point = Marker, MarkerArray, Point
        self.PoseStamped = PoseStamped
        self.ids = [int(i) for i in ids]
        self.n = len(self.ids)
        self.frame = frame
        self.vertices = np.asarray(workspace_vertices, dtype=float)

        def colour(rgba):
            return ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])

        self.colours = [colour(_rgba(i, self.n, 1.0)) for i in range(self.n)]
        self.faint = [colour(_rgba(i, self.n, 0.25)) for i in range(self.n)]
        self.black = ColorRGBA(r=0.1, g=0.1, b=0.1, a=1.0)

        M = Marker
        # The messages are built once and updated in place every frame (a Marker's
        # constructor builds some twenty sub-messages): the workspace, one list marker per
        # kind drawn alike for every robot, and per robot its own markers and their DELETEs.
        self._workspace = self._marker("workspace", 0, M.LINE_STRIP, self.black)
        self._workspace.scale.x = 0.03
        self._workspace.points = self._points(np.vstack([self.vertices, self.vertices[:1]]))
        self._obstacles = None
        if len(obstacle_rings):  # closed rings (k, 2): every edge a segment of the list
            self._obstacles = self._marker(OBSTACLE_NAMESPACE, 0, M.LINE_LIST, self.black)
            self._obstacles.scale.x = 0.02
            self._obstacles.points = self._points(np.concatenate(
                [np.repeat(np.asarray(r, dtype=float), 2, axis=0)[1:-1] for r in obstacle_rings]))
        self._lists = {"points": self._marker("points", 0, M.SPHERE_LIST),
                       "centroids": self._marker("centroids", 0, M.SPHERE_LIST),
                       "to_centroid": self._marker("to_centroid", 0, M.LINE_LIST)}
        for ns, d in (("points", 0.08), ("centroids", 0.06)):
            self._lists[ns].scale.x = self._lists[ns].scale.y = self._lists[ns].scale.z = d
        self._lists["to_centroid"].scale.x = 0.01
        for m in self._lists.values():
            m.color = self.black  # RViz uses the per-point colours when they are given
        self._safety = self._marker(SAFETY_NAMESPACE, 0, M.TEXT_VIEW_FACING, self.black)
        self._safety.pose.position.x = float(self.vertices[:, 0].min())
        self._safety.pose.position.y = float(self.vertices[:, 1].max()) + 0.3
        self._safety.scale.z = 0.2
        self._list_gone = {ns: self._marker(ns, 0, M.SPHERE, action=M.DELETE)
                           for ns in LIST_NAMESPACES}
        self._live = []
        self._gone = []
        for i, rid in enumerate(self.ids):
            m = {"cells": self._marker("cells", rid, M.LINE_STRIP, self.colours[i]),
                 "uncertainty": self._marker("uncertainty", rid, M.CYLINDER, self.faint[i]),
                 "weights": self._marker("weights", rid, M.TEXT_VIEW_FACING, self.colours[i])}
            m["cells"].scale.x = 0.02
            m["uncertainty"].scale.z = 0.005
            m["weights"].pose.position.z = 0.25
            m["weights"].scale.z = 0.15
            self._live.append(m)
            self._gone.append({ns: self._marker(ns, rid, M.SPHERE, action=M.DELETE)
                               for ns in ROBOT_NAMESPACES})

        self._pool: list = []  # the Points of the lists, reused frame to frame
        self._taken = 0
        self._poses = [PoseStamped() for _ in self.ids]
        for p in self._poses:
            p.header.frame_id = self.frame

    def _marker(self, ns: str, mid: int, mtype: int, colour=None, action=None):
        m = self.Marker()
        m.header.frame_id = self.frame
        m.ns, m.id, m.type = ns, mid, mtype
        m.action = self.Marker.ADD if action is None else action
        m.pose.orientation.w = 1.0
        if colour is not None:
            m.color = colour
        return m

    def _points(self, xy) -> list:
        P = self.Point
        return [P(x=x, y=y, z=0.0) for x, y in np.asarray(xy, dtype=float).tolist()]

    def _take(self, rows: list) -> list:
        """Points for ``rows`` ((x, y) pairs) from the builder's pool, which grows as needed (a
        Point's constructor costs several times its two setters); the pool's Points are handed
        out in order across the lists of one frame."""
        P, pool, k = self.Point, self._pool, self._taken
        while len(pool) < k + len(rows):
            pool.append(P())
        out = pool[k:k + len(rows)]
        for p, (x, y) in zip(out, rows):
            p.x = x
            p.y = y
        self._taken = k + len(rows)
        return out

    def markers(self, f, stamp, boundaries) -> Any:
        """The MarkerArray of frame ``f`` (a ``simworld.outputs.live.Frame``) with the cells'
        ``boundaries`` (per robot an (m, 2) array or None), stamped ``stamp``
        (builtin_interfaces/Time). The messages are the builder's own, updated in place:
        publish (or copy) them before the next call."""
        self._taken = 0
        rows: dict[str, list] = {ns: [] for ns in LIST_NAMESPACES}
        colours: dict[str, list] = {ns: [] for ns in LIST_NAMESPACES}
        out = [self._workspace] if self._obstacles is None else [self._workspace, self._obstacles]
        own: list = []
        for i in range(self.n):
            if not f.present[i]:
                own.extend(self._gone[i].values())
                continue
            c = self.colours[i]
            px, py = (float(v) for v in f.points[i])
            cx, cy = (float(v) for v in f.targets[i])
            if not (math.isfinite(cx) and math.isfinite(cy)):
                cx, cy = px, py
            rows["points"].append((px, py))
            rows["centroids"].append((cx, cy))
            rows["to_centroid"].extend(((px, py), (cx, cy)))
            for ns, k in (("points", 1), ("centroids", 1), ("to_centroid", 2)):
                colours[ns].extend([c] * k)
            m = self._live[i]
            b = boundaries[i]
            if b is None or len(b) < 3:
                own.append(self._gone[i]["cells"])
            else:
                ring = np.asarray(b, dtype=float).tolist()
                ring.append(ring[0])
                m["cells"].points = self._take(ring)
                own.append(m["cells"])
            disk = m["uncertainty"]
            disk.pose.position.x, disk.pose.position.y = px, py
            disk.scale.x = disk.scale.y = 2.0 * max(float(f.radii[i]), 1e-3)
            txt = m["weights"]
            txt.pose.position.x, txt.pose.position.y = px, py
            txt.text = f"{self.ids[i]} w={float(f.weights[i]):.3f}"
            own.extend((disk, txt))
        for ns in LIST_NAMESPACES:
            if rows[ns]:
                m = self._lists[ns]
                m.points = self._take(rows[ns])
                m.colors = colours[ns]
                out.append(m)
            else:
                out.append(self._list_gone[ns])
        out.extend(own)
        safety = getattr(f, "safety", {})
        if "contacts" in safety or "filtered_steps" in safety:
            self._safety.text = f.safety_line()
            out.append(self._safety)
        for mk in out:
            mk.header.stamp = stamp
        return self.MarkerArray(markers=out)

    def pose(self, f, i: int, stamp) -> Any:
        """The PoseStamped of robot ``i`` (its index) in frame ``f``: the drive layer's pose (the
        builder's own message, updated in place)."""
        x, y, th = (float(v) for v in f.poses[i])
        p = self._poses[i]
        p.header.stamp = stamp
        p.pose.position.x, p.pose.position.y = x, y
        p.pose.orientation.z, p.pose.orientation.w = math.sin(th / 2), math.cos(th / 2)
        return p


#: The shipped RViz config (paper-15's robots, the default frame and prefix) and Foxglove layout.
LAYOUTS = __import__("pathlib").Path(__file__).with_name("layouts")
RVIZ_CONFIG = LAYOUTS / "swarm.rviz"


def rviz_config(ids, frame: str = "map", prefix: str = "swarm",
                centre: tuple[float, float] = (5.0, 5.0), scale: float = 60.0) -> str:
    """An RViz 2 config (YAML) for the view: a grid, the MarkerArray, a Pose display per robot
    (their topics ``<prefix>/r<id>/pose``), fixed frame ``frame``, a top-down orthographic view
    centred on ``centre`` (m) at ``scale`` pixels per metre. ``swarm view --write-rviz`` writes
    it for a scenario; ``RVIZ_CONFIG`` is paper-15's."""
    p = topic_prefix(prefix)
    qos = ("        Depth: 1\n        Durability Policy: Volatile\n"
           "        History Policy: Keep Last\n        Reliability Policy: Reliable\n")
    poses = "".join(
        f"    - Class: rviz_default_plugins/Pose\n      Enabled: true\n"
        f"      Name: robot {int(i)}\n      Shape: Arrow\n      Color: 25; 25; 25\n"
        f"      Alpha: 1\n      Shaft Length: 0.25\n      Shaft Radius: 0.02\n"
        f"      Head Length: 0.08\n      Head Radius: 0.05\n      Topic:\n"
        f"{qos}        Value: {p}/r{int(i)}/pose\n      Value: true\n" for i in ids)
    return (
        "# RViz 2 config for `swarm view --ros2` (simworld.outputs.ros2_view.rviz_config)\n"
        "Panels:\n  - Class: rviz_common/Displays\n    Name: Displays\n"
        "  - Class: rviz_common/Views\n    Name: Views\n"
        "Visualization Manager:\n  Class: \"\"\n  Displays:\n"
        "    - Class: rviz_default_plugins/Grid\n      Enabled: true\n      Name: Grid\n"
        "      Cell Size: 1\n      Plane: XY\n      Plane Cell Count: 20\n"
        "      Reference Frame: <Fixed Frame>\n      Value: true\n"
        "    - Class: rviz_default_plugins/MarkerArray\n      Enabled: true\n"
        "      Name: swarm\n      Namespaces:\n"
        + "".join(f"        {ns}: true\n" for ns in NAMESPACES)
        + f"      Topic:\n{qos}        Value: {p}/markers\n      Value: true\n"
        + poses
        + "  Enabled: true\n  Global Options:\n    Background Color: 255; 255; 255\n"
        f"    Fixed Frame: {frame}\n    Frame Rate: 30\n  Name: root\n"
        "  Tools:\n    - Class: rviz_default_plugins/Interact\n"
        "    - Class: rviz_default_plugins/MoveCamera\n    - Class: rviz_default_plugins/Measure\n"
        "  Value: true\n  Views:\n    Current:\n"
        "      Class: rviz_default_plugins/TopDownOrtho\n      Name: Current View\n"
        "      Near Clip Distance: 0.01\n      Angle: 0\n"
        f"      Scale: {scale:g}\n      X: {centre[0]:g}\n      Y: {centre[1]:g}\n"
        "      Target Frame: <Fixed Frame>\n      Value: TopDownOrtho (rviz_default_plugins)\n"
        "    Saved: ~\n"
        "Window Geometry:\n  Height: 900\n  Width: 1400\n  Displays:\n    collapsed: false\n")


def topic_prefix(prefix: str) -> str:
    """``prefix`` as an absolute ROS name without a trailing slash (``swarm`` -> ``/swarm``)."""
    p = "/" + prefix.strip("/")
    return "" if p == "/" else p


class RosViewSink:
    """Publishes each frame of the live view to ROS 2 (module docstring); ``close()`` ends it."""

    def __init__(self, ids, workspace_vertices, frame: str = "map", prefix: str = "swarm",
                 domain_id: int | None = None, node_name: str = "swarm_view",
                 obstacle_rings=()) -> None:
        import rclpy
        import rclpy.context
        import rclpy.node
        from geometry_msgs.msg import PoseStamped
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from visualization_msgs.msg import MarkerArray

        self.builder = MarkerBuilder(ids, workspace_vertices, frame, obstacle_rings)
        self.prefix = topic_prefix(prefix)
        self.ctx = rclpy.context.Context()
        rclpy.init(context=self.ctx, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.node.Node(node_name, context=self.ctx, start_parameter_services=False)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        self.markers_pub = self.node.create_publisher(MarkerArray, f"{self.prefix}/markers", qos)
        self.pose_pubs = [self.node.create_publisher(PoseStamped, f"{self.prefix}/r{rid}/pose",
                                                     qos) for rid in self.builder.ids]
        self.counts = {"markers": 0, "poses": 0}

    @classmethod
    def for_scenario(cls, sc, **kwargs) -> RosViewSink:
        """The sink of a scenario's fleet (its ids and workspace)."""
        from swarm.mission.build import workspace_of

        ws = workspace_of(sc)
        return cls(sc.ids(), ws.vertices, obstacle_rings=ws.obstacle_rings, **kwargs)

    def publish(self, f) -> None:
        """One live-view frame: the markers, then each robot's pose."""
        from simworld.lockstep import FRAME_TOL

        stamp = self.node.get_clock().now().to_msg()
        self.markers_pub.publish(self.builder.markers(f, stamp, f.boundaries(FRAME_TOL)))
        self.counts["markers"] += 1
        for i in np.flatnonzero(f.has_pose):
            self.pose_pubs[i].publish(self.builder.pose(f, int(i), stamp))
            self.counts["poses"] += 1

    def close(self) -> None:
        self.node.destroy_node()
        self.ctx.try_shutdown()
