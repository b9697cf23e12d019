"""Rooms in the recordings and views (issue 16, item 6): the obstacles drawn in the figures, the
MCAP scene and the RViz markers, and the cells an observer draws (``swarm.rooms.room_partition``)
as the agents compute them."""

import numpy as np
import pytest
import shapely

from swarm.mission.build import workspace_of
from swarm.mission.scenario import load_scenario

OFFICE = load_scenario("office-15")
WS = workspace_of(OFFICE)
TWO = load_scenario("two-room-10")
WS2 = workspace_of(TWO)


def test_obstacle_rings_are_the_union_of_the_obstacles():
    rings = WS.obstacle_rings
    assert len(rings) == 6 and all(np.array_equal(r[0], r[-1]) for r in rings)
    area = sum(shapely.Polygon(r).area for r in rings)
    assert area == pytest.approx(shapely.union_all(WS.obstacles).area)
    assert workspace_of(load_scenario("paper-15")).obstacle_rings == ()


def test_the_figures_fill_the_obstacles():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from swarm.viz.cells import draw_obstacles

    fig, ax = plt.subplots()
    draw_obstacles(ax, WS)
    polys = [p for patch in ax.patches for p in patch.get_path().to_polygons()]
    assert sum(shapely.Polygon(p).area for p in polys) == pytest.approx(
        shapely.union_all(WS.obstacles).area)
    before = len(ax.patches)
    draw_obstacles(ax, workspace_of(load_scenario("paper-15")))
    assert len(ax.patches) == before
    plt.close(fig)


def test_the_mcap_scene_has_the_obstacles_as_lines_and_triangles():
    from simworld.outputs.mcap import SceneBuilder, _obstacle_entity, obstacle_triangles

    lines, triangles = _obstacle_entity(WS.obstacles)
    assert len(lines) == len(WS.obstacle_rings) and len(triangles) == 1
    corners = obstacle_triangles(WS.obstacles)
    assert corners.shape[1:] == (3, 2) and len(corners) >= 2 * len(WS.obstacle_rings)
    assert obstacle_triangles(()).shape == (0, 3, 2)
    covered = shapely.union_all([shapely.Polygon(c) for c in corners])
    union = shapely.union_all(WS.obstacles)
    assert covered.symmetric_difference(union).area < 1e-9 * union.area
    scene = SceneBuilder(OFFICE.ids(), OFFICE.radii(), 0.11, WS.vertices, WS.obstacles)
    with_obstacles = bytes(scene.workspace().encode())
    plain = SceneBuilder(OFFICE.ids(), OFFICE.radii(), 0.11, WS.vertices)
    without = bytes(plain.workspace().encode())
    assert b"obstacles" in with_obstacles and b"obstacles" not in without
    # the triangles' corners (3 per triangle, 3 doubles each) are in the message
    assert len(with_obstacles) - len(without) > 3 * 24 * len(corners)


def test_the_rviz_markers_have_the_obstacle_edges():
    from simworld.outputs.ros2_view import OBSTACLE_NAMESPACE, ros2_view_available

    ok, why = ros2_view_available()
    if not ok:
        pytest.skip(why)
    from simworld.outputs.live import Frame
    from simworld.outputs.ros2_view import MarkerBuilder

    n = len(OFFICE.ids())
    f = Frame(t=0.0, present=np.zeros(n, bool), points=np.zeros((n, 2)),
              targets=np.zeros((n, 2)), radii=OFFICE.radii(), weights=np.zeros(n),
              deltas=np.zeros(n), k_hat=np.zeros((n, 2)), areas=np.zeros(n), costs=np.zeros(n),
              poses=np.zeros((n, 3)), has_pose=np.zeros(n, bool), cells=[None] * n)
    b = MarkerBuilder(OFFICE.ids(), WS.vertices, "map", WS.obstacle_rings)
    from builtin_interfaces.msg import Time
    from visualization_msgs.msg import Marker

    (m,) = [m for m in b.markers(f, Time(sec=1), f.boundaries(1e-3)).markers
            if m.ns == OBSTACLE_NAMESPACE]
    assert m.type == Marker.LINE_LIST
    seg = np.array([(p.x, p.y) for p in m.points]).reshape(-1, 2, 2)
    edges = sum(len(r) - 1 for r in WS.obstacle_rings)
    assert len(seg) == edges
    length = sum(shapely.Polygon(r).length for r in WS.obstacle_rings)
    assert np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1).sum() == pytest.approx(length)


def test_an_observers_room_cells_go_round_the_wall():
    """The world's recorder and the live view draw a room's geodesic cells: ten robots in the
    left room of two-room-10 tile the free space, and the cells that reach the right room do so
    through the door (a connected cell, not one split by the wall)."""
    from swarm.control import offset_point
    from swarm.rooms import room_partition

    p = offset_point(TWO.poses(), TWO.params.l)
    cells = room_partition(WS2, p, TWO.radii(), np.zeros(len(p)))
    free = WS2.free_polygon.area
    total = sum(c.area for c in cells)
    assert 0.7 * free < total <= free * (1 + 1e-9)  # the rest: the neutral region of eq. 1
    union = shapely.union_all([c.outline() for c in cells])
    # disjoint (the outlines hold the undecided boundary leaves whole: within 1 %)
    assert union.area == pytest.approx(total, rel=0.01)
    # in F but for the leaves (8 cm squares) that straddle a wall
    assert union.difference(WS2.free_polygon).area < 0.01 * free
    right = [c for c in cells if c.outline().intersection(shapely.box(5.05, 0, 10, 5)).area > 0]
    assert right
    for c in right:
        assert c.outline().intersects(shapely.box(4.95, 0.5, 5.05, 1.5))  # through the door
    clipped = room_partition(WS2, p, TWO.radii(), np.zeros(len(p)), kind="clipped")
    assert all(c.kind == "clipped" for c in clipped)
    assert sum(c.area for c in clipped) <= free * (1 + 1e-9)
    with pytest.raises(ValueError, match="kind"):
        room_partition(WS2, p, TWO.radii(), np.zeros(len(p)), kind="voronoi")


def test_the_live_view_draws_a_rooms_cells_from_the_gossip():
    """The live view (``swarm view``) in two-room-10: every robot's state received over the
    inbox, a geodesic target below S among them, gives a frame of room cells (geodesic, as the
    scenario's) with outlines to draw, none rejected."""
    import math
    import time

    from simworld.outputs.live import LiveState
    from swarm import keys, wire
    from swarm.control import offset_point
    from swarm.rooms import RoomCell

    live = LiveState(TWO, "t")
    p = offset_point(TWO.poses(), TWO.params.l)
    now = time.time()
    for k, rid in enumerate(TWO.ids()):
        pt = (float(p[k, 0]), float(p[k, 1]))
        target = (6.58, -0.81) if k == 4 else pt
        s = wire.State(wire.Header(int(rid), 1, 0, now), pt, 0.1, 0.0,
                       -math.hypot(1.0, 1.0), (), target, (1.0, 1.0), 1.0, 1.0, 0.0)
        live.states.put(keys.topic("t", int(rid), "state"), wire.encode(s))
    f = live.frame(now)
    assert live.rejected == 0 and f.present.all()
    assert all(isinstance(c, RoomCell) and c.kind == "geodesic" for c in f.cells)
    outlines = f.boundaries(1e-3)
    assert all(o is not None and len(o) >= 4 for o in outlines)


def test_a_fleets_scenario_copy_keeps_its_map_and_takes_the_cell_kind(tmp_path):
    """``simworld fleet lab-map --sensing kobuki --cells clipped`` hands its processes a copy of
    the scenario in OUT/config: its map (relative to the bundled file) still loads there."""
    from simworld.run import scenario_with_sensing

    ref = scenario_with_sensing("lab-map", "kobuki", tmp_path / "config", cells="clipped")
    sc = load_scenario(ref)
    lab = load_scenario("lab-map")
    assert sc.map is not None and sc.map.blocked.tolist() == lab.map.blocked.tolist()
    assert sc.cells == "clipped" and sc.sensing.preset == "kobuki"
    only_cells = load_scenario(scenario_with_sensing("office-15", None, tmp_path / "c2",
                                                     cells="clipped"))
    assert only_cells.cells == "clipped" and only_cells.sensing.is_ideal
    assert only_cells.obstacles == OFFICE.obstacles
