"""Scenario files: a coverage run described in TOML (workspace, density, parameters, robots).

:func:`parse_scenario` turns an already-read mapping into a validated, frozen :class:`Scenario`
and is pure; :func:`load_scenario` is the only function here that touches files. Every rejected
value raises :class:`~swarm.validation.ScenarioError` (a ``ValueError``) naming its key path, e.g.
``robots[3].radius: must be >= 0, got -0.1`` (array indices count from 0, as positions in the TOML
array); the readers are :mod:`swarm.validation`'s.

Schema (units m, s, rad; keys not listed are rejected):

- ``name`` (string), ``description`` (string, optional), ``duration_s`` (> 0), ``control_hz``
  (> 0), ``seed`` (integer >= 0, the root of every random stream of the run);
- ``[workspace] polygon = [[x, y], ...]``: a convex polygon S, at least 3 vertices, either
  orientation, the closing vertex may be repeated; optional ``[[workspace.obstacles]]`` tables,
  each ``polygon = [[x, y], ...]`` (a simple polygon, any shape, meeting S: tables, pillars,
  walls); or, instead of ``polygon``, ``map = "maps/lab.yaml"``: a ROS map_server map (relative
  to the scenario file, read by :func:`load_scenario`, see :mod:`swarm.mission.occupancy`) whose
  rectangle is S and whose occupied and unknown pixels are obstacles (more may be added with
  ``[[workspace.obstacles]]``); optional ``cells = "geodesic" | "clipped"`` (with obstacles: the
  agents' geodesic cells, the default, or the Euclidean cells clipped to the free space, the
  baseline; see :mod:`swarm.rooms`);
- ``[density]`` (optional, default uniform): ``kind = "uniform"``; or ``kind =
  "gaussian_mixture"`` with ``means = [[x, y], ...]``, ``sigmas = [s, ...]`` (isotropic standard
  deviations, m, > 0), optional ``weights`` (>= 0, default 1 each) and ``baseline`` (>= 0,
  default 0), i.e. phi(q) = baseline + sum_k w_k exp(-|q - m_k|^2 / (2 s_k^2)); or ``kind =
  "raster"`` with ``values`` (inline 2-D array) or ``file`` (a ``.npy``, ``.csv`` or whitespace
  ``.txt`` file, relative to the scenario file) and ``bounds = [xmin, ymin, xmax, ymax]`` covering
  the workspace; ``values[j][i]`` is the density of the cell whose centre is
  ``(xmin + (i + 0.5) dx, ymin + (j + 0.5) dy)``, so row 0 is the bottom (y = ymin) row;
- ``[params]``: ``k_w`` (eq. 31), ``kp`` (eq. 9; a number or ``[kx, ky]``), ``r_robot`` (body
  radius), ``l`` (offset of P, eq. 14), ``alpha`` and ``beta`` (eq. 13), all required; optional
  ``v_max`` (default 0.65 m/s, the paper's Turtlebot 2), ``omega_max`` (default pi rad/s, Kobuki's
  180 deg/s) and ``physics_hz`` (default 200 Hz, must be >= ``control_hz``);
- ``[localisation]`` (optional): ``tau_s`` (default 5 s), ``spread`` (default 1),
  ``heading_bound_rad`` (default 0) and ``drift`` (default true; false keeps the error drawn at
  t = 0, a constant offset), see :mod:`simworld.world.localisation`;
- ``[drive]`` (optional): ``sensor_hz`` (pose rate of ``simworld serve``, default the smallest
  multiple of the control rate that is at least 50 Hz) and ``command_timeout_s`` (default 0.5 s:
  a robot with no command for that long stops);
- ``[sensing]`` (optional, default ``preset = "ideal"``): the drive and sensor model,
  ``preset = "ideal" | "kobuki" | "kobuki-harsh"`` and overrides, see :mod:`swarm.mission.sensing`;
- ``[safety]`` (optional): the barrier filter on P's velocity, ``enabled`` (default true),
  ``gain`` (1/s, default 10), ``margin`` (m, default 0.01) and ``accel`` (m/s^2, default 0.3),
  see :func:`parse_safety` and :mod:`swarm.safety`;
- ``[network]`` and ``[[faults]]`` (optional): the emulated network and the fault schedule of a
  fleet run, see :mod:`swarm.mission.faults`;
- ``[[robots]]``: ``id`` (distinct integers >= 0), ``pose = [x, y, theta]`` with (x, y) inside the
  workspace, bodies (radius ``r_robot``) not overlapping each other or an obstacle,
  ``gain = [kx, ky]`` (> 0, the TRUE actuation gain, see :mod:`simworld.world.dynamics`; the
  robot's estimator must learn it), ``radius`` (r_i of eq. 1, >= 0),
  optional ``goal = [x, y]`` inside the workspace (goal mode: P is driven to it through the safety
  filter instead of to its cell's centroid, see ``swarm.agent.Agent``).

Where bundled scenarios live: the files are kept in the top-level ``scenarios/`` folder of the
repository, found relative to this package, which covers a source checkout and the editable install
the README uses. For a regular install the loader also looks in
``<data prefix>/share/swarm-gpvd/scenarios`` (where ``[tool.setuptools.data-files]`` would put
them) under ``sysconfig``'s data path and ``sys.prefix``. The first folder holding a name wins.
"""

from __future__ import annotations

import math
import sys
import sysconfig
from collections.abc import Mapping
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from swarm.impairment import NetworkSpec
from swarm.mission.faults import ProcessFault, parse_faults, parse_network
from swarm.mission.sensing import SensingSpec, parse_sensing
from swarm.validation import (
    ConfigError,
    ScenarioError,
    array,
    boolean,
    check_keys,
    choice,
    errors_as,
    fail,
    get,
    grid,
    integer,
    is_number,
    item,
    number,
    numbers,
    read_toml,
    string,
    table,
    vector,
)
from swarm.wire import MAX_ACCEL_BOUND

if TYPE_CHECKING:
    import shapely

    from swarm.mission.occupancy import OccupancyMap

TURTLEBOT2_V_MAX = 0.65
"""Turtlebot 2 linear speed limit used by the paper (section 6), m/s."""

TURTLEBOT2_OMEGA_MAX = math.pi
"""Kobuki angular speed limit, 180 deg/s, rad/s."""

DEFAULT_PHYSICS_HZ = 200.0
"""Default physics rate, Hz: 10 sub-steps per period at the paper's 20 Hz control rate."""

DEFAULT_TAU_S = 5.0
"""Default time constant of each of the two low-pass stages of the localisation error, s."""

INSTALLED_SUBDIR = ("share", "swarm-gpvd", "scenarios")
"""Path below an environment's data prefix where an installed copy of the scenarios is looked for."""

DENSITY_KINDS = ("uniform", "gaussian_mixture", "raster")


# ---------------------------------------------------------------------------------------------
# Typed, frozen results
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class UniformDensitySpec:
    """phi(q) = 1 on the workspace."""

    kind: ClassVar[str] = "uniform"


def _frozen_array(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class GaussianMixtureSpec:
    """phi(q) = baseline + sum_k weights[k] exp(-|q - means[k]|^2 / (2 sigmas[k]^2)) (m)."""

    means: np.ndarray
    sigmas: np.ndarray
    weights: np.ndarray
    baseline: float
    kind: ClassVar[str] = "gaussian_mixture"

    def __post_init__(self) -> None:
        for name in ("means", "sigmas", "weights"):
            object.__setattr__(self, name, _frozen_array(getattr(self, name)))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, GaussianMixtureSpec):
            return NotImplemented
        return (
            np.array_equal(self.means, other.means)
            and np.array_equal(self.sigmas, other.sigmas)
            and np.array_equal(self.weights, other.weights)
            and self.baseline == other.baseline
        )

    def __hash__(self) -> int:
        return hash((self.means.tobytes(), self.sigmas.tobytes(), self.weights.tobytes(), self.baseline))


@dataclass(frozen=True, eq=False)
class RasterDensitySpec:
    """Piecewise-constant density on a grid over ``bounds = (xmin, ymin, xmax, ymax)`` (m).

    ``values[j, i]`` belongs to the cell centred at ``(xmin + (i + 0.5) dx, ymin + (j + 0.5) dy)``.
    """

    values: np.ndarray
    bounds: tuple[float, float, float, float]
    kind: ClassVar[str] = "raster"

    def __post_init__(self) -> None:
        object.__setattr__(self, "values", _frozen_array(self.values))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, RasterDensitySpec):
            return NotImplemented
        return self.bounds == other.bounds and np.array_equal(self.values, other.values)

    def __hash__(self) -> int:
        return hash((self.values.shape, self.values.tobytes(), self.bounds))


DensitySpec = UniformDensitySpec | GaussianMixtureSpec | RasterDensitySpec


@dataclass(frozen=True)
class Params:
    """Algorithm and robot parameters (paper section 5 for the bundled runs)."""

    k_w: float
    kp: tuple[float, float]
    r_robot: float
    l: float
    alpha: float
    beta: float
    v_max: float = TURTLEBOT2_V_MAX
    omega_max: float = TURTLEBOT2_OMEGA_MAX
    physics_hz: float = DEFAULT_PHYSICS_HZ

    @property
    def collision_radius(self) -> float:
        """rho = l + r_robot, the radius checked around P against collisions (section 3.1), m."""
        return self.l + self.r_robot


@dataclass(frozen=True)
class LocalisationSpec:
    """Parameters of the bounded localisation error (:class:`simworld.world.localisation.LocalisationNoise`)."""

    tau_s: float = DEFAULT_TAU_S
    spread: float = 1.0
    heading_bound_rad: float = 0.0
    #: False: the error drawn at t = 0 is kept for the whole run (a constant offset within r_i,
    #: no drift), to tell the error's motion from its size (docs/estimation-and-control.md).
    drift: bool = True


@dataclass(frozen=True)
class DriveSpec:
    """The simulated drive layer of ``simworld serve``: pose rate sensor_hz (Hz; None: the
    smallest multiple of the control rate that is at least 50 Hz, the Kobuki's feedback rate)
    and the command watchdog timeout command_timeout_s (s): a robot with no command for that
    long stops."""

    def pose_hz(self, control_hz: float) -> float:
        """The pose rate in force (Hz)."""
        if self.sensor_hz is not None:
            return self.sensor_hz
        return control_hz * max(1, math.ceil(50.0 / control_hz - 1e-9))

    sensor_hz: float | None = None
    command_timeout_s: float = 0.5


@dataclass(frozen=True)
class SafetySpec:
    """The ``[safety]`` table: the barrier filter on P's velocity (``swarm.safety``) enabled, its
    gain (1/s), margin (m) and the acceleration a fleet agent commits to (accel, m/s^2,
    ``swarm.safety.SpeedCommitment``); ``swarm.mission.build.safety_params_of`` makes the
    agent's ``SafetyParams`` of it."""

    enabled: bool = True
    gain: float = 10.0
    margin: float = 0.01
    accel: float = 0.3


@dataclass(frozen=True)
class RobotSpec:
    """One robot: id, initial pose (m, m, rad), true gain (kx, ky), uncertainty radius r_i (m)
    and, for goal mode, the goal of its P (m; None: coverage)."""

    id: int
    pose: tuple[float, float, float]
    gain: tuple[float, float]
    radius: float
    goal: tuple[float, float] | None = None


@dataclass(frozen=True)
class Scenario:
    """A validated coverage run."""

    name: str
    duration_s: float
    control_hz: float
    seed: int
    polygon: tuple[tuple[float, float], ...]
    density: DensitySpec
    params: Params
    robots: tuple[RobotSpec, ...]
    localisation: LocalisationSpec = field(default_factory=LocalisationSpec)
    description: str = ""
    drive: DriveSpec = field(default_factory=lambda: DriveSpec())
    network: NetworkSpec = field(default_factory=NetworkSpec, compare=False)
    faults: tuple[ProcessFault, ...] = ()
    sensing: SensingSpec = field(default_factory=SensingSpec)
    #: ``[[workspace.obstacles]]`` polygons (m), as written; the map's come from ``map``.
    obstacles: tuple[tuple[tuple[float, float], ...], ...] = ()
    #: The ``workspace.map`` occupancy grid (None without a map); ``polygon`` is its rectangle.
    map: OccupancyMap | None = None
    #: ``workspace.cells``: the agents' cells with obstacles, "geodesic" or "clipped" (the
    #: Euclidean baseline), ``swarm.rooms``.
    cells: str = "geodesic"

    def obstacle_polygons(self) -> tuple[shapely.Polygon, ...]:
        """Every obstacle (m): the ``[[workspace.obstacles]]`` polygons, then the map's."""
        return _obstacle_polygons(self.obstacles, self.map)
    safety: SafetySpec = field(default_factory=lambda: SafetySpec())

    @property
    def n_robots(self) -> int:
        """Number of robots."""
        return len(self.robots)

    @property
    def dt(self) -> float:
        """Control period 1 / control_hz (s)."""
        return 1.0 / self.control_hz

    @property
    def n_steps(self) -> int:
        """Number of control periods that cover duration_s."""
        return max(1, math.ceil(self.duration_s * self.control_hz - 1e-9))

    def polygon_array(self) -> np.ndarray:
        """Workspace vertices ``(m, 2)`` (m), as written, without a repeated closing vertex."""
        return np.array(self.polygon, dtype=float)

    def ids(self) -> np.ndarray:
        """Robot ids ``(n,)``."""
        return np.array([r.id for r in self.robots], dtype=int)

    def poses(self) -> np.ndarray:
        """Initial poses ``(n, 3)`` (m, m, rad)."""
        return np.array([r.pose for r in self.robots], dtype=float)

    def gains(self) -> np.ndarray:
        """True actuation gains ``(n, 2)``."""
        return np.array([r.gain for r in self.robots], dtype=float)

    def radii(self) -> np.ndarray:
        """Uncertainty radii r_i ``(n,)`` (m)."""
        return np.array([r.radius for r in self.robots], dtype=float)


# ---------------------------------------------------------------------------------------------
# Sections
# ---------------------------------------------------------------------------------------------


def _polygon(value: Any, path: str) -> tuple[tuple[float, float], ...]:
    """Validated convex polygon (either orientation, closing vertex dropped)."""
    items = array(value, path)
    v = np.array([vector(p, item(path, k), 2) for k, p in enumerate(items)]).reshape(-1, 2)
    if len(v) > 1 and np.array_equal(v[0], v[-1]):
        v = v[:-1]
    if len(v) < 3:
        fail(path, f"needs at least 3 distinct vertices, got {len(v)}")
    size = max(1.0, float(np.ptp(v, axis=0).max()))
    edges = np.roll(v, -1, axis=0) - v
    lengths = np.linalg.norm(edges, axis=1)
    short = np.flatnonzero(lengths <= 1e-12 * size)
    if len(short):
        k = int(short[0])
        fail(path, f"vertices {k} and {(k + 1) % len(v)} coincide")
    w = np.roll(v, -1, axis=0)
    area2 = float(np.sum(v[:, 0] * w[:, 1] - w[:, 0] * v[:, 1]))
    if abs(area2) <= 1e-12 * size**2:
        fail(path, "degenerate polygon (zero area)")
    nxt = np.roll(edges, -1, axis=0)
    cross = edges[:, 0] * nxt[:, 1] - edges[:, 1] * nxt[:, 0]
    scale = lengths * np.roll(lengths, -1)
    sign = 1.0 if area2 > 0 else -1.0
    turning = np.arctan2(cross, np.einsum("ij,ij->i", edges, nxt))
    if np.any(sign * cross < -1e-12 * scale) or abs(abs(turning.sum()) - 2.0 * math.pi) > 1e-6:
        fail(path, "must be a convex polygon")
    return tuple((float(x), float(y)) for x, y in v)


def _inside_convex(polygon: np.ndarray, point: np.ndarray) -> bool:
    """True if ``point`` lies in the convex polygon, boundary included (small tolerance)."""
    v, w = polygon, np.roll(polygon, -1, axis=0)
    e = w - v
    area2 = float(np.sum(v[:, 0] * w[:, 1] - w[:, 0] * v[:, 1]))
    cross = e[:, 0] * (point[1] - v[:, 1]) - e[:, 1] * (point[0] - v[:, 0])
    tol = 1e-12 * max(1.0, float(np.ptp(polygon, axis=0).max())) * np.linalg.norm(e, axis=1)
    return bool(np.all(np.sign(area2) * cross >= -tol))


def _density(value: Any, polygon: np.ndarray) -> DensitySpec:
    t = table(value, "density")
    kind = get(t, "kind", choice, parent="density", choices=DENSITY_KINDS)
    if kind == "uniform":
        check_keys(t, "density", ("kind",))
        return UniformDensitySpec()
    if kind == "gaussian_mixture":
        check_keys(t, "density", ("kind", "means", "sigmas"), ("weights", "baseline"))
        means = grid(t["means"], "density.means", columns=2)
        m = len(means)
        sigmas = numbers(t["sigmas"], "density.sigmas", gt=0.0)
        if len(sigmas) != m:
            fail("density.sigmas", f"must have one entry per mean ({m}), got {len(sigmas)}")
        if "weights" in t:
            weights = numbers(t["weights"], "density.weights", ge=0.0)
            if len(weights) != m:
                fail("density.weights", f"must have one entry per mean ({m}), got {len(weights)}")
        else:
            weights = np.ones(m)
        baseline = number(t.get("baseline", 0.0), "density.baseline", ge=0.0)
        if not (weights.sum() > 0.0 or baseline > 0.0):
            fail("density.weights", "all weights and the baseline are zero: the density vanishes")
        return GaussianMixtureSpec(means, sigmas, weights, baseline)
    # raster
    if "file" in t:
        fail("density.file", "files are read by load_scenario; parse_scenario needs inline values")
    check_keys(t, "density", ("kind", "values", "bounds"))
    values = grid(t["values"], "density.values")
    negative = np.argwhere(values < 0.0)
    if len(negative):
        j, i = negative[0]
        fail(item(item("density.values", int(j)), int(i)), f"must be >= 0, got {float(values[j, i])!r}")
    if not values.sum() > 0.0:
        fail("density.values", "all values are zero: the density vanishes")
    xmin, ymin, xmax, ymax = bounds = vector(t["bounds"], "density.bounds", 4)
    if not xmax > xmin:
        fail("density.bounds", f"xmax must exceed xmin, got {bounds!r}")
    if not ymax > ymin:
        fail("density.bounds", f"ymax must exceed ymin, got {bounds!r}")
    lo, hi = polygon.min(axis=0), polygon.max(axis=0)
    tol = 1e-9 * max(1.0, float(np.ptp(polygon, axis=0).max()))
    if xmin > lo[0] + tol or ymin > lo[1] + tol or xmax < hi[0] - tol or ymax < hi[1] - tol:
        fail(
            "density.bounds",
            f"must cover the workspace [{lo[0]:g}, {lo[1]:g}, {hi[0]:g}, {hi[1]:g}], got {list(bounds)}",
        )
    return RasterDensitySpec(values, (xmin, ymin, xmax, ymax))


def _params(value: Any, control_hz: float) -> Params:
    t = table(value, "params")
    required = ("k_w", "kp", "r_robot", "l", "alpha", "beta")
    check_keys(t, "params", required, ("v_max", "omega_max", "physics_hz"))
    kp_raw = t["kp"]
    kp = (number(kp_raw, "params.kp", gt=0.0),) * 2 if is_number(kp_raw) else vector(kp_raw, "params.kp", 2, gt=0.0)
    physics_hz = number(t.get("physics_hz", DEFAULT_PHYSICS_HZ), "params.physics_hz", gt=0.0)
    if physics_hz < control_hz:
        fail("params.physics_hz", f"must be >= control_hz ({control_hz:g}), got {physics_hz!r}")
    return Params(
        k_w=number(t["k_w"], "params.k_w", gt=0.0),
        kp=(kp[0], kp[1]),
        r_robot=number(t["r_robot"], "params.r_robot", ge=0.0),
        l=number(t["l"], "params.l", gt=0.0),
        alpha=number(t["alpha"], "params.alpha", gt=0.0),
        beta=number(t["beta"], "params.beta", gt=0.0),
        v_max=number(t.get("v_max", TURTLEBOT2_V_MAX), "params.v_max", gt=0.0),
        omega_max=number(t.get("omega_max", TURTLEBOT2_OMEGA_MAX), "params.omega_max", gt=0.0),
        physics_hz=physics_hz,
    )


def _localisation(value: Any) -> LocalisationSpec:
    t = table(value, "localisation")
    check_keys(t, "localisation", (), ("tau_s", "spread", "heading_bound_rad", "drift"))
    return LocalisationSpec(
        tau_s=number(t.get("tau_s", DEFAULT_TAU_S), "localisation.tau_s", gt=0.0),
        spread=number(t.get("spread", 1.0), "localisation.spread", gt=0.0),
        heading_bound_rad=number(
            t.get("heading_bound_rad", 0.0), "localisation.heading_bound_rad", ge=0.0, le=math.pi
        ),
        drift=boolean(t.get("drift", True), "localisation.drift"),
    )


def _obstacle_polygons(obstacles: tuple[tuple[tuple[float, float], ...], ...],
                       occupancy: OccupancyMap | None) -> tuple[shapely.Polygon, ...]:
    import shapely

    polys = tuple(shapely.Polygon(o) for o in obstacles)
    return polys if occupancy is None else polys + occupancy.obstacles()


def _obstacles(value: Any, polygon: np.ndarray) -> tuple[tuple[tuple[float, float], ...], ...]:
    """``[[workspace.obstacles]]``: simple polygons (at least 3 vertices) that meet S."""
    import shapely

    items = array(value, "workspace.obstacles")
    outer = shapely.Polygon(polygon)
    out = []
    for k, entry in enumerate(items):
        path = item("workspace.obstacles", k)
        t = table(entry, path)
        check_keys(t, path, ("polygon",))
        key = f"{path}.polygon"
        vertices = array(t["polygon"], key)
        v = np.array([vector(p, item(key, m), 2) for m, p in enumerate(vertices)]).reshape(-1, 2)
        if len(v) > 1 and np.array_equal(v[0], v[-1]):
            v = v[:-1]
        if len(v) < 3:
            fail(key, f"needs at least 3 distinct vertices, got {len(v)}")
        poly = shapely.Polygon(v)
        if not poly.is_valid:
            fail(key, f"must be a simple polygon ({shapely.is_valid_reason(poly)})")
        if not poly.area > 1e-12 * max(1.0, float(np.ptp(v, axis=0).max())) ** 2:
            fail(key, "degenerate polygon (zero area)")
        if not poly.intersection(outer).area > 0.0:
            fail(key, "lies outside the workspace polygon")
        out.append(tuple((float(x), float(y)) for x, y in v))
    return tuple(out)


def _check_clear_of_obstacles(robots: tuple[RobotSpec, ...], obstacles: tuple[shapely.Polygon, ...],
                              r_robot: float) -> None:
    """Every robot body (radius r_robot, m) clear of every obstacle."""
    import shapely

    if not obstacles:
        return
    blocked = shapely.union_all(obstacles)
    for k, r in enumerate(robots):
        gap = float(shapely.distance(blocked, shapely.Point(r.pose[0], r.pose[1])))
        if gap < r_robot or shapely.intersects_xy(blocked, r.pose[0], r.pose[1]):
            fail(f"{item('robots', k)}.pose",
                 f"body overlaps an obstacle at ({r.pose[0]:g}, {r.pose[1]:g}): distance {gap:g} m "
                 f"< r_robot = {r_robot:g} m")


def _robots(value: Any, polygon: np.ndarray, params: Params) -> tuple[RobotSpec, ...]:
    items = array(value, "robots")
    if not items:
        fail("robots", "at least one robot is needed")
    robots: list[RobotSpec] = []
    seen: dict[int, int] = {}
    for k, entry in enumerate(items):
        path = item("robots", k)
        t = table(entry, path)
        check_keys(t, path, ("id", "pose", "gain", "radius"), ("goal",))
        rid = integer(t["id"], f"{path}.id", ge=0)
        if rid in seen:
            fail(f"{path}.id", f"duplicate id {rid} (also robots[{seen[rid]}].id)")
        seen[rid] = k
        pose = vector(t["pose"], f"{path}.pose", 3)
        if not _inside_convex(polygon, np.array(pose[:2])):
            fail(f"{path}.pose", f"(x, y) = ({pose[0]:g}, {pose[1]:g}) lies outside the workspace polygon")
        for j, other in enumerate(robots):
            d = math.hypot(pose[0] - other.pose[0], pose[1] - other.pose[1])
            if d < 2.0 * params.r_robot:
                fail(
                    f"{path}.pose",
                    f"body overlaps robots[{j}] (centre distance {d:g} m < 2 r_robot = {2 * params.r_robot:g} m)",
                )
        gain = vector(t["gain"], f"{path}.gain", 2, gt=0.0)
        radius = number(t["radius"], f"{path}.radius", ge=0.0)
        goal = None
        if "goal" in t:
            gx, gy = vector(t["goal"], f"{path}.goal", 2)
            if not _inside_convex(polygon, np.array([gx, gy])):
                fail(f"{path}.goal", f"({gx:g}, {gy:g}) lies outside the workspace polygon")
            goal = (gx, gy)
        robots.append(RobotSpec(id=rid, pose=(pose[0], pose[1], pose[2]), gain=(gain[0], gain[1]), radius=radius,
                                goal=goal))
    return tuple(robots)


_TOP_REQUIRED = ("name", "duration_s", "control_hz", "seed", "workspace", "params", "robots")
_TOP_OPTIONAL = ("description", "density", "localisation", "drive", "network", "faults", "sensing",
                 "safety")


def parse_safety(value: Any, path: str = "safety",
                 default: SafetySpec | None = None) -> SafetySpec:
    """The ``[safety]`` table (``swarm.safety``): ``enabled`` (default true: the barrier filter;
    false: no safety layer), ``gain`` (1/s, > 0, default 10), ``margin`` (m, >= 0, default
    0.01) and ``accel`` (m/s^2, in (0, 100], default 0.3: the speed commitment's acceleration);
    keys it does not give keep ``default`` (None: the defaults). The scenario and the agent
    config share it."""
    base = default if default is not None else SafetySpec()
    t = table(value, path)
    check_keys(t, path, (), ("enabled", "gain", "margin", "accel"))
    return SafetySpec(
        enabled=get(t, "enabled", boolean, base.enabled, parent=path),
        gain=get(t, "gain", number, base.gain, parent=path, gt=0.0),
        margin=get(t, "margin", number, base.margin, parent=path, ge=0.0),
        accel=get(t, "accel", number, base.accel, parent=path, gt=0.0, le=MAX_ACCEL_BOUND))


def _drive(value: Any, control_hz: float) -> DriveSpec:
    t = table(value, "drive")
    check_keys(t, "drive", (), ("sensor_hz", "command_timeout_s"))
    sensor = None
    if "sensor_hz" in t:
        sensor = number(t["sensor_hz"], "drive.sensor_hz", gt=0.0)
    timeout = number(t.get("command_timeout_s", 0.5), "drive.command_timeout_s", gt=0.0)
    return DriveSpec(sensor, timeout)


@errors_as(ScenarioError)
def parse_scenario(data: Mapping[str, Any]) -> Scenario:
    """Validate a scenario mapping (as produced by ``tomllib``) into a :class:`Scenario`. Pure;
    a ScenarioError names the key path."""
    t = table(data, "scenario")
    check_keys(t, "", _TOP_REQUIRED, _TOP_OPTIONAL)
    name = string(t["name"], "name", nonblank=True)
    description = string(t.get("description", ""), "description", nonempty=False)
    duration_s = number(t["duration_s"], "duration_s", gt=0.0)
    control_hz = number(t["control_hz"], "control_hz", gt=0.0)
    seed = integer(t["seed"], "seed", ge=0)
    workspace = table(t["workspace"], "workspace")
    occupancy = None
    if "map" in workspace:
        occupancy = _occupancy(workspace["map"])
        check_keys(workspace, "workspace", ("map",), ("obstacles", "cells"))
        polygon = occupancy.extent()
    else:
        check_keys(workspace, "workspace", ("polygon",), ("obstacles", "cells"))
        polygon = _polygon(workspace["polygon"], "workspace.polygon")
    poly = np.array(polygon)
    obstacles = _obstacles(workspace["obstacles"], poly) if "obstacles" in workspace else ()
    density = _density(t["density"], poly) if "density" in t else UniformDensitySpec()
    params = _params(t["params"], control_hz)
    localisation = _localisation(t["localisation"]) if "localisation" in t else LocalisationSpec()
    robots = _robots(t["robots"], poly, params)
    if obstacles or occupancy is not None:
        _check_clear_of_obstacles(robots, _obstacle_polygons(obstacles, occupancy), params.r_robot)
    drive = _drive(t["drive"], control_hz) if "drive" in t else DriveSpec()
    faults, network = parse_faults(t.get("faults"), [r.id for r in robots],
                                   parse_network(t.get("network")))
    safety = parse_safety(t["safety"]) if "safety" in t else SafetySpec()
    return Scenario(
        name=name,
        duration_s=duration_s,
        control_hz=control_hz,
        seed=seed,
        polygon=polygon,
        density=density,
        params=params,
        robots=robots,
        localisation=localisation,
        description=description,
        drive=drive,
        network=network,
        faults=faults,
        obstacles=obstacles,
        map=occupancy,
        cells=_cells(workspace.get("cells", "geodesic")),
        sensing=parse_sensing(t["sensing"]) if "sensing" in t else SensingSpec(),
        safety=safety,
    )


def _cells(value: Any) -> str:
    """``workspace.cells``: "geodesic" or "clipped"."""
    from swarm.rooms import CELL_KINDS

    kind = string(value, "workspace.cells", nonblank=True)
    if kind not in CELL_KINDS:
        fail("workspace.cells", f"expected one of {', '.join(CELL_KINDS)}, got {kind!r}")
    return kind


def _occupancy(value: Any) -> OccupancyMap:
    """The already-read ``workspace.map`` (``load_scenario`` reads the file)."""
    from swarm.mission.occupancy import OccupancyMap

    if isinstance(value, OccupancyMap):
        return value
    if isinstance(value, str):
        fail("workspace.map", "map files are read by load_scenario; parse_scenario needs an OccupancyMap")
    fail("workspace.map", f"must be a string (the map's YAML file), got {type(value).__name__}")


# ---------------------------------------------------------------------------------------------
# Files (the only I/O of the package's scenario handling)
# ---------------------------------------------------------------------------------------------


def scenario_dirs() -> tuple[Path, ...]:
    """Existing folders searched for bundled scenarios, in search order (see the module docstring)."""
    candidates = [Path(__file__).resolve().parents[2] / "scenarios"]
    for prefix in (sysconfig.get_path("data"), sys.prefix):
        if prefix:
            candidates.append(Path(prefix).joinpath(*INSTALLED_SUBDIR))
    seen: list[Path] = []
    for c in candidates:
        if c.is_dir() and c not in seen:
            seen.append(c)
    return tuple(seen)


def bundled_scenarios() -> tuple[str, ...]:
    """Names of the bundled scenarios (file names without ``.toml``), sorted."""
    return tuple(sorted({p.stem for d in scenario_dirs() for p in d.glob("*.toml")}))


def resolve_scenario(ref: str | PathLike[str]) -> Path:
    """The file for ``ref``: an existing path, or the name of a bundled scenario (``"paper-15"``)."""
    path = Path(ref)
    if path.is_file():
        return path
    if path.suffix == ".toml" or len(path.parts) != 1:
        raise FileNotFoundError(f"scenario file not found: {path}")
    for folder in scenario_dirs():
        candidate = folder / f"{path.name}.toml"
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(
        f"no bundled scenario named {str(ref)!r} (bundled: {', '.join(bundled_scenarios()) or 'none'})"
    )


def _read_raster(file_value: Any, base_dir: Path) -> np.ndarray:
    name = string(file_value, "density.file", nonblank=True)
    path = Path(name) if Path(name).is_absolute() else base_dir / name
    try:
        if path.suffix == ".npy":
            return np.load(path, allow_pickle=False)
        if path.suffix in (".csv", ".txt"):
            return np.loadtxt(path, delimiter="," if path.suffix == ".csv" else None, ndmin=2)
    except (OSError, ValueError) as exc:
        fail("density.file", f"cannot read {path}: {exc}")
    fail("density.file", f"unsupported file type {path.suffix!r} (use .npy, .csv or .txt)")


#: The keys of a ``[workspace]`` table (a scenario's, or an agent config's override).
WORKSPACE_KEYS = ("polygon", "map", "obstacles", "cells")
#: A square far larger than any room (m): the stand-in S against which an override's obstacles
#: are checked before they meet the scenario's S.
_ANYWHERE = np.array([[-1e9, -1e9], [1e9, -1e9], [1e9, 1e9], [-1e9, 1e9]])


def check_workspace_override(value: Any, path: str = "workspace") -> dict[str, Any]:
    """An agent config's ``[workspace]`` table (docs/protocol.md), checked on its own: the keys
    of a scenario's (``polygon`` or ``map``, ``obstacles``, ``cells``), every value as the
    scenario reads it; ``map`` is only checked to be a file name here (``load_scenario`` reads
    it). Pure; a ConfigError names the key path. Returns a copy of the table."""
    t = table(value, path)
    check_keys(t, path, (), WORKSPACE_KEYS)
    if "polygon" in t and "map" in t:
        fail(f"{path}.map", "give either polygon or map, not both")
    poly = np.array(_polygon(t["polygon"], f"{path}.polygon")) if "polygon" in t else _ANYWHERE
    if "map" in t:
        string(t["map"], f"{path}.map", nonblank=True)
    if "obstacles" in t:
        try:
            _obstacles(t["obstacles"], poly)
        except ConfigError as exc:  # the scenario's key path, under this table's
            fail(path + exc.key.removeprefix("workspace"), exc.reason)
    if "cells" in t:
        try:
            _cells(t["cells"])
        except ConfigError as exc:
            fail(f"{path}.cells", exc.reason)
    return dict(t)


def merge_workspace(scenario_ws: Any, override: Mapping[str, Any]) -> dict[str, Any]:
    """A scenario's ``[workspace]`` table with an override's keys in place of its own; ``map``
    and ``polygon`` exclude each other, so an override giving one drops the other."""
    base = dict(scenario_ws) if isinstance(scenario_ws, Mapping) else {}
    if "map" in override:
        base.pop("polygon", None)
    if "polygon" in override:
        base.pop("map", None)
    return {**base, **override}


def load_scenario(ref: str | PathLike[str], workspace: Mapping[str, Any] | None = None) -> Scenario:
    """Read and validate a scenario given by bundled name or by path.

    ``workspace``: an agent config's ``[workspace]`` override (``check_workspace_override``;
    its ``map`` an absolute path or one relative to the working folder), merged over the file's
    ``[workspace]`` by ``merge_workspace`` before the scenario is checked.
    Errors in the content are ``ScenarioError`` (a ValueError) reading ``<file>: <key path>:
    <reason>``; a missing file is ``FileNotFoundError``.
    """
    path = resolve_scenario(ref)
    data = read_toml(path, ScenarioError, "scenario")
    if workspace is not None:
        override = dict(workspace)
        if isinstance(override.get("map"), str):
            override["map"] = str(Path(override["map"]).absolute())
        data = {**data, "workspace": merge_workspace(data.get("workspace"), override)}
    with errors_as(ScenarioError, path):
        density = data.get("density")
        if isinstance(density, dict) and density.get("kind") == "raster" and "file" in density:
            if "values" in density:
                fail("density", "give either values or file, not both")
            density = dict(density)
            density["values"] = _read_raster(density.pop("file"), path.parent)
            data = {**data, "density": density}
        workspace = data.get("workspace")
        if isinstance(workspace, dict) and isinstance(workspace.get("map"), str):
            data = {**data, "workspace": {**workspace, "map": _read_map(workspace["map"], path.parent)}}
        return parse_scenario(data)


def _read_map(value: str, base_dir: Path) -> OccupancyMap:
    from swarm.mission.occupancy import load_map
    from swarm.validation import MapError

    name = string(value, "workspace.map", nonblank=True)
    try:
        return load_map(Path(name) if Path(name).is_absolute() else base_dir / name)
    except MapError as exc:
        fail("workspace.map", str(exc))
