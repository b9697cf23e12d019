"""Bounded localisation error: the pose an agent measures lies within its uncertainty radius r_i.

The guaranteed power Voronoi cells (eq. 1) are only correct if every true position lies inside the
uncertainty disk of radius r_i around the reported one, so the error model must be bounded, not
Gaussian. It must also be smooth in time: agents difference measured positions to get the velocity
of P for the estimator (eqs. 19-23), and a rough random walk at 20 Hz would add tenths of a m/s of
spurious velocity. Model, per robot i and per axis (units m, s, rad):

- a latent smooth Gaussian process: white noise through two first-order low-pass stages of time
  constant ``tau_s`` each (z1' = -z1/tau + noise, z2' = (z1 - z2)/tau), i.e. a once-differentiable
  drift like odometry error. Its linear SDE is sampled EXACTLY for any step ``dt`` (transition
  matrix and noise covariance in closed form, :func:`smooth_ou_transition`), started from its
  stationary law, so the statistics depend neither on the step size nor on time. The output
  ``z = spread sqrt(2) z2`` has stationary standard deviation ``spread``;
- the position error is z = (z_x, z_y) squashed radially into the open disk:
  ``e_i = r_i z / sqrt(1 + |z|^2)``, hence ``|e_i| < r_i`` always. With ``spread = 1`` the typical
  error is about 0.7 r_i and its rate of change about r_i / (2 tau_s);
- optionally a heading error: a third such latent process squashed the same way,
  ``e_th = b z_th / sqrt(1 + z_th^2)`` with ``b = heading_bound`` (rad, default 0: exact heading).

Sampling grid (``grid_s``): the latent process is drawn at the times k * grid_s only and
interpolated linearly in between (the squash keeps the result inside the disk). The error a robot
sees at time t is then the same whoever samples it and at what rate: the lockstep world (one step
per control period, grid_s = its period) and the world process (poses at three times that rate)
see one realisation of the noise, so their runs can be compared robot by robot. Without a grid,
every ``advance`` is one exact step of its own length.

Without drift (``drift=False``, ``[localisation] drift = false``) the error drawn at t = 0 is kept
for the whole run: each measured point is its true point plus a constant offset of norm < r_i.

Randomness: robot i has its own ``numpy.random.Generator`` seeded by ``SeedSequence([seed, TAG,
id_i])``, so its error sequence depends only on the seed, its id and its sequence of steps, not on
the rest of the fleet, and no other subsystem shares its stream.
"""

from __future__ import annotations

import math

import numpy as np

from swarm.kernels import njit
from swarm.mission.scenario import DEFAULT_TAU_S

STREAM_TAG = 0x4C4F43
"""Constant mixed into the seed so localisation draws a stream of its own ("LOC")."""

_BLOCK = 256  # steps of normal draws buffered per robot at a time (3 axes x 2 stages per step)

# Cholesky factor of the stationary covariance [[1, 1/2], [1/2, 1/2]] of (z1, z2) at unit intensity.
_STATIONARY_CHOL = np.array([[1.0, 0.0], [0.5, 0.5]])


def smooth_ou_transition(dt: float, tau_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact step of the two-stage latent process over ``dt`` s: ``(Phi, C)`` with ``s' = Phi s + C xi``.

    For z1' = -z1/tau + sqrt(2/tau) w, z2' = (z1 - z2)/tau (stationary variances 1 and 1/2):
    ``Phi = exp(-h) [[1, 0], [h, 1]]`` with h = dt/tau, and ``C`` is the Cholesky factor of the
    step's noise covariance ``[[P1, P2/2], [P2/2, P3/2]]`` with ``Pk = P(k, 2h)`` the regularised
    lower incomplete gamma function (accurate for small h, where P3 ~ (2h)^3 / 6).
    """
    # Imported here: agent processes import this module (through the scenario), never this.
    from scipy.special import gammainc

    h = dt / tau_s
    decay = math.exp(-h)
    phi = decay * np.array([[1.0, 0.0], [h, 1.0]])
    p1, p2, p3 = (float(gammainc(k, 2.0 * h)) for k in (1, 2, 3))
    q11, q12, q22 = p1, 0.5 * p2, 0.5 * p3
    if q11 <= 0.0:
        return phi, np.zeros((2, 2))
    c11 = math.sqrt(q11)
    c21 = q12 / c11
    c22 = math.sqrt(max(0.0, q22 - c21 * c21))
    return phi, np.array([[c11, 0.0], [c21, c22]])


def squash_to_disk(z, radius) -> np.ndarray:
    """Map latent vectors ``(..., 2)`` into the open disk of ``radius`` (m): ``r z / sqrt(1 + |z|^2)``."""
    z = np.asarray(z, dtype=float)
    r = np.asarray(radius, dtype=float)
    scale = r / np.sqrt(1.0 + np.einsum("...i,...i->...", z, z))
    return z * scale[..., None]


@njit(cache=True)
def _errors_kernel(s, radii, gain, heading_bound, pos_out, head_out):
    """Per robot: the position error `squash_to_disk` of the latent z = gain s[:, :2, 1] and the
    heading error heading_bound z_th / sqrt(1 + z_th^2), with the operations of the array code."""
    for i in range(s.shape[0]):
        z0, z1, zt = gain * s[i, 0, 1], gain * s[i, 1, 1], gain * s[i, 2, 1]
        scale = radii[i] / math.sqrt(1.0 + (z0 * z0 + z1 * z1))
        pos_out[i, 0] = z0 * scale
        pos_out[i, 1] = z1 * scale
        head_out[i] = heading_bound * zt / math.sqrt(1.0 + zt * zt)


@njit(cache=True)
def _measure_kernel(poses, s, radii, gain, heading_bound, out):
    """`LocalisationNoise.measure` on a validated (n, 3) array: truth plus error, heading wrapped."""
    pos = np.empty((s.shape[0], 2))
    head = np.empty(s.shape[0])
    _errors_kernel(s, radii, gain, heading_bound, pos, head)
    two_pi = 2.0 * np.pi
    for i in range(s.shape[0]):
        out[i, 0] = poses[i, 0] + pos[i, 0]
        out[i, 1] = poses[i, 1] + pos[i, 1]
        out[i, 2] = (poses[i, 2] + head[i] + np.pi) % two_pi - np.pi


class LocalisationNoise:
    """The noise model of the bounded localisation error of n robots: seeded, deterministic (see the
    module docstring)."""

    def __init__(
        self,
        radii,
        seed: int,
        *,
        ids=None,
        tau_s: float = DEFAULT_TAU_S,
        spread: float = 1.0,
        heading_bound: float = 0.0,
        grid_s: float | None = None,
        drift: bool = True,
    ) -> None:
        r = np.array(radii, dtype=float).reshape(-1)
        if not np.all(np.isfinite(r)) or np.any(r < 0.0):
            raise ValueError("radii: must be finite and >= 0")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed: must be an integer >= 0, got {seed!r}")
        ids = list(range(len(r))) if ids is None else [int(i) for i in ids]
        if len(ids) != len(r):
            raise ValueError(f"ids: expected {len(r)} ids, got {len(ids)}")
        if len(set(ids)) != len(ids) or any(i < 0 for i in ids):
            raise ValueError("ids: must be distinct integers >= 0")
        for name, value in (("tau_s", tau_s), ("spread", spread)):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}: must be finite and > 0, got {value!r}")
        if not (math.isfinite(heading_bound) and 0.0 <= heading_bound <= math.pi):
            raise ValueError(f"heading_bound: must be in [0, pi], got {heading_bound!r}")
        if grid_s is not None and not (math.isfinite(grid_s) and grid_s > 0.0):
            raise ValueError(f"grid_s: must be finite and > 0, got {grid_s!r}")
        self.tau_s = float(tau_s)
        self.spread = float(spread)
        self.heading_bound = float(heading_bound)
        self._radii = r
        self._radii.setflags(write=False)
        self._kernel_radii = np.array(r, order="C")  # private writable copy: one compiled kernel layout
        self._rngs = [np.random.default_rng(np.random.SeedSequence([int(seed), STREAM_TAG, i])) for i in ids]
        self._buffer = np.empty((len(r), _BLOCK, 3, 2))
        self._cursor = _BLOCK
        # latent state (n, axis: x, y, heading; stage: z1, z2), unit intensity
        self._s = self._draw() @ _STATIONARY_CHOL.T
        self._time = 0.0
        self._step_cache: tuple[float, np.ndarray, np.ndarray] = (math.nan, np.eye(2), np.zeros((2, 2)))
        self.grid_s = None if grid_s is None else float(grid_s)
        #: False: ``advance`` moves the time only, the error stays the one drawn at t = 0.
        self.drift = bool(drift)
        if self.grid_s is not None:
            # Latent states at the grid points k and k + 1 around the current time; _s is the
            # interpolated state at _time.
            self._grid_k = 0
            self._s_lo = self._s
            self._s_hi = self._exact_step(self._s_lo, self.grid_s)

    def _draw(self) -> np.ndarray:
        """Next standard normals per robot ``(n, 3, 2)``: (x, y, heading) x (stage 1, stage 2)."""
        if self._cursor == _BLOCK:
            for k, rng in enumerate(self._rngs):
                self._buffer[k] = rng.standard_normal((_BLOCK, 3, 2))
            self._cursor = 0
        out = self._buffer[:, self._cursor].copy()
        self._cursor += 1
        return out

    @property
    def _z(self) -> np.ndarray:
        """Latent outputs ``(n, 3)`` with stationary standard deviation ``spread``."""
        return self.spread * math.sqrt(2.0) * self._s[:, :, 1]

    @property
    def n(self) -> int:
        """Number of robots."""
        return len(self._radii)

    @property
    def radii(self) -> np.ndarray:
        """Uncertainty radii r_i ``(n,)`` (m, read-only)."""
        return self._radii

    @property
    def time(self) -> float:
        """Time the error process has been advanced by (s)."""
        return self._time

    def _exact_step(self, s: np.ndarray, dt: float) -> np.ndarray:
        """The latent state ``dt`` s after ``s`` (one set of draws per robot)."""
        if self._step_cache[0] != dt:
            self._step_cache = (dt, *smooth_ou_transition(dt, self.tau_s))
        _, phi, chol = self._step_cache
        return s @ phi.T + self._draw() @ chol.T

    def advance(self, dt: float) -> None:
        """Evolve the error by ``dt`` seconds: one exact step of ``dt`` without a grid; with
        one, the grid steps passed and the interpolation at the new time."""
        dt = float(dt)
        if not (math.isfinite(dt) and dt >= 0.0):
            raise ValueError(f"dt: must be finite and >= 0, got {dt!r}")
        self._time += dt
        if not self.drift:
            return
        if self.grid_s is None:
            self._s = self._exact_step(self._s, dt)
            return
        g = self.grid_s
        tol = 1e-9 * g  # a time that sums steps of exactly grid_s lands on the grid point
        while self._time >= (self._grid_k + 1) * g - tol:
            self._grid_k += 1
            self._s_lo = self._s_hi
            self._s_hi = self._exact_step(self._s_lo, g)
        w = (self._time - self._grid_k * g) / g
        self._s = self._s_lo if w <= 1e-9 else self._s_lo + w * (self._s_hi - self._s_lo)

    def _errors(self) -> tuple[np.ndarray, np.ndarray]:
        pos = np.empty((self.n, 2))
        head = np.empty(self.n)
        _errors_kernel(self._s, self._kernel_radii, self.spread * math.sqrt(2.0), self.heading_bound, pos, head)
        return pos, head

    @property
    def position_error(self) -> np.ndarray:
        """Current position errors ``(n, 2)`` (m); each has norm < r_i."""
        return self._errors()[0]

    @property
    def heading_error(self) -> np.ndarray:
        """Current heading errors ``(n,)`` (rad); each has magnitude < heading_bound."""
        return self._errors()[1]

    def measure(self, true_poses) -> np.ndarray:
        """The poses reported to the agents ``(n, 3)``: truth plus the current error (heading wrapped)."""
        p = np.array(true_poses, dtype=float, order="C")
        if p.shape != (self.n, 3):
            raise ValueError(f"true_poses: expected shape ({self.n}, 3), got {p.shape}")
        _measure_kernel(p, self._s, self._kernel_radii, self.spread * math.sqrt(2.0), self.heading_bound, p)
        return p
