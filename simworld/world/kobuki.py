"""Kobuki drive and sensors: motor lag, wheel encoders, gyro and the bridge's odometry.

:class:`KobukiWorld` is :class:`simworld.world.dynamics.World` with a Kobuki base under every
robot (parameters: :class:`swarm.mission.sensing.SensingSpec`); :func:`make_world` builds the one
a scenario's ``[sensing]`` table asks for, for the lockstep world and the world process alike.
Units m, s, rad unless stated.

Per physics sub-step of h seconds, for every robot:

1. the wheel-level twist the command asks for, ``target = actuate(pose, command, K)`` (the true
   gain and the speed limits, exactly as the ideal world);
2. the base's response: each wheel's speed follows its target through a first-order lag of time
   constant tau (exact over h), and the change of (v, omega) over h is bounded by the
   acceleration and deceleration limits (kobuki_core's AccelerationLimiter convention: increases
   of a signed velocity by ``accel h``, decreases by ``decel h``);
3. the pose integrated exactly along the arc of the new (v, omega) (``integrate_unicycle``);
4. what the sensors see of that motion: each wheel's encoder travel is its ground travel times
   ``1 + slip`` (slip: a first-order Gauss-Markov process per wheel, standard deviation
   ``slip_std``, correlation time ``slip_tau_s``, sampled exactly); the gyro's heading is the true
   heading plus a constant bias per robot and an angle random walk of density ``gyro_noise``.

Feedback packets: every ``1 / feedback_hz`` s on each robot's own clock (a phase drawn once per
robot, whole milliseconds, so the packets are not aligned with the control period), the encoder
counters (``floor(travel * 11724.41658)`` from a random 16-bit start, wrapped to 16 bits), the
firmware angle (0.01 deg, wrapped to +-180 deg) and the timestamp (ms, 16 bits) go through the
bridge's ``DiffDriveOdometry``, the code a real robot runs (``update_counts``, which its
``update`` runs on a packet's records; the ``bridge.kobuki.feedback`` records themselves are made
only for ``keep_feedback``). Travel and heading at a packet instant inside a sub-step are interpolated linearly
(exact: the twist is constant over the sub-step). The agent's measured twist
(:attr:`KobukiWorld.measured_twist`) is the odometry's (v, omega) of the latest packet, as the
bridge publishes it; the measured pose stays the localisation model's (an external fix bounded by
r_i), since raw odometry drifts without bound and would break the guarantee of eq. 1.

The physics of a control period runs as one compiled kernel over robots and sub-steps
(``_period_kernel``, the same arithmetic as ``actuate``, :func:`rate_limited_lag` and
``integrate_unicycle``); it returns the packet instants with their travel and heading. The
packets' counters, angles and stamps are then computed for all of them at once (numpy,
elementwise: the same integers as one by one), and each packet goes through its robot's
``DiffDriveOdometry`` in Python (:meth:`KobukiWorld._packets`).

A world process that hands the feedback to real bridges over ptys (``simworld fleet --drive
kobuki``) keeps the packets (``keep_feedback``; :meth:`KobukiWorld.take_feedback`) and, before
the run starts, streams a base standing still (:meth:`KobukiWorld.hold`).

Randomness: robot i draws from ``SeedSequence([seed, TAG, id_i])``, a stream of its own.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from bridge.kobuki.feedback import BasicSensorData, Inertial
from bridge.kobuki.kinematics import TICKS_PER_M, WHEELBASE_M
from bridge.kobuki.odometry import DiffDriveOdometry
from simworld.world.dynamics import (
    TrueState,
    World,
    _actuated_twist,
    _arc,
    checked_period,
    substep_count,
)
from swarm.control import offset_point
from swarm.kernels import njit
from swarm.mission.scenario import DEFAULT_PHYSICS_HZ, TURTLEBOT2_OMEGA_MAX, TURTLEBOT2_V_MAX, Scenario
from swarm.mission.sensing import SensingSpec

STREAM_TAG = 0x4B4F42
"""Constant mixed into the seed so the drive and sensors draw a stream of their own ("KOB")."""

_BLOCK = 512  # sub-steps of normal draws buffered per robot (2 wheels slip + 1 gyro each)


def encoder_ticks(start: ArrayLike, travel_m: ArrayLike) -> NDArray[np.int64]:
    """16-bit encoder counters after ``travel_m`` of wheel travel (m) from ``start`` ticks."""
    t = np.floor(np.asarray(travel_m, dtype=float) * TICKS_PER_M).astype(np.int64)
    return (np.asarray(start, dtype=np.int64) + t) & 0xFFFF


def firmware_angle_cdeg(heading_rad: float) -> int:
    """The gyro's heading (0.01 deg) as the firmware reports it, wrapped to [-18000, 18000)."""
    return int(firmware_angles_cdeg(np.array([float(heading_rad)]))[0])


def firmware_angles_cdeg(heading_rad: NDArray[np.float64]) -> NDArray[np.int64]:
    """:func:`firmware_angle_cdeg` of every heading (rad) of an array: ``round(degrees x 100)``
    (half to even, as Python's ``round``) wrapped to [-18000, 18000)."""
    cdeg = np.rint(np.degrees(np.asarray(heading_rad, dtype=float)) * 100.0).astype(np.int64)
    return (cdeg + 18000) % 36000 - 18000


def firmware_stamps_ms(t_s: NDArray[np.float64]) -> NDArray[np.int64]:
    """The 16-bit firmware timestamps (ms) of instants ``t_s`` (s): ``round(t 1000) & 0xFFFF``."""
    return np.rint(np.asarray(t_s, dtype=float) * 1000.0).astype(np.int64) & 0xFFFF


def rate_limited_lag(v: NDArray[np.float64], target: NDArray[np.float64], h: float, tau: float,
                     accel: float, decel: float) -> NDArray[np.float64]:
    """``v`` after h s of a first-order lag (time constant tau) toward ``target``, the change
    bounded by ``accel h`` when the signed value rises and ``decel h`` when it falls."""
    lagged = target if tau <= 0.0 else target + (v - target) * math.exp(-h / tau)
    return np.clip(lagged, v - decel * h, v + accel * h)


@njit(cache=True)
def _period_kernel(poses, vw, commands, gains, travel, gyro, slip, noise, next_sample, bias,
                   h, substeps, l, v_max, omega_max, tau, accel_v, decel_v, accel_w, decel_w,
                   slip_decay, slip_kick, walk, half_b, period, t0, ev_robot, ev_time,
                   ev_travel, ev_gyro):
    """One held command over ``substeps`` sub-steps of h s for every robot (the module
    docstring's steps 1-4, in place), recording each feedback instant that falls inside: robot,
    time, encoder travel (left, right) and gyro heading there. Returns the number of events."""
    n_ev = 0
    follow = 1.0 if tau <= 0.0 else 1.0 - math.exp(-h / tau)
    for i in range(poses.shape[0]):
        x, y, th = poses[i, 0], poses[i, 1], poses[i, 2]
        v, w = vw[i, 0], vw[i, 1]
        v_c, w_c = commands[i, 0], commands[i, 1]
        kx, ky = gains[i, 0], gains[i, 1]
        t = t0
        for k in range(substeps):
            # 1. the target twist: the gain per world axis on the command's P velocity, eq. 14
            # back, the speed limits (actuate)
            tv, tw = _actuated_twist(th, v_c, w_c, kx, ky, l, v_max, omega_max)
            # 2. lag, then the rate limits (rate_limited_lag)
            nv = v + (tv - v) * follow
            nw = w + (tw - w) * follow
            nv = min(max(nv, v - decel_v * h), v + accel_v * h)
            nw = min(max(nw, w - decel_w * h), w + accel_w * h)
            v, w = nv, nw
            # 4. the sensors over the sub-step
            dl = (v - half_b * w) * h * (1.0 + slip[i, 0])
            dr = (v + half_b * w) * h * (1.0 + slip[i, 1])
            dg = w * h + bias[i] * h + walk * noise[i, k, 2]
            end = t + h + 1e-9
            while next_sample[i] <= end:
                ts = next_sample[i]
                f = (ts - t) / h
                f = min(1.0, max(0.0, f))
                ev_robot[n_ev] = i
                ev_time[n_ev] = ts
                ev_travel[n_ev, 0] = travel[i, 0] + f * dl
                ev_travel[n_ev, 1] = travel[i, 1] + f * dr
                ev_gyro[n_ev] = gyro[i] + f * dg
                n_ev += 1
                next_sample[i] = ts + period
            travel[i, 0] += dl
            travel[i, 1] += dr
            gyro[i] += dg
            slip[i, 0] = slip[i, 0] * slip_decay + slip_kick * noise[i, k, 0]
            slip[i, 1] = slip[i, 1] * slip_decay + slip_kick * noise[i, k, 1]
            # 3. the exact arc (integrate_unicycle)
            x, y, th = _arc(x, y, th, v, w, h)
            t = t + h
        poses[i, 0], poses[i, 1], poses[i, 2] = x, y, th
        vw[i, 0], vw[i, 1] = v, w
    return n_ev


class KobukiWorld(TrueState):
    """n unicycles on Kobuki bases (see the module docstring): the ideal :class:`World`'s
    interface, plus the odometry's :attr:`measured_twist`."""

    def __init__(self, poses: ArrayLike, gains: ArrayLike, spec: SensingSpec, *, l: float,
                 seed: int, ids: ArrayLike | None = None, v_max: float = TURTLEBOT2_V_MAX,
                 omega_max: float = TURTLEBOT2_OMEGA_MAX,
                 physics_hz: float = DEFAULT_PHYSICS_HZ, keep_feedback: bool = False) -> None:
        if spec.is_ideal:
            raise ValueError("spec: the ideal preset is the plain World")
        # The ideal world validates the poses, gains and limits and holds the gain map.
        self._truth = World(poses, gains, l=l, v_max=v_max, omega_max=omega_max,
                            physics_hz=physics_hz)
        n = self._truth.n
        self.spec = spec
        self.l, self.v_max, self.omega_max = self._truth.l, self._truth.v_max, self._truth.omega_max
        self.physics_hz = self._truth.physics_hz
        self._poses = self._truth.poses
        self._gains = self._truth.gains
        self._kernel_gains = np.array(self._gains, order="C")
        self._vw = np.zeros((n, 2))          # executed (v, omega) now
        id_list = list(range(n)) if ids is None else [int(i) for i in np.asarray(ids).reshape(-1)]
        if len(id_list) != n:
            raise ValueError(f"ids: expected {n} ids, got {len(id_list)}")
        self._rngs = [np.random.default_rng(np.random.SeedSequence([int(seed), STREAM_TAG, i]))
                      for i in id_list]
        setup = np.array([rng.random(5) for rng in self._rngs]).reshape(n, 5)
        period_ms = 1000.0 / spec.feedback_hz
        self._phase_s = np.floor(setup[:, 0] * period_ms) / 1000.0
        self._enc_start = np.floor(setup[:, 1:3] * 65536.0).astype(np.int64)
        self._gyro_bias = math.radians(spec.gyro_bias_std) * _normal_from_uniform(setup[:, 3])
        self._angle0 = (setup[:, 4] * 2.0 - 1.0) * math.pi   # firmware angle at power on (rad)
        self._travel = np.zeros((n, 2))      # encoder travel of the left, right wheel (m)
        self._gyro = np.zeros(n)             # gyro heading change since the start (rad)
        self._slip = spec.slip_std * np.array([rng.standard_normal(2) for rng in self._rngs])
        self._buffer = np.empty((n, _BLOCK, 3))
        self._cursor = _BLOCK
        self._odometry = [DiffDriveOdometry(heading="gyro") for _ in range(n)]
        self._twist = np.zeros((n, 2))       # odometry's (v, omega) of the latest packet
        self._next_sample = self._phase_s.copy()
        self._time = 0.0
        self.packets = 0
        self.keep_feedback = keep_feedback
        self._feedback: list[tuple[int, BasicSensorData, Inertial]] = []

    # -- the World interface (n, time, poses, gains: ``TrueState``) -----------------------------
    @property
    def executed(self) -> np.ndarray:
        """Copy of the (v, omega) the base executes now ``(n, 2)`` (m/s, rad/s), the truth."""
        return self._vw.copy()

    @property
    def measured_twist(self) -> np.ndarray:
        """The twist the agent measures ``(n, 2)``: the odometry's (v, omega) of the latest
        feedback packet (0 before the second packet)."""
        return self._twist.copy()

    #: Speeds (m/s, rad/s) at or below which a base counts as stopped (the lag's tail decays
    #: exponentially and never reaches 0 exactly).
    STOP_TOLERANCE = (1e-3, 1e-2)

    def stop_time(self, vw: ArrayLike) -> np.ndarray:
        """Seconds a base running at ``vw`` ``(n, 2)`` (m/s, rad/s) needs, once commanded
        (0, 0), to be within :attr:`STOP_TOLERANCE`: the deceleration limit brings each speed
        down to about ``decel tau`` (``|v| / decel`` s at most), then the lag's tail decays as
        exp(-t / tau) and is within the tolerance after ln(decel tau / tol) < 7 lags at the
        presets' values; so ``max(|v| / decel_v, |omega| / decel_w) + 7 tau``."""
        a = np.abs(np.asarray(vw, dtype=float).reshape(-1, 2))
        sp = self.spec
        return np.maximum(a[:, 0] / sp.linear_decel, a[:, 1] / sp.angular_decel) \
            + 7.0 * sp.motor_tau_s

    def offset_points(self) -> np.ndarray:
        """True positions of the offset points P ``(n, 2)`` (m)."""
        return offset_point(self._poses, self.l)

    def odometry_poses(self) -> np.ndarray:
        """The bridges' odometry poses ``(n, 3)`` in their own frames (m, m, rad)."""
        return np.array([(o.x, o.y, o.theta) for o in self._odometry])

    def take_feedback(self) -> list[tuple[int, BasicSensorData, Inertial]]:
        """The feedback packets made since the last call, in time order: (robot index, Basic
        Sensor Data, Inertial with the executed angle rate); only with ``keep_feedback``."""
        out, self._feedback = self._feedback, []
        return out

    def hold(self, dt: float) -> None:
        """``dt`` s of the bases standing still before the run (no physics, no noise drawn): the
        clock and the feedback instants move on, the counters do not."""
        if not (math.isfinite(dt) and dt >= 0.0):
            raise ValueError(f"dt: must be finite and >= 0, got {dt!r}")
        end = self._time + dt
        robots, times = [], []
        for k in range(self.n):
            while self._next_sample[k] <= end + 1e-9:
                robots.append(k)
                times.append(float(self._next_sample[k]))
                self._next_sample[k] += self.spec.feedback_period_s
        at = np.array(robots, dtype=np.int64)
        self._packets(at, np.array(times), encoder_ticks(self._enc_start[at], self._travel[at]),
                      self._gyro[at])
        self._time = end

    # -- physics --------------------------------------------------------------------------------
    def _draw(self, substeps: int) -> np.ndarray:
        """The next ``substeps`` sub-steps' normal draws ``(n, substeps, 3)``: each robot's
        stream in blocks of ``_BLOCK`` sub-steps, refilled when one is used up."""
        out = np.empty((self.n, substeps, 3))
        done = 0
        while done < substeps:
            if self._cursor == _BLOCK:
                for k, rng in enumerate(self._rngs):
                    self._buffer[k] = rng.standard_normal((_BLOCK, 3))
                self._cursor = 0
            take = min(substeps - done, _BLOCK - self._cursor)
            out[:, done:done + take] = self._buffer[:, self._cursor:self._cursor + take]
            self._cursor += take
            done += take
        return out

    def step(self, commands: ArrayLike, dt: float) -> NDArray[np.float64]:
        """Hold ``commands`` ``(n, 2)`` of (v, omega) for ``dt`` s; return the new true poses."""
        c, dt = checked_period(commands, self.n, dt)
        c = np.array(c, order="C")
        if dt == 0.0:
            return self.poses
        substeps = substep_count(dt, self.physics_hz)
        h = dt / substeps
        sp = self.spec
        slip_decay = math.exp(-h / sp.slip_tau_s)
        slip_kick = sp.slip_std * math.sqrt(max(0.0, 1.0 - slip_decay * slip_decay))
        walk = math.radians(sp.gyro_noise) * math.sqrt(h)
        noise = self._draw(substeps)
        cap = self.n * (int(dt * sp.feedback_hz) + 2)
        ev_robot = np.empty(cap, dtype=np.int64)
        ev_time = np.empty(cap)
        ev_travel = np.empty((cap, 2))
        ev_gyro = np.empty(cap)
        n_ev = _period_kernel(self._poses, self._vw, c, self._kernel_gains, self._travel,
                              self._gyro, self._slip, noise, self._next_sample, self._gyro_bias,
                              h, substeps, self.l, self.v_max, self.omega_max, sp.motor_tau_s,
                              sp.linear_accel, sp.linear_decel, sp.angular_accel,
                              sp.angular_decel, slip_decay, slip_kick, walk, 0.5 * WHEELBASE_M,
                              sp.feedback_period_s, self._time, ev_robot, ev_time, ev_travel,
                              ev_gyro)
        order = np.argsort(ev_time[:n_ev], kind="stable")
        robots = ev_robot[order]
        self._packets(robots, ev_time[order], encoder_ticks(self._enc_start[robots],
                                                            ev_travel[order]), ev_gyro[order])
        self._time = self._time + substeps * h
        return self.poses

    def _packets(self, robots: NDArray[np.int64], times: NDArray[np.float64],
                 ticks: NDArray[np.int64], gyro: NDArray[np.float64]) -> None:
        """Feedback packets in order, through each robot's odometry: packet j is robot
        ``robots[j]``'s at time ``times[j]`` (s) with its encoder counters ``ticks[j]`` (left,
        right; ``encoder_ticks``) and gyro heading change ``gyro[j]`` (rad). The packets' numbers
        are computed for all at once (elementwise: the same values as one by one); the records
        (``BasicSensorData``, ``Inertial``) are made only for ``keep_feedback``."""
        angles = firmware_angles_cdeg(self._angle0[robots] + gyro).tolist()
        stamps = firmware_stamps_ms(times).tolist()
        odometry, twist = self._odometry, self._twist
        rows = robots.tolist()
        for k, stamp, (left, right), angle in zip(rows, stamps, ticks.tolist(), angles):
            odo = odometry[k]
            if not odo.update_counts(stamp, left, right, angle)[4]:  # not only a baseline
                twist[k, 0], twist[k, 1] = odo.v, odo.omega
            if self.keep_feedback:
                basic = BasicSensorData(timestamp_ms=stamp, left_encoder=left,
                                        right_encoder=right)
                rate = int(round(math.degrees(self._vw[k, 1]) * 100.0))
                self._feedback.append((k, basic,
                                       Inertial(angle, max(-0x8000, min(0x7FFF, rate)))))
        self.packets += len(rows)


def _normal_from_uniform(u: np.ndarray) -> np.ndarray:
    """Standard normal quantiles of uniforms in (0, 1) (bias draws from the setup uniforms)."""
    from scipy.special import ndtri

    return np.asarray(ndtri(np.clip(u, 1e-12, 1.0 - 1e-12)), dtype=float)


def make_world(sc: Scenario, keep_feedback: bool = False) -> World | KobukiWorld:
    """The world a scenario asks for: the ideal :class:`World` for ``sensing.preset = "ideal"``,
    else a :class:`KobukiWorld` with the scenario's sensing parameters (``keep_feedback``: see
    :class:`KobukiWorld`; it needs a Kobuki preset)."""
    pr = sc.params
    if sc.sensing.is_ideal:
        if keep_feedback:
            raise ValueError("keep_feedback: the ideal preset has no encoders; use a Kobuki one")
        return World(sc.poses(), sc.gains(), l=pr.l, v_max=pr.v_max, omega_max=pr.omega_max,
                     physics_hz=pr.physics_hz)
    return KobukiWorld(sc.poses(), sc.gains(), sc.sensing, l=pr.l, seed=sc.seed, ids=sc.ids(),
                       v_max=pr.v_max, omega_max=pr.omega_max, physics_hz=pr.physics_hz,
                       keep_feedback=keep_feedback)
