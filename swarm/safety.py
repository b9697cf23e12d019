"""The safety filter on P's velocity: robust, decentralised barrier certificates (pure).

The controlled point P (eq. 14) is a single integrator, P' = u, so a robot's safety is a small
quadratic programme in u alone (Wang, Ames and Egerstedt's barrier certificates, the Robotarium's):

    minimise |u - u_nom|^2  subject to  a_k . u <= b_k  for every row k,

where u_nom is the coverage law's velocity (eq. 9) saturated as eq. 14's limits would (direction
kept), and the rows are

* one per neighbour j, the decentralised half of the pair's barrier condition
  h_ij' >= -gain h_ij on h_ij = |P_i - P_j|^2 - D_ij^2 (h_ij' = 2 (P_i - P_j) . (u_i - u_j)):
  -2 (P_i - P_j) . u_i <= gain h_ij / 2, i.e. n_ij . u_i <= gain h_ij / (4 |P_j - P_i|), n_ij the
  unit vector from P_i to P_j. D_ij covers both bodies (2 rho, rho = l + r_robot), both
  uncertainty radii, the distance j may have moved since its state was stamped (age v_top, v_top
  the top speed of P), the bend of a unicycle's P path over one period and the direction error
  of a measured bearing (`pair_distance`), plus the configured margin, and in a fleet the step's
  own pose and command delays (`OwnDelay`, `with_delays`);
* one per workspace edge k (outward normal n_k, offset c_k, moved in by the own radius r_i):
  n_k . u <= gain h_k, h_k = c_k - n_k . P - rho - margin - bend;
* four velocity limits, |v| <= v_max and |omega| <= omega_max of eq. 14 at the current heading:
  |e . u| <= v_max, |e_perp . u| <= l omega_max (e = (cos th, sin th)).

A row whose h is negative (a believed overlap, after a measurement jump) asks P to move away, at
most v_escape (m/s). The guarantee, its assumptions (gain * period <= 1, the drive never faster
than commanded, neighbours running the same filter or standing still) and its derivation are in
docs/estimation-and-control.md ("Safety filter").

Solver: in 2-D the projection onto a polygon is u_nom itself, the projection onto one of its lines
or one of its vertices; `_nearest_feasible` tries them all (an exact active-set solve, no
iteration). `project` is the one place that chooses a solver (``SOLVER``); the compiled agent step
always runs the exact one, and bench/safety.py measures it against quadprog on the same problems.
An empty feasible set brakes (u = 0) and is reported (``BRAKED``).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any, TypeAlias

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .arrays import FloatMatrix, FloatVector
from .kernels import njit
from .wire import MAX_ACCEL_BOUND, MAX_SPEED_BOUND

#: The default barrier gain (1/s): h may shrink at most at rate gain * h. The guarantee needs
#: gain * period <= 1 (20 /s at the paper's 20 Hz); half of that leaves the coverage law room.
DEFAULT_GAIN = 10.0
#: The default extra clearance (m) kept between bodies and between a body and a wall.
DEFAULT_MARGIN = 0.01
#: The default acceleration (m/s^2) a robot commits to in its states (`SpeedCommitment`): its P's
#: commanded speed rises at most this fast after each state it publishes.
DEFAULT_ACCEL = 0.3

#: Filter outcomes (the status `_barrier_core` returns).
FREE, FILTERED, BRAKED = 0, 1, 2

_COINCIDENT = 1e-9  # m: closer than this the direction to a neighbour is undefined

#: The filter's constants (``safety_constants``): (enabled, gain 1/s, margin m, v_top m/s (the
#: top speed of P), bend m (the most P's path bends from a straight line in one period), and the
#: step's own delays (``with_delays``): spread m (how far the robot's own P may have moved since
#: its pose was measured, until this step's command applies) and delay s (how long after the
#: step that command applies)). Both delays are 0 in the lockstep world.
SafetyConstants: TypeAlias = tuple[bool, float, float, float, float, float, float]


@dataclass(frozen=True)
class SafetyParams:
    """The ``[safety]`` settings: enabled (the barrier filter; false: no safety layer at all),
    gain (1/s, > 0), margin (m, >= 0) and accel (m/s^2, > 0, at most ``MAX_ACCEL_BOUND``: the
    acceleration of P's commanded speed a fleet agent commits to in its states,
    `SpeedCommitment`; the lockstep world, where every state is of the same instant, makes no
    commitment)."""

    enabled: bool = True
    gain: float = DEFAULT_GAIN
    margin: float = DEFAULT_MARGIN
    accel: float = DEFAULT_ACCEL

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ValueError(f"enabled: expected true or false, got {self.enabled!r}")
        if not (isinstance(self.gain, (int, float)) and math.isfinite(self.gain)
                and self.gain > 0):
            raise ValueError(f"gain: must be > 0, got {self.gain!r}")
        if not (isinstance(self.margin, (int, float)) and math.isfinite(self.margin)
                and self.margin >= 0):
            raise ValueError(f"margin: must be >= 0, got {self.margin!r}")
        if not (isinstance(self.accel, (int, float)) and math.isfinite(self.accel)
                and 0 < self.accel <= MAX_ACCEL_BOUND):
            raise ValueError(f"accel: must be > 0 and <= {MAX_ACCEL_BOUND}, got {self.accel!r}")
        object.__setattr__(self, "gain", float(self.gain))
        object.__setattr__(self, "margin", float(self.margin))
        object.__setattr__(self, "accel", float(self.accel))


def top_speed(v_max: float, omega_max: float, l: float) -> float:
    """The top speed of P (m/s): |P'| = |(v, l omega)| <= hypot(v_max, l omega_max) (eq. 14)."""
    return math.hypot(v_max, l * omega_max)


def path_bend(v_max: float, omega_max: float, l: float, dt: float) -> float:
    """The most P's path departs from the straight line u dt over one period dt (s) (m): with
    (v, omega) held, P' = R(omega t) P'(0), so |P(dt) - P(0) - u dt| <= |u| omega dt^2 / 2."""
    return top_speed(v_max, omega_max, l) * omega_max * dt * dt / 2.0


def safety_constants(params: SafetyParams, v_max: float, omega_max: float, l: float,
                     dt: float) -> SafetyConstants:
    """The `SafetyConstants` of validated params for a robot with limits v_max (m/s), omega_max
    (rad/s) and offset l (m) at control period dt (s). A gain above 1 / dt acts as 1 / dt: the
    guarantee over one period needs gain dt <= 1."""
    return (params.enabled, min(params.gain, 1.0 / dt), params.margin,
            top_speed(v_max, omega_max, l), path_bend(v_max, omega_max, l, dt), 0.0, 0.0)


def with_delays(constants: SafetyConstants, spread: float, delay: float) -> SafetyConstants:
    """``constants`` for a step whose own P may lie up to ``spread`` (m) from the measured one
    when its command applies, ``delay`` (s) after the step (`OwnDelay`): every neighbour's
    sigma grows by 2 spread + v_top delay, every wall's slack shrinks by spread (the
    derivation in docs/estimation-and-control.md, "Delays")."""
    if not (math.isfinite(spread) and spread >= 0.0 and math.isfinite(delay) and delay >= 0.0):
        raise ValueError(f"delays: must be finite and >= 0, got {(spread, delay)!r}")
    enabled, gain, margin, v_top, bend = constants[:5]
    return (enabled, gain, margin, v_top, bend, float(spread), float(delay))


#: Command delays kept by `OwnDelay` (the largest of them is the delay used): 2 s at 20 Hz.
DELAY_WINDOW = 40


class OwnDelay:
    """A robot's own pose and command delays, from what its node saw (pure; agent clock, s).

    The node tells it every command it sends (``sent``: sequence number, time, P's commanded
    speed, m/s) and, for every pose, the command the drive executed it under and when the pose
    was measured (``applied``). A pose measured at t_p under command s, sent at t_s, bounds that
    command's delay by t_p - t_s: the drive had it by then. ``delays(now, t_p)`` gives, for a step
    at ``now`` on a pose measured at t_p:

    * delay (s): the largest command delay seen over the last `DELAY_WINDOW` poses, at most
      ``cap_s`` (0 before any is seen, or with a drive that names no command): how long after
      the step its command applies, while the previous ones keep running (a lost command makes
      the next one's delay longer);
    * spread (m): how far P may move from the measured point until then, speed (a + delay),
      a = now - t_p (at most ``cap_s``), speed the fastest command that can run in that time
      (those sent since t_p - delay - 2 periods): the drive never goes faster than commanded.

    Both are 0 when pose and command are delivered at once (the lockstep world).
    """

    def __init__(self, period_s: float, cap_s: float, history: int = 64) -> None:
        if not (math.isfinite(period_s) and period_s > 0 and math.isfinite(cap_s) and cap_s > 0):
            raise ValueError(f"period_s, cap_s: must be finite and > 0, got {period_s!r}, "
                             f"{cap_s!r}")
        self.period_s = float(period_s)
        self.cap_s = float(cap_s)
        self._sent: deque[tuple[int, float, float]] = deque(maxlen=int(history))
        self._delays: deque[float] = deque(maxlen=DELAY_WINDOW)

    def sent(self, seq: int, t: float, speed: float) -> None:
        """Command ``seq`` sent at ``t`` (s), P's commanded speed ``speed`` (m/s)."""
        if math.isfinite(t) and math.isfinite(speed):
            self._sent.append((int(seq), float(t), abs(float(speed))))

    def applied(self, seq: int, measured_at: float) -> None:
        """A pose measured at ``measured_at`` (s) was executed under command ``seq`` (-1: the
        drive does not say, -2: no command, held): a delay seen for a command of ours."""
        if seq < 0 or not math.isfinite(measured_at):
            return
        for s, t, _ in reversed(self._sent):
            if s == seq:
                self._delays.append(min(max(0.0, measured_at - t), self.cap_s))
                return

    def delay(self) -> float:
        """The command delay (s): the largest seen over the last `DELAY_WINDOW` poses."""
        return max(self._delays) if self._delays else 0.0

    def _fastest_since(self, since: float) -> float:
        """P's fastest commanded speed (m/s) of the commands sent since ``since`` (s) and of the
        newest one, which runs until the next one applies; 0 before any."""
        speed = max((v for _, t, v in self._sent if t >= since), default=0.0)
        if self._sent:
            speed = max(speed, self._sent[-1][2])
        return speed

    def delays(self, now: float, measured_at: float) -> tuple[float, float]:
        """(spread m, delay s) of a step at ``now`` on the pose measured at ``measured_at``."""
        delay = self.delay()
        age = min(max(0.0, now - measured_at), self.cap_s) if math.isfinite(measured_at) \
            else self.cap_s
        speed = self._fastest_since(now - age - delay - 2.0 * self.period_s)
        return speed * (age + delay), delay

    def running_speed(self, now: float) -> float:
        """The fastest speed of P (m/s) among the commands that can still run at or after
        ``now``: those sent since now - delay - 2 periods, and the newest (`SpeedCommitment`)."""
        return self._fastest_since(now - self.delay() - 2.0 * self.period_s)


def committed_travel(tau: float, speed: float, accel: float, v_top: float) -> float:
    """The farthest P travels (m) in ``tau`` s (>= 0) at a speed that starts at most ``speed``
    (m/s), rises at most at ``accel`` (m/s^2) and never exceeds ``v_top`` (m/s): the integral of
    min(v_top, speed + accel t) over [0, tau]. With speed >= v_top it is v_top tau."""
    tau = max(0.0, tau)
    s = min(speed, v_top)
    ramp = (v_top - s) / accel if accel > 0.0 else math.inf  # s until the top speed
    if tau <= ramp:
        return s * tau + 0.5 * accel * tau * tau
    return s * ramp + 0.5 * accel * ramp * ramp + v_top * (tau - ramp)


#: The slowest `delay_pace` asks for (m/s): a robot is never paced to a standstill.
PACE_FLOOR = 0.1
#: The share of its smallest gap a robot's own spread may take at the `delay_pace`.
PACE_SHARE = 0.5


def delay_pace(point: tuple[float, float], others: FloatMatrix, sigma: FloatVector, rho: float,
               margin: float, horizon: float) -> float:
    """The speed of P (m/s) at which the robot's own spread still fits its smallest gap: its
    spread s_i = w horizon (``horizon`` s: the pose age plus the command delay, `OwnDelay`)
    counts twice in every D_ij (`with_delays`), so at speed w the gap |P_j - P| - (2 rho +
    sigma_j + margin) (``others`` (n, 2) m, ``sigma`` (n,) m without the own spread) must hold
    2 w horizon. inf without delays or neighbours; never below `PACE_FLOOR`. A liveness rule,
    not part of the guarantee: a robot that outruns it widens its own D_ij and the filter holds
    it off; one that keeps to it can close in on the others, and the jam of a swap under
    latency clears."""
    if not horizon > 0 or len(others) == 0:
        return math.inf
    gap = np.hypot(others[:, 0] - point[0], others[:, 1] - point[1]) - (2 * rho + sigma + margin)
    return max(PACE_FLOOR, PACE_SHARE * float(gap.min()) / (2.0 * horizon))


class SpeedCommitment:
    """What a robot promises in its states, and the speed cap that keeps the promises (pure;
    agent clock, s).

    A state published at t_k carries (s_k, a): the robot's P moves at no more than
    s_k + a (t - t_k) at any t >= t_k. s_k is the fastest command that can still run then
    (`OwnDelay.running_speed`, this step's included); every later command is capped by
    ``cap(t)``, the smallest s_k + a (t - t_k) over the promises made, so a robot can always
    slow down at once and speeds up at most at a. A receiver then grows its disk of that robot
    by `committed_travel` instead of by the top speed (docs/estimation-and-control.md, "Speed
    commitments"). A promise stops binding once s_k + a (t - t_k) reaches v_top.
    """

    def __init__(self, accel: float, v_top: float) -> None:
        if not (math.isfinite(accel) and 0 < accel <= MAX_ACCEL_BOUND
                and math.isfinite(v_top) and v_top > 0):
            raise ValueError(f"accel, v_top: must be finite and > 0 (accel <= "
                             f"{MAX_ACCEL_BOUND}), got {accel!r}, {v_top!r}")
        self.accel = float(accel)
        self.v_top = float(v_top)
        self._made: deque[tuple[float, float]] = deque()

    def cap(self, now: float) -> float:
        """The fastest P may be commanded at ``now`` (m/s; inf before any promise)."""
        while self._made and self._made[0][1] + self.accel * (now - self._made[0][0]) \
                >= self.v_top:
            self._made.popleft()  # promises only loosen with time: one that stopped binding goes
        return max(0.0, min((s + self.accel * (now - t) for t, s in self._made),
                            default=math.inf))

    def commit(self, now: float, speed: float) -> tuple[float, float]:
        """The promise (speed m/s, accel m/s^2) of a state published at ``now`` whose fastest
        running command is ``speed`` (m/s)."""
        s = min(max(0.0, float(speed)), MAX_SPEED_BOUND) if math.isfinite(speed) \
            else MAX_SPEED_BOUND
        if s < self.v_top:
            self._made.append((float(now), s))
        return s, self.accel


# --------------------------------------------------------------------------- compiled cores


@njit(cache=True)
def _feasible(vx: float, vy: float, nx: FloatVector, ny: FloatVector, bounds: FloatVector, m: int,
              tol: float) -> bool:
    for j in range(m):
        if not nx[j] * vx + ny[j] * vy <= bounds[j] + tol:
            return False
    return True


@njit(cache=True, export=True)
def _nearest_feasible(ux: float, uy: float, nx: FloatVector, ny: FloatVector, bounds: FloatVector,
                      m: int, origin: bool) -> tuple[bool, float, float]:
    """(found, v): the Euclidean projection of u onto {v : n_j . v <= bounds_j, j < m}.

    Candidates: u itself if feasible, else the nearest feasible of the projections onto each
    constraint line and the vertices of pairs of lines (solved by LU with partial pivoting); in
    2-D the projection onto a non-empty polygon is one of them. ``origin``: 0 is known to be
    feasible (every bound >= 0) and is the candidate to beat. found is False if no candidate is
    feasible, i.e. the set is empty (up to the tolerance, 1e-12 relative).
    """
    speed = math.sqrt(ux * ux + uy * uy)
    bmax = 0.0
    for j in range(m):
        if abs(bounds[j]) > bmax:
            bmax = abs(bounds[j])
    tol = 1e-12 * max(1.0, speed, bmax)
    if _feasible(ux, uy, nx, ny, bounds, m, tol):
        return True, ux, uy
    found = origin
    bx, by, best_d = 0.0, 0.0, speed if origin else math.inf
    for j in range(m):
        t = (nx[j] * ux + ny[j] * uy) - bounds[j]
        vx = ux - t * nx[j]
        vy = uy - t * ny[j]
        ex, ey = vx - ux, vy - uy
        d = math.sqrt(ex * ex + ey * ey)
        if d < best_d and _feasible(vx, vy, nx, ny, bounds, m, tol):
            found, bx, by, best_d = True, vx, vy, d
    for j in range(m):
        for k in range(j + 1, m):
            a00, a01, a10, a11 = nx[j], ny[j], nx[k], ny[k]
            det = a00 * a11 - a01 * a10
            if abs(det) < 1e-12:
                continue
            b0, b1 = bounds[j], bounds[k]
            if abs(a10) > abs(a00):  # partial pivoting
                a00, a01, a10, a11, b0, b1 = a10, a11, a00, a01, b1, b0
            lf = a10 * (1.0 / a00)
            u11 = a11 - lf * a01
            vy = (b1 - lf * b0) / u11
            vx = (b0 - a01 * vy) / a00
            ex, ey = vx - ux, vy - uy
            d = math.sqrt(ex * ex + ey * ey)
            if d < best_d and _feasible(vx, vy, nx, ny, bounds, m, tol):
                found, bx, by, best_d = True, vx, vy, d
    return found, bx, by


@njit(cache=True)
def _covers(qx: float, qy: float, radius: float, vertices: FloatMatrix) -> bool:
    """Whether the disk (q, radius) contains every vertex of S, hence S (convex); False without
    vertices."""
    if vertices.shape[0] == 0:
        return False
    r2 = radius * radius
    for k in range(vertices.shape[0]):
        dx, dy = vertices[k, 0] - qx, vertices[k, 1] - qy
        if not dx * dx + dy * dy <= r2:
            return False
    return True


@njit(cache=True)
def _escape_direction(ux: float, uy: float, px: float, py: float,
                      edges: FloatMatrix) -> tuple[float, float]:
    """Unit direction to leave a neighbour that sits on P: along u (toward the target), else
    away from the nearest workspace edge, else +x."""
    s = math.hypot(ux, uy)
    if s > 0.0:
        return ux / s, uy / s
    best, ex, ey = math.inf, 1.0, 0.0
    for k in range(edges.shape[0]):
        room = edges[k, 2] - (edges[k, 0] * px + edges[k, 1] * py)
        if room < best:
            best, ex, ey = room, -edges[k, 0], -edges[k, 1]
    return ex, ey


@njit(cache=True)
def _pair_distance(sigma: float, dist: float, rho: float, margin: float, bend: float,
                   step: float) -> float:
    """D_ij (m) for a neighbour whose P lies within sigma (m) of where i believes it (both radii
    and age v_top), believed at distance dist (m): 2 rho + sigma + margin + 2 bend + 2 kappa, with
    kappa = min(2 sigma / dist, 2) step, the most a move of length step (v_top dt, m) gains along
    the true bearing over the believed one (|n - n_hat| <= 2 sigma / dist, and <= 2 for unit
    vectors: a neighbour believed on P keeps a finite D and its row)."""
    kappa = min(2.0 * sigma * step / max(dist, _COINCIDENT), 2.0 * step)
    return 2.0 * rho + sigma + margin + 2.0 * bend + 2.0 * kappa


@njit(cache=True, export=True)
def _barrier_rows(px: float, py: float, th: float, ux: float, uy: float, q: FloatMatrix,
                  sigma: FloatVector, edges: FloatMatrix, vertices: FloatMatrix, rho: float,
                  l: float, dt: float, v_max: float, omega_max: float, v_escape: float,
                  safety: SafetyConstants) -> tuple[FloatVector, FloatVector, FloatVector, int]:
    """The rows (n_x, n_y, bound) of the filter at P (m), heading th (rad), toward u (m/s) (the
    module docstring), and their number: neighbours (q (n, 2) their believed P, sigma (n,) how
    far from it they may be, m), then ``edges`` (already moved in by r_i), then the 4 limits."""
    _, gain, margin, v_top, bend, spread, delay = safety
    extra = 2.0 * spread + v_top * delay  # the step's own delays (``with_delays``)
    n = q.shape[0]
    n_w = edges.shape[0]
    size = n + n_w + 4
    nx = np.empty(size)
    ny = np.empty(size)
    bounds = np.empty(size)
    m = 0
    step = v_top * dt
    for j in range(n):
        dx, dy = q[j, 0] - px, q[j, 1] - py
        dist = math.sqrt(dx * dx + dy * dy)
        d_ij = _pair_distance(sigma[j] + extra, dist, rho, margin, bend, step)
        if _covers(q[j, 0], q[j, 1], d_ij - rho, vertices):
            continue  # no point of S is clear of this neighbour: it carries no information
        if dist < _COINCIDENT:  # no bearing: it counts as lying behind the escape direction
            ex, ey = _escape_direction(ux, uy, px, py, edges)
            nx[m], ny[m], bounds[m] = -ex, -ey, -v_escape
        else:
            h = (dist - d_ij) * (dist + d_ij)
            nx[m], ny[m] = dx / dist, dy / dist
            bounds[m] = max(gain * h / (4.0 * dist), -v_escape)
        m += 1
    for k in range(n_w):
        h = edges[k, 2] - (edges[k, 0] * px + edges[k, 1] * py) - rho - margin - bend - spread
        nx[m], ny[m] = edges[k, 0], edges[k, 1]
        bounds[m] = max(gain * h, -v_escape)
        m += 1
    c, s = math.cos(th), math.sin(th)
    w_max = l * omega_max
    for sign in (1.0, -1.0):
        nx[m], ny[m], bounds[m] = sign * c, sign * s, v_max
        nx[m + 1], ny[m + 1], bounds[m + 1] = -sign * s, sign * c, w_max
        m += 2
    return nx, ny, bounds, m


@njit(cache=True, export=True)
def _barrier_core(px: float, py: float, th: float, ux: float, uy: float, q: FloatMatrix,
                  sigma: FloatVector, edges: FloatMatrix, vertices: FloatMatrix, rho: float,
                  l: float, dt: float, v_max: float, omega_max: float, v_escape: float,
                  safety: SafetyConstants) -> tuple[float, float, int]:
    """(v m/s, status): the velocity of P nearest u_nom = u (already within the limits) that
    meets every row of `_barrier_rows`; status `FREE` (u itself), `FILTERED`, or `BRAKED` (no
    velocity meets them all: v = 0). Arguments unchecked (see `barrier_filter`)."""
    nx, ny, bounds, m = _barrier_rows(px, py, th, ux, uy, q, sigma, edges, vertices, rho, l, dt,
                                      v_max, omega_max, v_escape, safety)
    origin = True
    for j in range(m):
        origin = origin and bounds[j] >= 0.0
    found, vx, vy = _nearest_feasible(ux, uy, nx, ny, bounds, m, origin)
    if not found:
        return 0.0, 0.0, BRAKED
    return vx, vy, FREE if (vx == ux and vy == uy) else FILTERED


@njit(cache=True)
def _in_rings(qx: float, qy: float, ax: FloatVector, ay: FloatVector, bx: FloatVector,
              by: FloatVector) -> bool:
    """Even-odd test of q against the closed rings whose edges are (a, b): inside an obstacle."""
    odd = False
    for e in range(ax.shape[0]):
        if (ay[e] > qy) != (by[e] > qy):
            if ax[e] + (qy - ay[e]) * (bx[e] - ax[e]) / (by[e] - ay[e]) > qx:
                odd = not odd
    return odd


@njit(cache=True, export=True)
def _obstacle_rows(px: float, py: float, ax: FloatVector, ay: FloatVector, bx: FloatVector,
                   by: FloatVector, reach: float) -> FloatMatrix:
    """Obstacle edges as wall rows (n_x, n_y, offset, 0), the layout of ``Workspace.edge_rows``
    that ``_barrier_rows`` (and the collision guard) take: for each edge (a, b) of the obstacles'
    rings within ``reach`` (m) of P, the half-plane through its nearest point c to P with normal
    n = (c - P) / |c - P|, so that the row's slack is h = |c - P| - (rho + margin + bend + r_i).

    The distance to a segment is convex in P, so d(P + delta) >= d(P) - n . delta for every
    delta: the row bounds the true distance after the step exactly, as for a wall of S (no
    second-order term). Edges farther than ``reach`` give rows that the velocity limits already
    imply (take reach >= rho + r_i + margin + bend + v_top / gain). A P inside an obstacle (a
    measurement jump) gets one row only, from its nearest edge, with the normal reversed: P is
    then asked out toward that edge (h < 0: at up to v_escape)."""
    n_e = ax.shape[0]
    rows = np.zeros((n_e, 4))
    inside = _in_rings(px, py, ax, ay, bx, by)
    m = 0
    best, k_best = math.inf, -1
    for e in range(n_e):
        ex, ey = bx[e] - ax[e], by[e] - ay[e]
        ll = ex * ex + ey * ey
        t = ((px - ax[e]) * ex + (py - ay[e]) * ey) / ll if ll > 0.0 else 0.0
        t = min(1.0, max(0.0, t))
        cx, cy = ax[e] + t * ex, ay[e] + t * ey
        dx, dy = cx - px, cy - py
        d = math.sqrt(dx * dx + dy * dy)
        if d < best:
            best, k_best = d, e
        if inside or d >= reach:
            continue
        if d > _COINCIDENT:
            nx, ny = dx / d, dy / d
        else:  # P on the edge: the normal into the obstacle
            ln = math.sqrt(ll) if ll > 0.0 else 1.0
            nx, ny = ey / ln, -ex / ln
            if not _in_rings(px + 1e-6 * nx, py + 1e-6 * ny, ax, ay, bx, by):
                nx, ny = -nx, -ny
        rows[m, 0], rows[m, 1], rows[m, 2] = nx, ny, nx * cx + ny * cy
        m += 1
    if inside and k_best >= 0:
        e = k_best
        ex, ey = bx[e] - ax[e], by[e] - ay[e]
        ll = ex * ex + ey * ey
        t = ((px - ax[e]) * ex + (py - ay[e]) * ey) / ll if ll > 0.0 else 0.0
        t = min(1.0, max(0.0, t))
        cx, cy = ax[e] + t * ex, ay[e] + t * ey
        d = max(best, _COINCIDENT)
        nx, ny = (px - cx) / d, (py - cy) / d
        rows[0, 0], rows[0, 1], rows[0, 2] = nx, ny, nx * cx + ny * cy
        m = 1
    return rows[:m].copy()


# --------------------------------------------------------------------------- public, checked


def _finite(name: str, value: ArrayLike, shape: tuple[int, ...] | None = None
            ) -> NDArray[np.float64]:
    try:
        a = np.array(value, dtype=float, order="C")
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected numbers, got {value!r}") from None
    if shape is not None and a.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: contains NaN or infinite values")
    return a


@dataclass(frozen=True)
class FilterProblem:
    """One robot's filter problem, checked: P (m), heading (rad), the nominal velocity u (m/s),
    the neighbours' believed points (n, 2) (m) and spreads sigma (n,) (m, see `_pair_distance`),
    the workspace's edge rows moved in by r_i and its vertices, and the constants."""

    point: tuple[float, float]
    heading: float
    u: tuple[float, float]
    others: FloatMatrix
    sigma: FloatVector
    edges: FloatMatrix
    vertices: FloatMatrix
    rho: float
    l: float
    dt: float
    v_max: float
    omega_max: float
    v_escape: float
    safety: SafetyConstants

    def rows(self) -> tuple[FloatMatrix, FloatVector]:
        """The constraints A u <= b the filter enforces: A (m, 2), b (m,)."""
        nx, ny, b, m = _barrier_rows(self.point[0], self.point[1], self.heading, self.u[0],
                                     self.u[1], self.others, self.sigma, self.edges,
                                     self.vertices, self.rho, self.l, self.dt, self.v_max,
                                     self.omega_max, self.v_escape, self.safety)
        return np.column_stack([nx[:m], ny[:m]]), b[:m].copy()


def filter_problem(point: ArrayLike, heading: float, u: ArrayLike, others: ArrayLike,
                   sigma: ArrayLike, *, rho: float, l: float, dt: float, v_max: float,
                   omega_max: float, v_escape: float, params: SafetyParams = SafetyParams(),
                   edges: ArrayLike | None = None, vertices: ArrayLike | None = None
                   ) -> FilterProblem:
    """A checked `FilterProblem`: NaN or infinite input (a neighbour's point or spread, the
    robot's own state) raises ValueError naming it, before anything reaches the solver."""
    p = _finite("point", point, (2,))
    uu = _finite("u", u, (2,))
    th = float(_finite("heading", heading, ()))
    q = _finite("others", others).reshape(-1, 2) if np.size(others) else np.zeros((0, 2))
    sg = _finite("sigma", sigma).reshape(-1) if np.size(sigma) else np.zeros(0)
    if len(sg) != len(q):
        raise ValueError(f"sigma: expected one per neighbour ({len(q)}), got {len(sg)}")
    if np.any(sg < 0):
        raise ValueError("sigma: must be >= 0")
    e = _finite("edges", edges).reshape(-1, 4) if edges is not None else np.zeros((0, 4))
    vt = _finite("vertices", vertices).reshape(-1, 2) if vertices is not None else np.zeros((0, 2))
    scalars = {"rho": rho, "l": l, "dt": dt, "v_max": v_max, "omega_max": omega_max,
               "v_escape": v_escape}
    for name, value in scalars.items():
        if not (math.isfinite(value) and value >= 0 and (value > 0 or name == "rho")):
            raise ValueError(f"{name}: must be finite and > 0, got {value!r}")
    if not isinstance(params, SafetyParams):
        raise ValueError(f"params: expected SafetyParams, got {type(params).__name__}")
    return FilterProblem((float(p[0]), float(p[1])), th, (float(uu[0]), float(uu[1])),
                         np.ascontiguousarray(q), np.ascontiguousarray(sg),
                         np.ascontiguousarray(e), np.ascontiguousarray(vt), float(rho), float(l),
                         float(dt), float(v_max), float(omega_max), float(v_escape),
                         safety_constants(params, v_max, omega_max, l, dt))


def barrier_filter(problem: FilterProblem) -> tuple[NDArray[np.float64], int]:
    """(v, status): the filtered velocity of P (m/s) and `FREE`, `FILTERED` or `BRAKED`, by the
    exact solver the agent runs. u must already lie within the velocity limits (the agent
    saturates it first); if it does not, the limit rows shorten it like any other row."""
    pr = problem
    vx, vy, status = _barrier_core(pr.point[0], pr.point[1], pr.heading, pr.u[0], pr.u[1],
                                   pr.others, pr.sigma, pr.edges, pr.vertices, pr.rho, pr.l,
                                   pr.dt, pr.v_max, pr.omega_max, pr.v_escape, pr.safety)
    return np.array([vx, vy]), int(status)


#: The solver of `project`: "exact" (the 2-D active-set solve the agent runs) or a solver name of
#: qpsolvers ("quadprog", "clarabel", "osqp", ...) for comparison (bench/safety.py).
SOLVER = "exact"


def project(u: ArrayLike, a: ArrayLike, b: ArrayLike, solver: str = SOLVER
            ) -> NDArray[np.float64] | None:
    """argmin |v - u|^2 subject to a v <= b (a (m, 2), b (m,)), or None if infeasible; the one
    place a solver is chosen (``SOLVER``)."""
    uu = _finite("u", u, (2,))
    aa = _finite("a", a).reshape(-1, 2)
    bb = _finite("b", b).reshape(-1)
    if solver == "exact":
        found, vx, vy = _nearest_feasible(float(uu[0]), float(uu[1]),
                                          np.ascontiguousarray(aa[:, 0]),
                                          np.ascontiguousarray(aa[:, 1]), bb, len(bb), False)
        return np.array([vx, vy]) if found else None
    import qpsolvers  # optional: the bench's comparison (pip install qpsolvers quadprog)

    x: Any = qpsolvers.solve_qp(np.eye(2), -uu, aa, bb, solver=solver)
    return None if x is None else np.asarray(x, dtype=float)
