"""Point-offset coverage control of a unicycle (eqs. 8-9, 14-15), limits, and the safety layer.

The controlled point is P = (x + l cos th, y + l sin th), l ahead of the wheel axle centre. The
coverage law drives P, u = Kp (target - P) (eq. 9), and eq. 14 maps the velocity of P exactly to
the unicycle's (v, omega). The caller chooses the target: the centroid of the robot's cell, or,
when the cell is empty or its centroid undefined, the nearest point of the cell or P itself (zero
command). A NaN target is refused with ValueError rather than turned into a command.

Order of a command: coverage law -> safety filter on the velocity of P (the barrier filter of
``swarm.safety`` against the other robots' disks and the workspace's edges; with ``[safety]
enabled = false`` there is no safety layer) -> eq. 14 -> saturation. Saturation scales
(v, omega) by one common factor <= 1, which scales the velocity of P by the same factor: its
direction is kept, so a row the filter met stays met (at the scaled speed).

Implementation: the public functions check their arguments and then call compiled, unchecked cores
(numba, `_*_core`); `unicycle_command` checks once and runs the whole chain in one compiled call.
Each kinematic map is written once, as its scalar core: `offset_point`, `unicycle_from_point_velocity`
and `saturate` also take arrays (one row per robot, what the simulator passes), and run the same
core on every row; the simulator's world kernel calls the cores too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, SupportsFloat, TypeAlias, cast, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .arrays import FloatMatrix, FloatVector
from .estimation.model import as_pair, as_scalar, as_vector2, new_frozen
from .geometry.workspace import Workspace
from .kernels import njit
from .safety import BRAKED, FREE, SafetyConstants, SafetyParams, _barrier_core, safety_constants

V_ESCAPE = 0.1  # m/s: the default largest speed at which the filter makes P leave an overlap


@dataclass(frozen=True)
class ControlParams:
    """kp (1/s, eq. 9), offset l (m), robot radius r_robot (m), limits v_max (m/s), omega_max
    (rad/s), and v_escape (m/s), the safety filter's largest speed for leaving an overlap.

    Defaults: the paper's Kp = 1, l = 0.1, r_robot = 0.11 (section 5) and the Turtlebot 2's
    0.65 m/s and 3.0 rad/s; v_escape = 0.1 m/s (`V_ESCAPE`). kp may be a scalar or a per-axis
    pair (diagonal Kp).
    """

    kp: float | tuple[float, float] = 1.0
    l: float = 0.1
    r_robot: float = 0.11
    v_max: float = 0.65
    omega_max: float = 3.0
    v_escape: float = V_ESCAPE

    def __post_init__(self) -> None:
        if np.ndim(self.kp) == 0:
            # np.ndim() == 0 does not narrow the union for mypy; as_scalar checks the value.
            object.__setattr__(self, "kp", as_scalar("kp", cast("SupportsFloat", self.kp),
                                                     positive=True))
        else:
            k = as_vector2("kp", self.kp)
            if np.any(k <= 0.0):
                raise ValueError(f"kp: must be > 0, got {k.tolist()}")
            object.__setattr__(self, "kp", (float(k[0]), float(k[1])))
        object.__setattr__(self, "l", as_scalar("l", self.l, positive=True))
        object.__setattr__(self, "r_robot", as_scalar("r_robot", self.r_robot, nonnegative=True))
        object.__setattr__(self, "v_max", as_scalar("v_max", self.v_max, positive=True))
        object.__setattr__(self, "omega_max", as_scalar("omega_max", self.omega_max, positive=True))
        object.__setattr__(self, "v_escape", as_scalar("v_escape", self.v_escape, positive=True))

    @property
    def rho(self) -> float:
        """Collision radius around P, rho = l + r_robot (m): it contains the body for any heading."""
        return self.l + self.r_robot


#: A pose (x m, y m, theta rad), as the compiled cores take it.
Pose: TypeAlias = tuple[float, float, float]
#: A point (m) or a velocity (m/s) in the plane, as the compiled cores take it.
Point: TypeAlias = tuple[float, float]
#: What turns a target into a command, besides the pose, the others' disks and the walls:
#: (kx 1/s, ky 1/s, l m, rho m, dt s, v_max m/s, omega_max rad/s, v_escape m/s); see
#: `command_constants`.
CommandConstants: TypeAlias = tuple[float, float, float, float, float, float, float, float]
#: The workspace S as the safety filter takes it: its edges as rows (n_x, n_y, offset, unused) of
#: half-planes n . q <= offset, outward unit normals (``Workspace.edge_rows``; the disk of
#: radius rho around P is kept inside them), and S's vertices (m). No rows: no walls.
Walls: TypeAlias = tuple[FloatMatrix, FloatMatrix]
#: A command as `_command_core` returns it: (v m/s, omega rad/s, the velocity of P after the
#: safety layer and saturation x, y m/s, the saturation factor, whether the safety layer changed
#: the velocity, whether the barrier filter found no safe velocity and braked).
CommandValues: TypeAlias = tuple[float, float, float, float, float, bool, bool]

#: No safety layer (``[safety] enabled = false``): the coverage law, eq. 14 and saturation.
NO_SAFETY: SafetyConstants = (False, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0)

_FLOAT_TYPES = (float, np.float64)


def command_constants(params: ControlParams, dt: float) -> CommandConstants:
    """The `CommandConstants` of validated params over a control step dt (s)."""
    kp = params.kp
    kx, ky = (kp, kp) if isinstance(kp, float) else kp
    return (kx, ky, params.l, params.rho, dt, params.v_max, params.omega_max, params.v_escape)


def _pose(pose: ArrayLike) -> NDArray[np.float64]:
    try:
        p = np.asarray(pose, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"pose: expected (x, y, theta), got {pose!r}") from None
    if p.shape != (3,):
        raise ValueError(f"pose: expected shape (3,), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"pose: contains NaN or infinite values ({p.tolist()})")
    return p


def _pose3(pose: Any) -> Pose:
    """`_pose` as three Python floats; a fast path for a tuple of three finite floats."""
    if type(pose) is tuple and len(pose) == 3:
        x, y, th = pose
        if (type(x) in _FLOAT_TYPES and type(y) in _FLOAT_TYPES and type(th) in _FLOAT_TYPES
                and math.isfinite(x) and math.isfinite(y) and math.isfinite(th)):
            return float(x), float(y), float(th)
    x, y, th = _pose(pose).tolist()
    return x, y, th


def _finite_array(name: str, value: ArrayLike) -> NDArray[np.float64]:
    """`value` as a float array with finite values, else ValueError naming `name`."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected an array of numbers, got {value!r}") from None
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: contains NaN or infinite values")
    return a


def _rows(a: NDArray[np.float64], shape: tuple[int, ...]) -> NDArray[np.float64]:
    """``a`` broadcast to ``shape`` and flattened, C-contiguous (the layout of the row kernels)."""
    return np.ascontiguousarray(np.broadcast_to(a, shape).reshape(-1))


def _gain_pair(name: str, kp: Any) -> Point:
    """kp (1/s) as a per-axis pair: a scalar > 0 or a pair of values > 0."""
    if np.ndim(kp) == 0:
        k = as_scalar(name, kp, positive=True)
        return k, k
    kv = as_vector2(name, kp)
    if np.any(kv <= 0.0):
        raise ValueError(f"{name}: must be > 0, got {kv.tolist()}")
    return float(kv[0]), float(kv[1])


# --------------------------------------------------------------------------- compiled cores


@njit(cache=True, export=True)
def _offset_point_core(x: float, y: float, th: float, l: float) -> Point:
    return x + l * math.cos(th), y + l * math.sin(th)


@njit(cache=True, export=True)
def _offset_points(poses: FloatMatrix, l: float) -> FloatMatrix:
    """`_offset_point_core` of every row (x, y, th) of ``poses`` (n, 3): P (n, 2) (m)."""
    out = np.empty((poses.shape[0], 2))
    for i in range(poses.shape[0]):
        out[i, 0], out[i, 1] = _offset_point_core(poses[i, 0], poses[i, 1], poses[i, 2], l)
    return out


@njit(cache=True, export=True)
def _coverage_core(px: float, py: float, cx: float, cy: float, kx: float, ky: float) -> Point:
    return kx * (cx - px), ky * (cy - py)


@njit(cache=True, export=True)
def _from_point_velocity_core(ux: float, uy: float, th: float, l: float) -> Point:
    c, s = math.cos(th), math.sin(th)
    return c * ux + s * uy, (-s * ux + c * uy) / l


@njit(cache=True, export=True)
def _from_point_velocities(ux: FloatVector, uy: FloatVector, th: FloatVector,
                           l: float) -> tuple[FloatVector, FloatVector]:
    """`_from_point_velocity_core` element by element: (v, omega) arrays."""
    v = np.empty(len(ux))
    omega = np.empty(len(ux))
    for i in range(len(ux)):
        v[i], omega[i] = _from_point_velocity_core(ux[i], uy[i], th[i], l)
    return v, omega


@njit(cache=True, export=True)
def _point_velocity_core(v: float, omega: float, th: float, l: float) -> Point:
    c, s = math.cos(th), math.sin(th)
    return c * v - s * l * omega, s * v + c * l * omega


@njit(cache=True, export=True)
def _saturate_core(v: float, omega: float, v_max: float,
                   omega_max: float) -> tuple[float, float, float]:
    scale = 1.0
    if abs(v) > v_max:
        scale = v_max / abs(v)
    if abs(omega) * scale > omega_max:
        scale = omega_max / abs(omega)
    return v * scale, omega * scale, scale


@njit(cache=True, export=True)
def _saturate_all(v: FloatVector, omega: FloatVector, v_max: float,
                  omega_max: float) -> tuple[FloatVector, FloatVector, FloatVector]:
    """`_saturate_core` element by element: (v, omega, scale) arrays."""
    vs = np.empty(len(v))
    ws = np.empty(len(v))
    scale = np.empty(len(v))
    for i in range(len(v)):
        vs[i], ws[i], scale[i] = _saturate_core(v[i], omega[i], v_max, omega_max)
    return vs, ws, scale


@njit(cache=True, export=True)
def _bad_disks(q: FloatMatrix, r: FloatVector) -> int:
    """0 if the disks are valid, 1 if a centre is not finite, 2 if a radius is not finite or < 0."""
    for j in range(q.shape[0]):
        if not (math.isfinite(q[j, 0]) and math.isfinite(q[j, 1])):
            return 1
    for j in range(r.shape[0]):
        if not (math.isfinite(r[j]) and r[j] >= 0.0):
            return 2
    return 0


@njit(cache=True, export=True)
def _command_core(pose: Pose, target: Point, constants: CommandConstants, q: FloatMatrix,
                  r: FloatVector, walls: Walls, safety: SafetyConstants) -> CommandValues:
    """The command from ``pose`` toward ``target`` (m) among the disks (q, r) inside ``walls``:
    coverage law, safety layer, eq. 14, saturation (see the module docstring).

    With the barrier filter (``safety[0]``), r_j is rho plus how far robot j's P may be from
    q_j (both uncertainty radii, its age times P's top speed): the filter's spread sigma_j =
    r_j - rho; the nominal velocity is saturated first, so that where no barrier binds the
    command is exactly the unfiltered one. Without it (``NO_SAFETY``) the disks and walls are
    not looked at."""
    x, y, th = pose
    cx, cy = target
    kx, ky, l, rho, dt, v_max, omega_max, v_escape = constants
    px, py = _offset_point_core(x, y, th, l)
    ux, uy = _coverage_core(px, py, cx, cy, kx, ky)
    braked = False
    pre = 1.0
    if safety[0]:
        v0, w0 = _from_point_velocity_core(ux, uy, th, l)
        _, _, pre = _saturate_core(v0, w0, v_max, omega_max)
        ux, uy = ux * pre, uy * pre
        edges, vertices = walls
        gx, gy, status = _barrier_core(px, py, th, ux, uy, q, r - rho, edges, vertices, rho, l,
                                       dt, v_max, omega_max, v_escape, safety)
        guarded = status != FREE
        braked = status == BRAKED
    else:
        gx, gy, guarded = ux, uy, False
    v, omega = _from_point_velocity_core(gx, gy, th, l)
    v, omega, scale = _saturate_core(v, omega, v_max, omega_max)
    pvx, pvy = _point_velocity_core(v, omega, th, l)
    return v, omega, pvx, pvy, pre * scale, guarded, braked


# --------------------------------------------------------------------------- public, checked


def offset_point(pose: ArrayLike, l: float) -> NDArray[np.float64]:
    """P = (x + l cos th, y + l sin th) (m) for pose (x, y, th) in (m, m, rad): shape (2,); or
    for poses (..., 3), one per robot, the points (..., 2)."""
    if np.ndim(pose) < 2:
        x, y, th = _pose3(pose)
        l = as_scalar("l", l, positive=True)
        return np.array(_offset_point_core(x, y, th, l))
    p = _finite_array("pose", pose)
    if p.shape[-1] != 3:
        raise ValueError(f"pose: expected shape (3,) or (..., 3), got {p.shape}")
    l = as_scalar("l", l, positive=True)
    return _offset_points(np.ascontiguousarray(p.reshape(-1, 3)), l).reshape(p.shape[:-1] + (2,))


def axle_centre(point: ArrayLike, theta: float, l: float) -> NDArray[np.float64]:
    """Inverse of `offset_point`: the axle centre (m) of a robot with offset point P and heading."""
    p = as_vector2("point", point)
    th = as_scalar("theta", theta)
    l = as_scalar("l", l, positive=True)
    out: NDArray[np.float64] = p - l * np.array([math.cos(th), math.sin(th)])
    return out


def coverage_velocity(point: ArrayLike, target: ArrayLike, kp: Any) -> NDArray[np.float64]:
    """u = Kp (target - P) (eq. 9), in m/s; kp (1/s) scalar or per-axis pair."""
    px, py = as_pair("point", point)
    cx, cy = as_pair("target", target)
    kx, ky = _gain_pair("kp", kp)
    return np.array(_coverage_core(px, py, cx, cy, kx, ky))


@overload
def unicycle_from_point_velocity(u: ArrayLike, theta: float, l: float) -> Point: ...


@overload
def unicycle_from_point_velocity(u: ArrayLike, theta: NDArray[np.float64],
                                 l: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]: ...


def unicycle_from_point_velocity(u: ArrayLike, theta: Any, l: float) -> Any:
    """(v, omega) in (m/s, rad/s) that give P the velocity u (m/s) at heading theta (eq. 14).

    For one robot u is a pair and theta a number; for many, u is (..., 2) and theta (...),
    broadcast together, and (v, omega) are two arrays of their common shape.
    """
    if np.ndim(u) < 2 and np.ndim(theta) == 0:
        ux, uy = as_pair("u", u)
        th = as_scalar("theta", theta)
        l = as_scalar("l", l, positive=True)
        return _from_point_velocity_core(ux, uy, th, l)
    uu = _finite_array("u", u)
    if uu.ndim == 0 or uu.shape[-1] != 2:
        raise ValueError(f"u: expected shape (..., 2), got {uu.shape}")
    th_a = _finite_array("theta", theta)
    l = as_scalar("l", l, positive=True)
    shape = np.broadcast_shapes(uu.shape[:-1], th_a.shape)
    v, omega = _from_point_velocities(_rows(uu[..., 0], shape), _rows(uu[..., 1], shape),
                                      _rows(th_a, shape), l)
    return v.reshape(shape), omega.reshape(shape)


def point_velocity(v: float, omega: float, theta: float, l: float) -> NDArray[np.float64]:
    """Velocity of P (m/s) for a unicycle moving with (v, omega): R(th) [v; l omega], inverse of eq. 14."""
    v = as_scalar("v", v)
    omega = as_scalar("omega", omega)
    th = as_scalar("theta", theta)
    l = as_scalar("l", l, positive=True)
    return np.array(_point_velocity_core(v, omega, th, l))


@overload
def saturate(v: float, omega: float, v_max: float,
             omega_max: float) -> tuple[float, float, float]: ...


@overload
def saturate(v: NDArray[np.float64], omega: NDArray[np.float64], v_max: float,
             omega_max: float) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                        NDArray[np.float64]]: ...


def saturate(v: Any, omega: Any, v_max: float, omega_max: float) -> Any:
    """(v, omega, scale): both scaled by one factor scale in (0, 1] so |v| <= v_max, |omega| <= omega_max.

    The common factor keeps the ratio v : omega, hence the direction of P's velocity (eq. 14 is
    linear): a saturated robot still heads for its goal, only slower. For many robots v and omega
    are arrays (broadcast together) and so are the results.
    """
    if np.ndim(v) == 0 and np.ndim(omega) == 0:
        v = as_scalar("v", v)
        omega = as_scalar("omega", omega)
        v_max = as_scalar("v_max", v_max, positive=True)
        omega_max = as_scalar("omega_max", omega_max, positive=True)
        return _saturate_core(v, omega, v_max, omega_max)
    va = _finite_array("v", v)
    wa = _finite_array("omega", omega)
    v_max = as_scalar("v_max", v_max, positive=True)
    omega_max = as_scalar("omega_max", omega_max, positive=True)
    shape = np.broadcast_shapes(va.shape, wa.shape)
    vs, ws, scale = _saturate_all(_rows(va, shape), _rows(wa, shape), v_max, omega_max)
    return vs.reshape(shape), ws.reshape(shape), scale.reshape(shape)


_NO_OTHERS = np.zeros((0, 2))
_NO_RADII = np.zeros(0)


def _others(others: ArrayLike | None,
            radii: ArrayLike | None) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    if others is None and radii is None:
        return _NO_OTHERS, _NO_RADII
    try:
        q = np.asarray(others if others is not None else [], dtype=float)
        r = np.asarray(radii if radii is not None else [], dtype=float)
    except (TypeError, ValueError):
        raise ValueError("others: expected (n, 2) positions and (n,) radii") from None
    if q.size == 0 and r.size == 0:
        return _NO_OTHERS, _NO_RADII
    if q.ndim != 2 or q.shape[1] != 2:
        raise ValueError(f"others: expected shape (n, 2), got {q.shape}")
    if r.shape != (q.shape[0],):
        raise ValueError(f"radii: expected shape ({q.shape[0]},), got {r.shape}")
    if not (q.flags.c_contiguous and q.flags.writeable):  # one compiled layout for the cores
        q = np.array(q, order="C")
    if not (r.flags.c_contiguous and r.flags.writeable):
        r = np.array(r, order="C")
    bad = _bad_disks(q, r)
    if bad == 1:
        raise ValueError("others: contain NaN or infinite values")
    if bad == 2:
        raise ValueError("radii: must be finite and >= 0")
    return q, r


def _no_rows(cols: int) -> NDArray[np.float64]:
    a = np.zeros((0, cols))
    a.setflags(write=False)  # the layout of Workspace's arrays: one compiled type for the cores
    return a


#: No workspace: the safety filter without walls.
NO_WALLS: Walls = (_no_rows(4), _no_rows(2))


def walls_of(workspace: Workspace | None) -> Walls:
    """The `Walls` of a workspace (None: `NO_WALLS`)."""
    if workspace is None:
        return NO_WALLS
    if not isinstance(workspace, Workspace):
        raise ValueError(f"workspace: expected a Workspace, got {type(workspace).__name__}")
    return workspace.edge_rows, workspace.vertices


@dataclass(frozen=True)
class Command:
    """A unicycle command and what it does to P.

    v (m/s), omega (rad/s); point_velocity: the commanded velocity of P after the safety filter and
    saturation (m/s), i.e. what `measurement_from_command` needs; scale: the saturation factor in
    (0, 1]; guarded: whether the safety filter changed the velocity of P; braked: whether it
    found no velocity meeting its rows and stopped P.
    """

    v: float
    omega: float
    point_velocity: tuple[float, float]
    scale: float
    guarded: bool
    braked: bool = False


#: The default of `unicycle_command`: the barrier filter with the ``[safety]`` defaults.
FILTER_ON = SafetyParams()


def unicycle_command(
    pose: ArrayLike,
    target: ArrayLike,
    dt: float,
    params: ControlParams = ControlParams(),
    others: ArrayLike | None = None,
    radii: ArrayLike | None = None,
    workspace: Workspace | None = None,
    safety: SafetyParams | None = FILTER_ON,
) -> Command:
    """Command for pose (x, y, th) toward target (m) over a control step dt (s) (eqs. 9, 14-15).

    target: the cell centroid, or for an empty cell / undefined centroid the nearest point of the
    cell or the current P (giving a zero command); NaN raises ValueError. safety: the barrier
    filter's settings (``swarm.safety``; None or ``enabled = false``: no safety layer, others,
    radii and workspace are not looked at). others: the neighbours' believed points (m);
    radii[j]: rho + how far robot j's P may be from others[j] (m, >= rho); workspace: its walls.
    """
    if not isinstance(params, ControlParams):
        raise ValueError(f"params: expected ControlParams, got {type(params).__name__}")
    xyt = _pose3(pose)
    target_xy = as_pair("target", target)
    dt = as_scalar("dt", dt, positive=True)
    q, r = _others(others, radii)
    walls = walls_of(workspace)
    if safety is None:
        sc = NO_SAFETY
    elif isinstance(safety, SafetyParams):
        sc = safety_constants(safety, params.v_max, params.omega_max, params.l, dt)
        if safety.enabled and np.any(r < params.rho):
            raise ValueError(f"radii: must be >= rho = {params.rho:g} m with the barrier filter")
    else:
        raise ValueError(f"safety: expected SafetyParams or None, got {type(safety).__name__}")
    # kp, l, rho, v_max, omega_max and v_escape were validated by ControlParams
    v, omega, pvx, pvy, scale, guarded, braked = _command_core(
        xyt, target_xy, command_constants(params, dt), q, r, walls, sc)
    cmd: Command = new_frozen(Command, v=v, omega=omega, point_velocity=(pvx, pvy), scale=scale,
                              guarded=guarded, braked=braked)
    return cmd
