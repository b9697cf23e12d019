"""Tests of workspaces with obstacles and of ROS map_server maps (swarm.mission.occupancy)."""

from __future__ import annotations

import copy
import time
from pathlib import Path

import numpy as np
import pytest
import shapely

from swarm.geometry import Workspace
from swarm.mission.build import workspace_of
from swarm.mission.occupancy import (
    OccupancyMap,
    classify,
    grid_polygons,
    load_map,
    rasterize,
    read_pgm,
    write_map,
)
from swarm.mission.scenario import load_scenario, parse_scenario
from swarm.validation import MapError

MAPS = Path(__file__).resolve().parents[1] / "scenarios" / "maps"


# --- Workspace with obstacles -----------------------------------------------------------------


def _office() -> Workspace:
    return Workspace([(0, 0), (10, 0), (10, 10), (0, 10)],
                     [[(2, 2), (3, 2), (3, 3), (2, 3)],                     # a table
                      [(0, 4.9), (4.5, 4.9), (4.5, 5.1), (0, 5.1)],          # wall, left of the door
                      shapely.box(5.5, 4.9, 10.5, 5.1)])                     # right of it, clipped


def test_obstacles_are_holes_of_the_free_space():
    ws = _office()
    assert ws.has_obstacles and len(ws.obstacles) == 3
    assert ws.free_polygon.area == pytest.approx(100 - 1 - 0.9 - 0.9)
    assert ws.contains([2.5, 2.5]) == np.False_ and ws.contains([5.0, 5.0]) == np.True_
    assert list(ws.contains([[1, 1], [2.5, 2.5], [7, 5], [11, 1]])) == [True, False, False, False]
    # convex workspaces are as before
    plain = Workspace.rectangle(0, 0, 10, 10)
    assert not plain.has_obstacles and plain.free_polygon.equals(plain.polygon)


def test_free_space_of_a_body_and_clearance_against_brute_force():
    ws = _office()
    r = 0.2
    free = ws.free_space(r)
    rng = np.random.default_rng(4)
    q = rng.uniform(-0.5, 10.5, size=(4000, 2))
    clear = np.asarray(ws.clearance(q))
    # brute force: distance to dense samples of every obstacle's and the outer wall's boundary
    rings = [ws.polygon.exterior] + [o.exterior for o in ws.obstacles]
    pts = np.concatenate([np.asarray(shapely.line_interpolate_point(
        ring, np.linspace(0, ring.length, int(ring.length / 2e-3)))[:, None].tolist(), dtype=object)
        for ring in rings]).ravel()
    xy = shapely.get_coordinates(list(pts))
    sample = q[:300]
    brute = np.sqrt(((sample[:, None, :] - xy[None, :, :]) ** 2).sum(axis=2)).min(axis=1)
    inside = np.asarray(ws.contains(sample))
    assert np.allclose(np.abs(clear[:300]), brute, atol=2e-3)
    assert np.all(clear[:300][inside] >= -1e-12) and np.all(clear[:300][~inside] <= 1e-12)
    # the body's free space is conservative: every point in it has clearance >= r
    in_free = shapely.contains_xy(free, q[:, 0], q[:, 1])
    assert in_free.sum() > 1000 and np.all(clear[in_free] >= r - 1e-9)
    # and tight along straight walls: points 1 mm further than r from everything are in it
    assert np.all(in_free[clear > r * np.sqrt(2) + 1e-3])
    assert ws.free_space(0.0).equals(ws.free_polygon)
    with pytest.raises(ValueError, match="body_radius"):
        ws.free_space(-1.0)


@pytest.mark.parametrize("obstacles, message", [
    ([[(1, 1), (2, 2)]], r"obstacles\[0\]: a polygon needs at least 3"),
    ([[(1, 1), (2, 1), (2, 2), (1, 2)], [(20, 20), (21, 20), (21, 21)]],
     r"obstacles\[1\]: lies outside the workspace"),
    ([[(1, 1), (5, 1), (5, 3), (3, 0.5), (1, 3)]], r"obstacles\[0\]: not a simple polygon"),
    ([[(1, 1), (2, 1), (3, 1)]], r"obstacles\[0\]: degenerate"),
    ([[(1, 1), (np.nan, 1), (2, 2)]], r"obstacles\[0\]: empty, or contains NaN"),
    ([[(-1, -1), (11, -1), (11, 11), (-1, 11)]], r"obstacles: cover the whole workspace"),
    ("abc", r"obstacles: expected a sequence"),
])
def test_bad_obstacles_name_their_index(obstacles, message):
    with pytest.raises(ValueError, match=message):
        Workspace([(0, 0), (10, 0), (10, 10), (0, 10)], obstacles)


# --- maps: classification, PGM, YAML ------------------------------------------------------------


def test_classification_follows_map_server():
    x = np.array([0, 100, 205, 254, 255])
    # trinary: p = (255 - x) / 255 -> [1, .61, .196, .004, 0]: free only below 0.196
    assert list(classify(x, negate=False, occupied_thresh=0.65, free_thresh=0.196)) == \
        [True, True, True, False, False]
    assert list(classify(x, negate=True, occupied_thresh=0.65, free_thresh=0.196)) == \
        [False, True, True, True, True]
    raw = np.array([0, 10, 50, 100, 255])
    assert list(classify(raw, negate=False, occupied_thresh=0.65, free_thresh=0.196, mode="raw")) \
        == [False, False, True, True, True]


def test_pgm_binary_ascii_and_16_bit_agree(tmp_path):
    img = np.array([[0, 10, 254], [205, 255, 1]])
    (tmp_path / "a.pgm").write_bytes(b"P5\n# comment\n3 2\n255\n" + img.astype(np.uint8).tobytes())
    (tmp_path / "b.pgm").write_bytes(b"P2 3 2 255\n0 10 254\n205 255 1\n")
    (tmp_path / "c.pgm").write_bytes(b"P5 3 2 65535\n" + (img * 257).astype(">u2").tobytes())
    for name in ("a", "b", "c"):
        assert np.allclose(read_pgm(tmp_path / f"{name}.pgm"), img)


@pytest.mark.parametrize("content, message", [
    (b"P6\n3 2\n255\n" + bytes(18), "not a PGM image"),
    (b"P5\n3 2\n", "truncated PGM header"),
    (b"P5\n3 x\n255\n" + bytes(6), "height: not a positive integer"),
    (b"P5\n0 2\n255\n", "empty image"),
    (b"P5\n3 2\n70000\n" + bytes(12), "maxval: must be in 1..65535"),
    (b"P5\n3 2\n255\n" + bytes(5), "expected 6 bytes"),
    (b"P5\n3 2\n255\n" + bytes(7), "expected 6 bytes"),
    (b"P2\n3 2\n100\n1 2 3 4 5 101\n", "above maxval"),
    (b"P2\n3 2\n255\n1 2 3 4 5\n", "expected 6 integers"),
])
def test_bad_pgm_files_are_named(tmp_path, content, message):
    path = tmp_path / "bad.pgm"
    path.write_bytes(content)
    with pytest.raises(MapError, match=message) as info:
        read_pgm(path)
    assert info.value.file == str(path)


GOOD_YAML = ("image: m.pgm\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n"
             "occupied_thresh: 0.65\nfree_thresh: 0.196\n")


@pytest.mark.parametrize("change, message", [
    (("resolution: 0.05", "resolution: 0"), r"resolution: must be > 0"),
    (("resolution: 0.05", "resolution: abc"), r"resolution: must be a number"),
    (("origin: [0.0, 0.0, 0.0]", "origin: [0.0, 0.0]"), r"origin: "),
    (("negate: 0", "negate: 2"), r"negate: must be 0 or 1"),
    (("free_thresh: 0.196", "free_thresh: 0.7"), r"free_thresh: must be below occupied_thresh"),
    (("occupied_thresh: 0.65", "occupied_thresh: 1.5"), r"occupied_thresh: must be in \[0, 1\]"),
    (("negate: 0\n", "negate: 0\nmode: fancy\n"), r"mode: "),
    (("negate: 0\n", "negate: 0\ncolour: red\n"), r"colour: unknown key"),
    (("negate: 0\n", ""), r"negate: missing required key"),
    (("image: m.pgm", "image: none.pgm"), r"image: image file not found"),
    (("image: m.pgm", "image: m.bmp"), r"image: image file not found"),
    (("image: m.pgm\n", "image: [m.pgm\n"), r"invalid YAML"),
    ((GOOD_YAML, "[1, 2]\n"), r"must be a mapping of map_server keys"),
])
def test_bad_map_yaml_names_the_file_and_the_key(tmp_path, change, message):
    write_map(tmp_path / "m.yaml", np.zeros((4, 4), dtype=bool), 0.05)
    path = tmp_path / "bad.yaml"
    path.write_text(GOOD_YAML.replace(*change))
    with pytest.raises(MapError, match=message) as info:
        load_map(path)
    assert info.value.file == str(path)


def test_map_without_free_space_and_missing_file(tmp_path):
    write_map(tmp_path / "m.yaml", np.ones((4, 4), dtype=bool), 0.05)
    with pytest.raises(MapError, match=r"m\.yaml: image: the map has no free pixel"):
        load_map(tmp_path / "m.yaml")
    with pytest.raises(MapError, match="no such map file"):
        load_map(tmp_path / "absent.yaml")


# --- maps: round trip and the bundled example ------------------------------------------------------


def _random_obstacles(rng: np.random.Generator, size: float, res: float) -> list[shapely.Polygon]:
    """Random rotated rectangles and convex blobs at least 5 pixels across."""
    out = []
    for _ in range(rng.integers(2, 6)):
        c = rng.uniform(0.1 * size, 0.9 * size, 2)
        if rng.random() < 0.5:
            w, h = rng.uniform(5 * res, 0.25 * size, 2)
            box = shapely.box(-w / 2, -h / 2, w / 2, h / 2)
            out.append(shapely.affinity.translate(shapely.affinity.rotate(
                box, rng.uniform(0, 180)), *c))
        else:
            pts = c + rng.uniform(-0.15 * size, 0.15 * size, (8, 2))
            out.append(shapely.MultiPoint(pts).convex_hull.buffer(5 * res / 2))
    return out


@pytest.mark.parametrize("seed", range(8))
def test_map_round_trip_is_within_one_pixel(tmp_path, seed):
    rng = np.random.default_rng(seed)
    res, size = 0.05, 6.0
    origin = (rng.uniform(-3, 3), rng.uniform(-3, 3), 0.0)
    truth = _random_obstacles(rng, size, res)
    moved = [shapely.affinity.translate(o, origin[0], origin[1]) for o in truth]
    bounds = (origin[0], origin[1], origin[0] + size, origin[1] + size)
    blocked = rasterize(moved, bounds, res)
    m = load_map(write_map(tmp_path / "room.yaml", blocked, res, origin))
    assert np.array_equal(m.blocked, blocked) and m.origin == pytest.approx(origin)
    back = shapely.union_all(m.obstacles())
    want = shapely.union_all(moved).intersection(shapely.box(*bounds))
    # within one pixel: every recovered pixel's centre is in the truth, every true point is
    # within a pixel's diagonal of a recovered pixel (sharp corners may lose their tip)
    assert back.hausdorff_distance(want) <= res * np.sqrt(2)
    assert back.difference(want.buffer(res * np.sqrt(0.5) + 1e-9)).area < 1e-12
    # and the polygons rasterise to the same grid again
    assert np.array_equal(rasterize(m.obstacles(), bounds, res), blocked)


def test_grid_polygons_are_exact_pixel_unions_with_holes_and_yaw():
    b = np.zeros((10, 12), dtype=bool)
    b[0, :] = b[-1, :] = b[:, 0] = b[:, -1] = True
    b[4:6, 3:8] = True
    polys = grid_polygons(b, 0.5)
    assert len(polys) == 2 and sum(p.area for p in polys) == pytest.approx(b.sum() * 0.25)
    ring = max(polys, key=lambda p: p.area)
    assert len(ring.interiors) == 1 and len(ring.exterior.coords) == 5  # collinear vertices gone
    turned = grid_polygons(b, 0.5, (1.0, 2.0, np.pi / 2))
    want = shapely.affinity.rotate(shapely.affinity.translate(shapely.union_all(polys), 1.0, 2.0),
                                   90, origin=(1.0, 2.0))
    assert shapely.union_all(turned).symmetric_difference(want).area < 1e-9
    assert grid_polygons(np.zeros((3, 3), dtype=bool), 1.0) == ()


def test_bundled_map_loads_fast_and_round_trips():
    start = time.perf_counter()
    m = load_map(MAPS / "lab.yaml")
    obstacles = m.obstacles()
    elapsed = time.perf_counter() - start
    assert elapsed < 1.0
    assert m.shape == (120, 160) and m.resolution == 0.05 and m.origin == (-1.0, -0.5, 0.0)
    assert m.extent() == ((-1.0, -0.5), (7.0, -0.5), (7.0, 5.5), (-1.0, 5.5))
    bounds = (-1.0, -0.5, 7.0, 5.5)
    assert np.array_equal(rasterize(obstacles, bounds, m.resolution), m.blocked)
    ws = Workspace(m.extent(), obstacles)
    # walls 10 cm thick all round, a partition with a 1 m gap, a bench, a pillar and a desk
    assert ws.free_polygon.geom_type == "Polygon"
    assert ws.contains([2.0, 2.5]) == np.True_ and ws.contains([3.05, 1.0]) == np.False_
    assert OccupancyMap(m.blocked, m.resolution, m.origin) == m


# --- scenarios ------------------------------------------------------------------------------------


def _base() -> dict:
    return {
        "name": "rooms", "duration_s": 10.0, "control_hz": 20.0, "seed": 1,
        "workspace": {"polygon": [[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]],
                      "obstacles": [{"polygon": [[1.5, 1.5], [2.5, 1.5], [2.5, 2.5], [1.5, 2.5]]}]},
        "params": {"k_w": 0.2, "kp": 1.0, "r_robot": 0.11, "l": 0.1, "alpha": 3000.0, "beta": 1.0},
        "robots": [{"id": k, "pose": [0.5 + 0.7 * k, 0.5, 0.0], "gain": [1.0, 1.0], "radius": 0.1}
                   for k in range(3)],
    }


def test_scenario_obstacles_reach_the_workspace():
    sc = parse_scenario(_base())
    assert sc.obstacles == (((1.5, 1.5), (2.5, 1.5), (2.5, 2.5), (1.5, 2.5)),) and sc.map is None
    ws = workspace_of(sc)
    assert ws.has_obstacles and ws.free_polygon.area == pytest.approx(15.0)


def _set(data: dict, path: tuple, value: object) -> dict:
    d = copy.deepcopy(data)
    t = d
    for k in path[:-1]:
        t = t[k]
    t[path[-1]] = value
    return d


@pytest.mark.parametrize("path, value, message", [
    (("workspace", "obstacles", 0, "polygon"), [[1, 1], [2, 2]],
     r"workspace\.obstacles\[0\]\.polygon: needs at least 3"),
    (("workspace", "obstacles", 0, "polygon"), [[1, 1], [3, 1], [3, 2], [2, 0.5], [1, 2]],
     r"workspace\.obstacles\[0\]\.polygon: must be a simple polygon"),
    (("workspace", "obstacles", 0, "polygon"), [[5, 5], [6, 5], [6, 6]],
     r"workspace\.obstacles\[0\]\.polygon: lies outside"),
    (("workspace", "obstacles", 0, "polygon"), [[1, 1], [2, 1], ["a", 2]],
     r"workspace\.obstacles\[0\]\.polygon\[2\]"),
    (("workspace", "obstacles", 0, "shape"), 1, r"workspace\.obstacles\[0\]\.shape: unknown key"),
    (("workspace", "obstacles"), {"polygon": []}, r"workspace\.obstacles: must be an array"),
    (("workspace", "map"), "maps/lab.yaml", r"workspace\.map: map files are read by load_scenario"),
    (("robots", 1, "pose"), [1.42, 2.0, 0.0], r"robots\[1\]\.pose: body overlaps an obstacle"),
    (("robots", 1, "pose"), [2.0, 2.0, 0.0], r"robots\[1\]\.pose: body overlaps an obstacle"),
])
def test_bad_rooms_name_their_key(path, value, message):
    with pytest.raises(ValueError, match=message):
        parse_scenario(_set(_base(), path, value))


ROOM_TOML = """name = "room-file"
duration_s = 5.0
control_hz = 20.0
seed = 3

[workspace]
map = "{map}"

[[workspace.obstacles]]
polygon = [[1.0, 1.0], [1.5, 1.0], [1.5, 1.5]]

[params]
k_w = 0.2
kp = 1.0
r_robot = 0.11
l = 0.1
alpha = 3000.0
beta = 1.0

[[robots]]
id = 0
pose = [{x}, 0.5, 0.0]
gain = [1.0, 1.0]
radius = 0.1
"""


def test_scenario_with_a_map_file(tmp_path):
    (tmp_path / "maps").mkdir()
    b = np.zeros((40, 60), dtype=bool)
    b[0, :] = b[-1, :] = b[:, 0] = b[:, -1] = True
    write_map(tmp_path / "maps" / "room.yaml", b, 0.05, (0.0, 0.0, 0.0))
    path = tmp_path / "room.toml"
    path.write_text(ROOM_TOML.format(map="maps/room.yaml", x=0.5))
    sc = load_scenario(path)
    assert sc.map is not None and sc.map.source == str(tmp_path / "maps" / "room.yaml")
    assert sc.polygon == ((0.0, 0.0), (3.0, 0.0), (3.0, 2.0), (0.0, 2.0))
    ws = workspace_of(sc)
    assert len(ws.obstacles) == 2
    assert ws.free_polygon.area == pytest.approx(2.9 * 1.9 - 0.125)
    # a robot in the wall, a broken map, a polygon as well: each names file and key
    path.write_text(ROOM_TOML.format(map="maps/room.yaml", x=0.1))
    with pytest.raises(ValueError, match=r"room\.toml: robots\[0\]\.pose: body overlaps an obstacle"):
        load_scenario(path)
    (tmp_path / "maps" / "broken.yaml").write_text(GOOD_YAML.replace("resolution: 0.05", "resolution: -1"))
    path.write_text(ROOM_TOML.format(map="maps/broken.yaml", x=0.5))
    with pytest.raises(ValueError, match=r"room\.toml: workspace\.map: .*broken\.yaml: resolution: must be > 0"):
        load_scenario(path)
    path.write_text(ROOM_TOML.format(map="maps/room.yaml", x=0.5).replace(
        'map = "maps/room.yaml"', 'map = "maps/room.yaml"\npolygon = [[0, 0], [1, 0], [1, 1]]'))
    with pytest.raises(ValueError, match=r"workspace\.polygon: unknown key"):
        load_scenario(path)
    path.write_text(ROOM_TOML.format(map="maps/none.yaml", x=0.5))
    with pytest.raises(ValueError, match=r"workspace\.map: .*none\.yaml: no such map file"):
        load_scenario(path)


def test_bundled_rooms_load():
    office = load_scenario("office-15")
    ws = workspace_of(office)
    assert office.n_robots == 15 and len(ws.obstacles) == 6
    assert ws.free_polygon.area == pytest.approx(100 - 9.0 * 0.1 - 4 * 1.2 * 0.8)
    assert office.cells == "geodesic"
    lab = load_scenario("lab-map")
    assert lab.map is not None and lab.map.source.endswith("lab.yaml")
    lab_ws = workspace_of(lab)
    poses = lab.poses()[:, :2]
    assert np.all(np.asarray(lab_ws.clearance(poses)) >= lab.params.r_robot)
