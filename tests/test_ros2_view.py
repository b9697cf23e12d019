"""``swarm view --ros2`` (``simworld.outputs.ros2_view``): RViz markers and a PoseStamped per robot.

The marker builder is checked on a frame of turtlebot-2's two robots; the whole view runs as a
process against a Zenoh test publisher (gossip and poses), with a real rclpy subscriber node
reading ``<prefix>/markers`` and ``<prefix>/r<id>/pose``. DDS stays on this machine, in a domain
of its own. Skipped where rclpy is absent.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from procs import stop

from simworld.outputs.ros2_view import NAMESPACES, ros2_view_available, topic_prefix

OK, WHY = ros2_view_available()
pytestmark = pytest.mark.skipif(not OK, reason=WHY)
DOMAIN = 1 + (os.getpid() + 61) % 100
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"


def _frame(present=(True, True)):
    from simworld.outputs.live import Frame
    from swarm.geometry import gpvd_cells
    from swarm.mission.build import workspace_of
    from swarm.mission.scenario import load_scenario

    sc = load_scenario("turtlebot-2")
    ws = workspace_of(sc)
    n = 2
    pts = np.array([[0.6, 0.6], [1.4, 1.4]])
    present = np.array(present)
    f = Frame(t=0.0, present=present, points=pts, targets=pts + [[0.05, 0.0], [0.0, -0.05]],
              radii=np.array([0.1, 0.2]), weights=np.array([0.01, -0.02]), deltas=np.zeros(n),
              k_hat=np.zeros((n, 2)), areas=np.zeros(n), costs=np.zeros(n),
              poses=np.array([[0.5, 0.6, 0.3], [1.3, 1.4, -1.0]]),
              has_pose=np.array([True, False]), cells=[None] * n)
    idx = np.flatnonzero(present)
    for j, c in [] if not len(idx) else zip(idx, gpvd_cells(pts[idx], f.radii[idx], f.weights[idx], ws)):
        f.cells[j] = c
    return sc, ws, f


def test_markers_of_a_frame():
    from builtin_interfaces.msg import Time
    from visualization_msgs.msg import Marker

    from simworld.outputs.ros2_view import LIST_NAMESPACES, ROBOT_NAMESPACES, MarkerBuilder

    sc, ws, f = _frame()
    b = MarkerBuilder(sc.ids(), ws.vertices, frame="world")
    arr = b.markers(f, Time(sec=5), f.boundaries(1e-3))
    by = {(m.ns, m.id): m for m in arr.markers}
    assert {ns for ns, _ in by} == set(NAMESPACES)
    assert all(m.header.frame_id == "world" and m.header.stamp.sec == 5 for m in arr.markers)
    ids = [int(i) for i in sc.ids()]
    cell = by[("cells", ids[0])]
    assert cell.type == Marker.LINE_STRIP and len(cell.points) >= 4
    assert (cell.points[0].x, cell.points[0].y) == (cell.points[-1].x, cell.points[-1].y)
    assert cell.color == b.colours[0]
    disk = by[("uncertainty", ids[1])]
    assert disk.type == Marker.CYLINDER and disk.scale.x == pytest.approx(0.4)
    assert (disk.pose.position.x, disk.pose.position.y) == (1.4, 1.4)
    # the lists: one marker for the fleet, a point (and its colour) per robot in id order
    pts = by[("points", 0)]
    assert pts.type == Marker.SPHERE_LIST and [(p.x, p.y) for p in pts.points] == [
        (0.6, 0.6), (1.4, 1.4)] and list(pts.colors) == b.colours
    cen = by[("centroids", 0)]
    assert cen.type == Marker.SPHERE_LIST and cen.points[0].x == pytest.approx(0.65)
    seg = by[("to_centroid", 0)]
    assert seg.type == Marker.LINE_LIST and len(seg.points) == 4 == len(seg.colors)
    assert [(p.x, p.y) for p in seg.points[2:]] == [(1.4, 1.4), (1.4, pytest.approx(1.35))]
    assert seg.colors[2] == seg.colors[3] == b.colours[1]
    assert by[("weights", ids[1])].text == f"{ids[1]} w=-0.020"
    ws_line = by[("workspace", 0)]
    assert len(ws_line.points) == len(ws.vertices) + 1
    # the points of one frame's markers are distinct objects (the builder reuses a pool)
    every = [p for m in arr.markers for p in m.points]
    assert len({id(p) for p in every}) == len(every)
    # a robot that is not present: a DELETE in each of its own namespaces, and not in the lists
    _, _, f = _frame(present=(True, False))
    arr = b.markers(f, Time(sec=6), f.boundaries(1e-3))
    gone = [m for m in arr.markers if m.id == ids[1]]
    assert {m.ns for m in gone} == set(ROBOT_NAMESPACES) and all(
        m.action == Marker.DELETE for m in gone)
    by = {(m.ns, m.id): m for m in arr.markers}
    assert all(len(by[(ns, 0)].points) == (2 if ns == "to_centroid" else 1)
               for ns in LIST_NAMESPACES)
    # nobody present: the lists are deleted, not sent empty
    _, _, f = _frame(present=(False, False))
    arr = b.markers(f, Time(sec=7), f.boundaries(1e-3))
    lists = [m for m in arr.markers if m.ns in LIST_NAMESPACES]
    assert len(lists) == 3 and all(m.action == Marker.DELETE for m in lists)
    p = b.pose(f, 0, Time(sec=6))
    assert p.header.frame_id == "world" and (p.pose.position.x, p.pose.position.y) == (0.5, 0.6)
    assert 2 * math.atan2(p.pose.orientation.z, p.pose.orientation.w) == pytest.approx(0.3)
    assert topic_prefix("swarm") == "/swarm" and topic_prefix("/a/b/") == "/a/b"


class _Listener:
    """An rclpy node (in its own context and thread) keeping what arrives on the view's
    topics."""

    def __init__(self, prefix: str, ids) -> None:
        import rclpy
        import rclpy.context
        import rclpy.node
        from geometry_msgs.msg import PoseStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        from visualization_msgs.msg import MarkerArray

        self.ctx = rclpy.context.Context()
        rclpy.init(context=self.ctx, domain_id=DOMAIN,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.node.Node("listener", context=self.ctx, start_parameter_services=False)
        self.lock = threading.Lock()
        self.markers: list = []
        self.poses: dict[int, list] = {i: [] for i in ids}
        self.node.create_subscription(MarkerArray, f"{prefix}/markers", self._keep_markers, 10)
        for i in ids:
            self.node.create_subscription(PoseStamped, f"{prefix}/r{i}/pose",
                                          lambda m, i=i: self._keep_pose(i, m), 10)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.stop = threading.Event()
        self.t = threading.Thread(target=self._spin, daemon=True)
        self.t.start()

    def _keep_markers(self, m):
        with self.lock:
            self.markers.append((time.monotonic(), m))

    def _keep_pose(self, i, m):
        with self.lock:
            self.poses[i].append(m)

    def _spin(self):
        while not self.stop.is_set():
            self.ex.spin_once(timeout_sec=0.05)

    def close(self):
        self.stop.set()
        self.t.join(2)
        self.ex.shutdown(timeout_sec=1)
        self.node.destroy_node()
        self.ctx.try_shutdown()


def test_swarm_view_ros2_publishes_markers_and_poses(tmp_path):
    """``swarm view --ros2`` against two gossiping robots: the MarkerArray arrives at the view's
    rate with both robots' cells, disks and weights in the chosen frame, and robot 1's
    PoseStamped is its drive pose; when robot 2 falls silent its markers are deleted."""
    from swarm import keys, wire
    from swarm.mission.scenario import load_scenario
    from swarm.transport import Bus, ZenohSettings, endpoints, free_ports

    ids = [int(i) for i in load_scenario("turtlebot-2").ids()]
    fleet, prefix = f"rv{os.getpid()}", f"/rv{os.getpid()}"
    (pub_port,) = free_ports(1)
    bus = Bus.open(ZenohSettings(listen=tuple(endpoints([pub_port])), lease_ms=1000))
    listener = _Listener(prefix, ids)
    log = open(tmp_path / "view.log", "w")
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN))
    view = subprocess.Popen([sys.executable, "-m", "swarm.cli", "view", "--fleet", fleet,
                             "--scenario", "turtlebot-2", "--connect", endpoints([pub_port])[0],
                             "--no-server", "--hz", "10", "--ros2", "--ros2-frame", "world",
                             "--ros2-prefix", prefix], stdout=log, stderr=subprocess.STDOUT,
                            env=env)
    log.close()
    try:
        pubs = {(r, t): bus.publisher(keys.topic(fleet, r, t)) for r in ids
                for t in ("state", "pose")}
        epoch, seq = time.time_ns(), 0
        points = {ids[0]: (0.6, 0.6), ids[1]: (1.4, 1.4)}

        def send(robots) -> None:
            nonlocal seq
            seq += 1
            for r in robots:
                h = wire.Header(r, epoch, seq, time.time())
                x, y = points[r]
                other = ids[1] if r == ids[0] else ids[0]
                pubs[(r, "state")].put(wire.encode(wire.State(
                    h, (x, y), 0.1, 0.2, 0.0, (other,), (x + 0.05, y), (0.9, 0.9), 1.5, 1.5,
                    0.1)))
                if r == ids[0]:
                    pubs[(r, "pose")].put(wire.encode(wire.Pose(h, x - 0.1, y, 0.5, 0.0, 0.0,
                                                                0.1, seq * 0.05)))

        def both_cells():
            with listener.lock:
                if not listener.markers:
                    return False
                m = listener.markers[-1][1]
            return {k.id for k in m.markers if k.ns == "cells" and k.action == 0} == set(ids)

        end = time.monotonic() + 60
        while not both_cells() and time.monotonic() < end:
            send(ids)
            time.sleep(0.05)
        assert both_cells(), (tmp_path / "view.log").read_text()
        with listener.lock:
            n0 = len(listener.markers)
        t0 = time.monotonic()
        while time.monotonic() < t0 + 2.0:
            send(ids)
            time.sleep(0.05)
        with listener.lock:
            rate = (len(listener.markers) - n0) / (time.monotonic() - t0)
            last = listener.markers[-1][1]
            poses = list(listener.poses[ids[0]])
            silent = list(listener.poses[ids[1]])
        assert rate > 6.0, rate  # --hz 10 on a shared machine
        assert all(m.header.frame_id == "world" for m in last.markers)
        disks = {m.id: m for m in last.markers if m.ns == "uncertainty"}
        assert disks[ids[1]].scale.x == pytest.approx(0.2)  # the gossiped radius 0.1
        assert {m.ns for m in last.markers} == set(NAMESPACES)
        assert poses and poses[-1].header.frame_id == "world"
        assert poses[-1].pose.position.x == pytest.approx(0.5) and not silent
        end = time.monotonic() + 3.0  # robot 2 falls silent: stale after 1 s, deleted
        while time.monotonic() < end:
            send(ids[:1])
            time.sleep(0.05)
        with listener.lock:
            last = listener.markers[-1][1]
        assert all(m.action == 2 for m in last.markers if m.id == ids[1] and m.ns != "workspace")
        assert view.poll() is None, (tmp_path / "view.log").read_text()
    finally:
        stop(view)
        listener.close()
        bus.close()
    assert view.returncode == 0, (tmp_path / "view.log").read_text()


def test_the_safety_figures_are_a_text_marker_once_known():
    from builtin_interfaces.msg import Time
    from visualization_msgs.msg import Marker

    from simworld.outputs.ros2_view import SAFETY_NAMESPACE, MarkerBuilder

    sc, ws, f = _frame()
    b = MarkerBuilder(sc.ids(), ws.vertices)
    f.safety = {"agents_reporting": 0}  # nothing known yet: no text
    assert SAFETY_NAMESPACE not in {m.ns for m in b.markers(f, Time(sec=1), [None, None]).markers}
    f.safety = {"min_true_distance_m": 0.25, "contacts": 2, "filtered_steps": 9,
                "braked_steps": 1, "agents_reporting": 2}
    text = [m for m in b.markers(f, Time(sec=2), [None, None]).markers
            if m.ns == SAFETY_NAMESPACE]
    assert len(text) == 1 and text[0].type == Marker.TEXT_VIEW_FACING
    assert text[0].text == "min dist 0.250 m, contacts 2, filtered 9, braked 1"
    assert text[0].pose.position.y > ws.vertices[:, 1].max()
