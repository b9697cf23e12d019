"""ROS map_server occupancy-grid maps: reading them (YAML + PGM/PNG), their obstacle polygons, and
writing them back (for the round-trip test and for exporting a scenario's room to ROS).

The YAML keys are those of map_server (ROS 1) and nav2_map_server (ROS 2), all required except
``mode``: ``image`` (path relative to the YAML file), ``resolution`` (m per pixel, > 0),
``origin = [x, y, yaw]`` (the pose of the lower-left pixel corner in the map frame, m, m, rad),
``negate`` (0 or 1), ``occupied_thresh`` and ``free_thresh`` (0 <= free < occupied <= 1),
``mode`` (``trinary`` default, ``scale`` or ``raw``). A pixel value x (0-255; colour averaged)
has occupancy p = (255 - x) / 255, or x / 255 with negate = 1; p > occupied_thresh is occupied,
p < free_thresh free, anything else unknown (``scale`` classifies the same way: its intermediate
costs are not used here). In ``raw`` mode x is the occupancy in percent (0-100) compared with the
same thresholds, and x > 100 is unknown. Robots may only use free pixels: occupied and unknown
pixels are both obstacles.

Images: binary (P5) and ASCII (P2) PGM are read by a strict reader here (numpy only); PNG needs
Pillow. The image's first row is the top of the map (largest y). Every problem raises
:class:`~swarm.validation.MapError` naming the file and the key (or the image header field).
Pure apart from :func:`load_map` and :func:`write_map`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np
import shapely
import shapely.affinity

from swarm.validation import (
    MapError,
    check_keys,
    choice,
    errors_as,
    fail,
    number,
    string,
    table,
    vector,
)

MODES = ("trinary", "scale", "raw")
#: The values map_saver writes: free, occupied, unknown.
FREE_VALUE, OCCUPIED_VALUE, UNKNOWN_VALUE = 254, 0, 205

_REQUIRED = ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh")


@dataclass(frozen=True, eq=False)
class OccupancyMap:
    """A map's blocked pixels: ``blocked[row, col]`` True for occupied or unknown, row 0 at the
    BOTTOM of the map (smallest y); pixel (row, col) covers [col, col + 1] x [row, row + 1] times
    ``resolution`` (m) from ``origin = (x, y, yaw)`` (m, m, rad), rotated by yaw about it.
    ``source`` names the YAML file it was read from (not compared)."""

    blocked: np.ndarray
    resolution: float
    origin: tuple[float, float, float]
    source: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        b = np.array(self.blocked, dtype=bool)
        if b.ndim != 2 or b.size == 0:
            raise ValueError(f"blocked: expected a non-empty 2-D grid, got shape {b.shape}")
        b.setflags(write=False)
        object.__setattr__(self, "blocked", b)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, OccupancyMap):
            return NotImplemented
        return (self.resolution == other.resolution and self.origin == other.origin
                and np.array_equal(self.blocked, other.blocked))

    def __hash__(self) -> int:
        return hash((self.blocked.shape, np.packbits(self.blocked).tobytes(), self.resolution,
                     self.origin))

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols) of the grid."""
        return (int(self.blocked.shape[0]), int(self.blocked.shape[1]))

    def extent(self) -> tuple[tuple[float, float], ...]:
        """The map's rectangle in the map frame (m), counter-clockwise from the origin corner."""
        rows, cols = self.shape
        w, h = cols * self.resolution, rows * self.resolution
        ox, oy, yaw = self.origin
        c, s = math.cos(yaw), math.sin(yaw)
        return tuple((ox + c * x - s * y, oy + s * x + c * y)
                     for x, y in ((0.0, 0.0), (w, 0.0), (w, h), (0.0, h)))

    def obstacles(self) -> tuple[shapely.Polygon, ...]:
        """The blocked pixels as polygons (m, map frame), exact unions of pixel squares (so they
        may have holes: the walls around a room are one polygon with the room as its hole)."""
        return grid_polygons(self.blocked, self.resolution, self.origin)


def grid_polygons(blocked: np.ndarray, resolution: float, origin: Sequence[float] = (0.0, 0.0, 0.0)
                  ) -> tuple[shapely.Polygon, ...]:
    """The union of the True pixels of ``blocked`` (row 0 at the bottom) as polygons (m), with
    collinear vertices removed; pixel (row, col) is the square of side ``resolution`` whose lower
    left corner is ``origin[:2] + resolution (col, row)``, rotated by ``origin[2]`` (rad)."""
    b = np.asarray(blocked, dtype=bool)
    boxes = []
    for row in range(b.shape[0]):
        line = np.concatenate([[False], b[row], [False]]).astype(np.int8)
        edges = np.flatnonzero(np.diff(line))
        for start, stop in zip(edges[::2], edges[1::2]):
            boxes.append((float(start), float(row), float(stop), float(row + 1)))
    if not boxes:
        return ()
    a = np.array(boxes)
    union = shapely.union_all(shapely.box(a[:, 0], a[:, 1], a[:, 2], a[:, 3]))
    union = shapely.simplify(union, 0.0)  # drops the collinear vertices the boxes leave
    ox, oy = float(origin[0]), float(origin[1])
    yaw = float(origin[2]) if len(origin) > 2 else 0.0
    c, s = math.cos(yaw) * resolution, math.sin(yaw) * resolution
    union = shapely.affinity.affine_transform(union, [c, -s, s, c, ox, oy])
    return tuple(shapely.normalize(p) for p in shapely.get_parts(union)
                 if isinstance(p, shapely.Polygon) and not p.is_empty)


def rasterize(obstacles: Sequence[shapely.Geometry], bounds: Sequence[float], resolution: float
              ) -> np.ndarray:
    """Blocked grid (row 0 at the bottom) of the pixels of side ``resolution`` (m) tiling
    ``bounds = (xmin, ymin, xmax, ymax)`` whose centre lies in an obstacle (the inverse of
    :func:`grid_polygons` to within one pixel)."""
    xmin, ymin, xmax, ymax = (float(v) for v in bounds)
    cols = int(round((xmax - xmin) / resolution))
    rows = int(round((ymax - ymin) / resolution))
    if cols < 1 or rows < 1:
        raise ValueError(f"bounds: no whole pixel of {resolution} m fits in {list(bounds)}")
    x = xmin + (np.arange(cols) + 0.5) * resolution
    y = ymin + (np.arange(rows) + 0.5) * resolution
    xx, yy = np.meshgrid(x, y)
    blocked = np.zeros((rows, cols), dtype=bool)
    for o in obstacles:
        blocked |= shapely.intersects_xy(o, xx, yy)
    return blocked


# ----------------------------------------------------------------------------------------------
# Classification (pure)


def classify(pixels: np.ndarray, *, negate: bool, occupied_thresh: float, free_thresh: float,
             mode: str = "trinary") -> np.ndarray:
    """Blocked mask (occupied or unknown) of grey pixel values 0-255, by map_server's rules."""
    x = np.asarray(pixels, dtype=float)
    if mode == "raw":
        p = x / 100.0
        unknown = x > 100.0
    else:
        p = x / 255.0 if negate else (255.0 - x) / 255.0
        unknown = np.zeros(x.shape, dtype=bool)
    free = (p < free_thresh) & ~unknown
    return np.asarray(~free)


# ----------------------------------------------------------------------------------------------
# Files


def read_pgm(path: str | PathLike[str]) -> np.ndarray:
    """Grey values (rows, cols) of a binary (P5) or ASCII (P2) PGM file, scaled to 0-255, first
    row the top of the image. MapError (naming the file) for anything that is not exactly one
    well-formed PGM image."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise MapError(f"cannot read: {exc.strerror or exc}", "", path) from None
    fields: list[bytes] = []
    pos = 0
    magic = data[:2]
    if magic not in (b"P5", b"P2"):
        raise MapError(f"not a PGM image (magic {magic!r}, expected b'P5' or b'P2')", "", path)
    pos = 2
    while len(fields) < 3:
        if pos >= len(data):
            raise MapError("truncated PGM header", "", path)
        ch = data[pos:pos + 1]
        if ch == b"#":
            end = data.find(b"\n", pos)
            pos = len(data) if end < 0 else end + 1
        elif ch.isspace():
            pos += 1
        else:
            start = pos
            while pos < len(data) and not data[pos:pos + 1].isspace() and data[pos:pos + 1] != b"#":
                pos += 1
            fields.append(data[start:pos])
    names = ("width", "height", "maxval")
    values = []
    for name, raw in zip(names, fields):
        if not raw.isdigit():
            raise MapError(f"PGM header {name}: not a positive integer ({raw!r})", "", path)
        values.append(int(raw))
    width, height, maxval = values
    if width < 1 or height < 1:
        raise MapError(f"PGM header: empty image ({width} x {height})", "", path)
    if not 1 <= maxval <= 65535:
        raise MapError(f"PGM header maxval: must be in 1..65535, got {maxval}", "", path)
    if pos >= len(data) or not data[pos:pos + 1].isspace():
        raise MapError("truncated PGM header", "", path)
    pos += 1  # the single whitespace byte before the raster
    n = width * height
    if magic == b"P5":
        size = 1 if maxval < 256 else 2
        raster = data[pos:]
        if len(raster) != n * size:
            raise MapError(f"PGM raster: expected {n * size} bytes for {width} x {height}, "
                           f"got {len(raster)}", "", path)
        img = np.frombuffer(raster, dtype=np.uint8 if size == 1 else ">u2").astype(float)
    else:
        tokens = data[pos:].split()
        if len(tokens) != n or not all(t.isdigit() for t in tokens):
            raise MapError(f"PGM raster: expected {n} integers for {width} x {height}, "
                           f"got {len(tokens)} tokens", "", path)
        img = np.array([int(t) for t in tokens], dtype=float)
    if img.max() > maxval:
        raise MapError(f"PGM raster: value {int(img.max())} above maxval {maxval}", "", path)
    grey: np.ndarray = img.reshape(height, width) * (255.0 / maxval)
    return grey


def read_image(path: Path) -> np.ndarray:
    """Grey values 0-255 (rows, cols, first row the top) of a PGM or PNG map image."""
    if path.suffix.lower() in (".pgm", ".pnm"):
        return read_pgm(path)
    if path.suffix.lower() == ".png":
        try:
            from PIL import Image
        except ImportError:
            raise MapError("reading PNG maps needs Pillow (pip install pillow)", "image",
                           path) from None
        try:
            with Image.open(path) as im:
                arr = np.asarray(im.convert("RGBA" if "A" in im.getbands() else "RGB"), dtype=float)
        except (OSError, ValueError) as exc:
            raise MapError(f"cannot read PNG: {exc}", "", path) from None
        grey: np.ndarray = arr[..., :3].mean(axis=2)
        return grey
    raise MapError(f"unsupported image type {path.suffix!r} (use .pgm or .png)", "image", path)


def parse_map_yaml(data: Any, base_dir: Path) -> tuple[Path, float, tuple[float, float, float], dict[str, Any]]:
    """Image path, resolution, origin and the classification settings of a map YAML mapping;
    ConfigError naming the key."""
    t: Mapping[str, Any] = table(data, "", form="a mapping of map_server keys")
    check_keys(t, "", _REQUIRED, ("mode",))
    image = string(t["image"], "image", nonblank=True)
    resolution = number(t["resolution"], "resolution", gt=0.0)
    ox, oy, yaw = vector(t["origin"], "origin", 3)
    negate_raw = t["negate"]
    if isinstance(negate_raw, bool):
        negate = negate_raw
    elif isinstance(negate_raw, int) and negate_raw in (0, 1):
        negate = bool(negate_raw)
    else:
        fail("negate", f"must be 0 or 1, got {negate_raw!r}")
    occupied = number(t["occupied_thresh"], "occupied_thresh", ge=0.0, le=1.0)
    free = number(t["free_thresh"], "free_thresh", ge=0.0, le=1.0)
    if not free < occupied:
        fail("free_thresh", f"must be below occupied_thresh ({occupied:g}), got {free:g}")
    mode = choice(t.get("mode", "trinary"), "mode", MODES)
    path = Path(image) if Path(image).is_absolute() else base_dir / image
    settings = {"negate": negate, "occupied_thresh": occupied, "free_thresh": free, "mode": mode}
    return path, resolution, (ox, oy, yaw), settings


def load_map(path: str | PathLike[str]) -> OccupancyMap:
    """Read a map_server map (its YAML file and the image it names). MapError names the file
    (the YAML or the image) and the key for every problem: a missing or broken file, a bad value,
    a map without any free pixel."""
    import yaml

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MapError("no such map file", "", path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MapError(f"cannot read: {exc}", "", path) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise MapError(f"invalid YAML: {exc}", "", path) from None
    with errors_as(MapError, path):
        image, resolution, origin, settings = parse_map_yaml(data, path.parent)
    if not image.is_file():
        raise MapError(f"image file not found: {image}", "image", path)
    grey = read_image(image)
    blocked = classify(grey, **settings)[::-1]  # row 0 at the bottom
    if blocked.all():
        raise MapError("the map has no free pixel (check negate and the thresholds)", "image", path)
    return OccupancyMap(blocked, resolution, origin, str(path))


def write_map(path: str | PathLike[str], blocked: np.ndarray, resolution: float,
              origin: Sequence[float] = (0.0, 0.0, 0.0)) -> Path:
    """Write ``blocked`` (row 0 at the bottom) as a map_server map: ``path`` (YAML) and a P5 PGM
    next to it with the same stem (occupied 0, free 254, as map_saver writes). Returns the YAML
    path."""
    path = Path(path)
    b = np.asarray(blocked, dtype=bool)[::-1]
    pgm = path.with_suffix(".pgm")
    pixels = np.where(b, OCCUPIED_VALUE, FREE_VALUE).astype(np.uint8)
    header = f"P5\n# swarm.mission.occupancy\n{b.shape[1]} {b.shape[0]}\n255\n".encode()
    pgm.write_bytes(header + pixels.tobytes())
    ox, oy = float(origin[0]), float(origin[1])
    yaw = float(origin[2]) if len(origin) > 2 else 0.0
    path.write_text(f"image: {pgm.name}\nmode: trinary\nresolution: {resolution!r}\n"
                    f"origin: [{ox!r}, {oy!r}, {yaw!r}]\nnegate: 0\noccupied_thresh: 0.65\n"
                    f"free_thresh: 0.196\n", encoding="utf-8")
    return path
