"""Point-offset coverage control of a unicycle (eqs. 8-9, 14-15), limits and a collision guard.

The controlled point is P = (x + l cos th, y + l sin th), l ahead of the wheel axle centre. The
coverage law drives P, u = Kp (target - P) (eq. 9), and eq. 14 maps the velocity of P exactly to
the unicycle's (v, omega). The caller chooses the target: the centroid of the robot's cell, or,
when the cell is empty or its centroid undefined, the nearest point of the cell or P itself (zero
command). A NaN target is refused with ValueError rather than turned into a command.

Order of a command: coverage law -> collision guard on the velocity of P -> eq. 14 -> saturation.
Saturation scales (v, omega) by one common factor <= 1, which scales the velocity of P by the same
factor: its direction, and therefore the guard's constraints, are kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .estimation.model import as_scalar, as_vector2

_COINCIDENT = 1e-9  # m: closer than this the direction to a neighbour is undefined


@dataclass(frozen=True)
class ControlParams:
    """kp (1/s, eq. 9), offset l (m), robot radius r_robot (m), limits v_max (m/s), omega_max (rad/s).

    Defaults: the paper's Kp = 1, l = 0.1, r_robot = 0.11 (section 5) and the Turtlebot 2's
    0.65 m/s and 3.0 rad/s. kp may be a scalar or a per-axis pair (diagonal Kp).
    """

    kp: float | tuple[float, float] = 1.0
    l: float = 0.1
    r_robot: float = 0.11
    v_max: float = 0.65
    omega_max: float = 3.0

    def __post_init__(self) -> None:
        if np.ndim(self.kp) == 0:
            object.__setattr__(self, "kp", as_scalar("kp", self.kp, positive=True))
        else:
            k = as_vector2("kp", self.kp)
            if np.any(k <= 0.0):
                raise ValueError(f"kp: must be > 0, got {k.tolist()}")
            object.__setattr__(self, "kp", (float(k[0]), float(k[1])))
        object.__setattr__(self, "l", as_scalar("l", self.l, positive=True))
        object.__setattr__(self, "r_robot", as_scalar("r_robot", self.r_robot, nonnegative=True))
        object.__setattr__(self, "v_max", as_scalar("v_max", self.v_max, positive=True))
        object.__setattr__(self, "omega_max", as_scalar("omega_max", self.omega_max, positive=True))

    @property
    def rho(self) -> float:
        """Collision radius around P, rho = l + r_robot (m): it contains the body for any heading."""
        return self.l + self.r_robot


def _pose(pose) -> np.ndarray:
    try:
        p = np.asarray(pose, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"pose: expected (x, y, theta), got {pose!r}") from None
    if p.shape != (3,):
        raise ValueError(f"pose: expected shape (3,), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"pose: contains NaN or infinite values ({p.tolist()})")
    return p


def offset_point(pose, l: float) -> np.ndarray:
    """P = (x + l cos th, y + l sin th) (m) for pose (x, y, th) in (m, m, rad)."""
    x, y, th = _pose(pose)
    l = as_scalar("l", l, positive=True)
    return np.array([x + l * math.cos(th), y + l * math.sin(th)])


def axle_centre(point, theta: float, l: float) -> np.ndarray:
    """Inverse of `offset_point`: the axle centre (m) of a robot with offset point P and heading."""
    p = as_vector2("point", point)
    th = as_scalar("theta", theta)
    l = as_scalar("l", l, positive=True)
    return p - l * np.array([math.cos(th), math.sin(th)])


def coverage_velocity(point, target, kp) -> np.ndarray:
    """u = Kp (target - P) (eq. 9), in m/s; kp (1/s) scalar or per-axis pair."""
    p = as_vector2("point", point)
    c = as_vector2("target", target)
    if np.ndim(kp) == 0:
        k = as_scalar("kp", kp, positive=True)
    else:
        k = as_vector2("kp", kp)
        if np.any(k <= 0.0):
            raise ValueError(f"kp: must be > 0, got {k.tolist()}")
    return k * (c - p)


def unicycle_from_point_velocity(u, theta: float, l: float) -> tuple[float, float]:
    """(v, omega) in (m/s, rad/s) that give P the velocity u (m/s) (eq. 14)."""
    ux, uy = as_vector2("u", u)
    th = as_scalar("theta", theta)
    l = as_scalar("l", l, positive=True)
    c, s = math.cos(th), math.sin(th)
    return c * ux + s * uy, (-s * ux + c * uy) / l


def point_velocity(v: float, omega: float, theta: float, l: float) -> np.ndarray:
    """Velocity of P (m/s) for a unicycle moving with (v, omega): R(th) [v; l omega], inverse of eq. 14."""
    v = as_scalar("v", v)
    omega = as_scalar("omega", omega)
    th = as_scalar("theta", theta)
    l = as_scalar("l", l, positive=True)
    c, s = math.cos(th), math.sin(th)
    return np.array([c * v - s * l * omega, s * v + c * l * omega])


def saturate(v: float, omega: float, v_max: float, omega_max: float) -> tuple[float, float, float]:
    """(v, omega, scale): both scaled by one factor scale in (0, 1] so |v| <= v_max, |omega| <= omega_max."""
    v = as_scalar("v", v)
    omega = as_scalar("omega", omega)
    v_max = as_scalar("v_max", v_max, positive=True)
    omega_max = as_scalar("omega_max", omega_max, positive=True)
    scale = 1.0
    if abs(v) > v_max:
        scale = v_max / abs(v)
    if abs(omega) * scale > omega_max:
        scale = omega_max / abs(omega)
    return v * scale, omega * scale, scale


def _others(others, radii) -> tuple[np.ndarray, np.ndarray]:
    if others is None and radii is None:
        return np.zeros((0, 2)), np.zeros(0)
    try:
        q = np.asarray(others if others is not None else [], dtype=float)
        r = np.asarray(radii if radii is not None else [], dtype=float)
    except (TypeError, ValueError):
        raise ValueError("others: expected (n, 2) positions and (n,) radii") from None
    if q.size == 0 and r.size == 0:
        return np.zeros((0, 2)), np.zeros(0)
    if q.ndim != 2 or q.shape[1] != 2:
        raise ValueError(f"others: expected shape (n, 2), got {q.shape}")
    if r.shape != (q.shape[0],):
        raise ValueError(f"radii: expected shape ({q.shape[0]},), got {r.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError("others: contain NaN or infinite values")
    if not np.all(np.isfinite(r)) or np.any(r < 0.0):
        raise ValueError("radii: must be finite and >= 0")
    return q, r


def collision_guard(point, u, others, radii, rho: float, dt: float) -> np.ndarray:
    """Velocity of P (m/s) closest to u that cannot close any gap to another disk within dt (s).

    P carries the disk of radius rho = l + r_robot (m), which contains the robot for any heading.
    Robot j is the disk (others[j], radii[j]) (m); for robot j known to lie in its uncertainty disk
    of radius r_j, pass r_j + its rho_j (or r_j + r_robot for its axle centre). With the unit
    vector n_j from P to others[j] and the gap g_j = |P - others[j]| - rho - radii[j], the result
    is the Euclidean projection of u onto

        { u' : n_j . u' <= max(g_j, 0) / dt  for every j },

    so the approach speed toward j is limited to what closes the gap in one step, and once disks
    touch or overlap (g_j <= 0) the velocity component toward j is removed while moving apart or
    sideways stays free. The set contains 0 and is convex, so the projection exists, is unique
    and is computed exactly (2-D: u itself, a projection onto one constraint line, or a vertex).
    A neighbour closer than 1e-9 m to P gives no direction: the result is then zero.
    Guarantee: for straight motion over dt and static neighbours, no disk enters another.
    """
    p = as_vector2("point", point)
    u = as_vector2("u", u)
    rho = as_scalar("rho", rho, nonnegative=True)
    dt = as_scalar("dt", dt, positive=True)
    q, r = _others(others, radii)
    if q.shape[0] == 0:
        return u
    diff = q - p
    dist = np.linalg.norm(diff, axis=1)
    if np.any(dist < _COINCIDENT):
        return np.zeros(2)
    normals = diff / dist[:, None]
    bounds = np.maximum(dist - rho - r, 0.0) / dt
    speed = float(np.linalg.norm(u))
    keep = bounds < speed  # a bound >= |u| cannot be active: the projection is no longer than u
    return _project_onto_polygon(u, normals[keep], bounds[keep])


def _project_onto_polygon(u: np.ndarray, normals: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """Euclidean projection of u onto {v : normals @ v <= bounds}, bounds >= 0 (contains 0)."""
    tol = 1e-12 * max(1.0, float(np.linalg.norm(u)), float(bounds.max(initial=0.0)))

    def feasible(v: np.ndarray) -> bool:
        return bool(np.all(normals @ v <= bounds + tol))

    if feasible(u):
        return u
    best, best_d = np.zeros(2), float(np.linalg.norm(u))
    m = normals.shape[0]
    for j in range(m):
        v = u - (normals[j] @ u - bounds[j]) * normals[j]
        d = float(np.linalg.norm(v - u))
        if d < best_d and feasible(v):
            best, best_d = v, d
    for j in range(m):
        for k in range(j + 1, m):
            mat = np.stack([normals[j], normals[k]])
            det = mat[0, 0] * mat[1, 1] - mat[0, 1] * mat[1, 0]
            if abs(det) < 1e-12:
                continue
            v = np.linalg.solve(mat, np.array([bounds[j], bounds[k]]))
            d = float(np.linalg.norm(v - u))
            if d < best_d and feasible(v):
                best, best_d = v, d
    return best


@dataclass(frozen=True)
class Command:
    """A unicycle command and what it does to P.

    v (m/s), omega (rad/s); point_velocity: the commanded velocity of P after guard and saturation
    (m/s), i.e. what `measurement_from_command` needs; scale: the saturation factor in (0, 1];
    guarded: whether the collision guard changed the velocity of P.
    """

    v: float
    omega: float
    point_velocity: tuple[float, float]
    scale: float
    guarded: bool


def unicycle_command(
    pose,
    target,
    dt: float,
    params: ControlParams = ControlParams(),
    others=None,
    radii=None,
) -> Command:
    """Command for pose (x, y, th) toward target (m) over a control step dt (s) (eqs. 9, 14-15).

    target: the cell centroid, or for an empty cell / undefined centroid the nearest point of the
    cell or the current P (giving a zero command); NaN raises ValueError. others, radii: disks of
    the other robots for `collision_guard` (omit both for no guard).
    """
    if not isinstance(params, ControlParams):
        raise ValueError(f"params: expected ControlParams, got {type(params).__name__}")
    p_pose = _pose(pose)
    th = float(p_pose[2])
    p = offset_point(p_pose, params.l)
    u = coverage_velocity(p, target, params.kp)
    dt = as_scalar("dt", dt, positive=True)
    ug = collision_guard(p, u, others, radii, params.rho, dt)
    guarded = not np.array_equal(ug, u)
    v, omega = unicycle_from_point_velocity(ug, th, params.l)
    v, omega, scale = saturate(v, omega, params.v_max, params.omega_max)
    pv = point_velocity(v, omega, th, params.l)
    return Command(v=v, omega=omega, point_velocity=(float(pv[0]), float(pv[1])), scale=scale, guarded=guarded)
