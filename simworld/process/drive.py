"""The simulated drive layer of every robot, without I/O: commands in, physics, poses out.

``WorldNode.tick(t, commands)`` takes the command messages that arrived (raw key, payload,
delivery time), validates them, applies the command watchdog (a robot whose newest command is
older than ``command_timeout_s`` on both the clock and the world's own time is driven with
(0, 0): "a robot that loses its commands must stop"; see ``tick``), integrates the unicycles for one sensor period
(``simworld.world.dynamics.World``) and returns each robot's measured pose
(``simworld.world.localisation``), ready to publish. Same physics and error model as the
lockstep world.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from simworld.world.kobuki import make_world
from simworld.world.localisation import LocalisationNoise
from swarm import keys, wire
from swarm.mission.scenario import Scenario
from swarm.ratelog import RejectionLog

log = logging.getLogger(__name__)


@dataclass
class DriveStats:
    """Counters per robot of the simulated drive layer."""

    commands: np.ndarray
    watchdog_stops: np.ndarray  # ticks in which the robot was stopped by the watchdog
    watchdog_events: np.ndarray  # times the watchdog fired (a running robot lost its commands)
    # ticks at which a robot held by the watchdog still moved after its drive's stopping time
    # (``stop_time``: 0 for the ideal drive, which stops at once; a Kobuki decelerates)
    moved_after_watchdog: np.ndarray
    max_speed: np.ndarray  # highest executed |v| (m/s)
    rejected: dict = field(default_factory=dict)


class WorldNode:
    """Every robot's simulated drive: ``tick`` once per sensor period ``dt`` (s)."""

    def __init__(self, sc: Scenario, fleet: str, dt: float, epoch_ns: int, wall_clock,
                 keep_feedback: bool = False) -> None:
        self.sc = sc
        self.fleet = keys.check_fleet(fleet)
        self.dt = float(dt)
        self.ids = [int(i) for i in sc.ids()]
        self.index = {rid: k for k, rid in enumerate(self.ids)}
        # the [sensing] table's drive and sensors (keep_feedback: the packets go to real bridges)
        self.world = make_world(sc, keep_feedback)
        self.loc = LocalisationNoise(sc.radii(), sc.seed, ids=sc.ids(),
                                     tau_s=sc.localisation.tau_s, spread=sc.localisation.spread,
                                     heading_bound=sc.localisation.heading_bound_rad,
                                     grid_s=sc.dt, drift=sc.localisation.drift)
        self.radii = sc.radii()
        self.timeout = sc.drive.command_timeout_s
        n = len(self.ids)
        self.commands = np.zeros((n, 2))
        self.command_at = np.full(n, -math.inf)  # delivery, the clock's scenario time (s)
        self.taken_at = np.full(n, -math.inf)  # the world's time when a tick took it (s)
        self.command_seq = np.full(n, -1, dtype=np.int64)  # seq of each robot's newest command
        self.applied_seq = np.full(n, -1, dtype=np.int64)  # seq executed over the last tick
        self._holding = np.zeros(n, dtype=bool)
        self._stopped_by = np.zeros(n)  # world time (s) by which a held robot must be still
        self.seq = wire.SequenceFilter(stale_s=self.timeout)
        self.rejections = RejectionLog(log)
        self.stats = DriveStats(np.zeros(n, int), np.zeros(n, int), np.zeros(n, int),
                                np.zeros(n, int), np.zeros(n))
        self._headers = {rid: wire.Sequencer(rid, epoch_ns, wall_clock) for rid in self.ids}
        self._wall_clock = wall_clock
        self._pose_keys = {rid: keys.topic(fleet, rid, "pose") for rid in self.ids}
        self.t = 0.0

    def screen(self, key: str, payload) -> wire.Cmd | None:
        """The validated command of a received sample, or None (rejection counted). Used as
        the command inbox's screen, so garbage never supersedes a genuine command."""
        if isinstance(payload, wire.Cmd):
            return payload
        try:
            return wire.decode_sample(key, payload, self.fleet, "cmd", self._wall_clock(),
                                      self.index)
        except wire.WireError as exc:
            self.rejections.reject(exc.reason, f"on {key[:80]}: {exc}")
            return None
        except Exception as exc:  # a bug, never a sender's doing: counted, not raised
            self.rejections.reject("internal", f"on {key[:80]}: {type(exc).__name__}: {exc}")
            return None

    def ingest(self, items: Iterable[tuple[str, bytes, float]], t: float | None = None) -> None:
        """Validate command messages and keep each robot's newest, with its delivery time (the
        clock's scenario time) and ``t``, the world's own time (s) at which a tick took it
        (default: the delivery time). The watchdog (``tick``) reads both."""
        for key, payload, at in items:
            msg = self.screen(key, payload)
            if msg is None:
                continue
            if not self.seq.accept(msg, at):
                self.rejections.reject("replay", f"cmd of robot {msg.header.id}")
                continue
            k = self.index[msg.header.id]
            self.commands[k] = (msg.v, msg.omega)
            self.command_at[k] = at
            self.taken_at[k] = at if t is None else t
            self.command_seq[k] = msg.header.seq
            self.stats.commands[k] += 1

    def measured(self) -> np.ndarray:
        """Measured poses now (n, 3): the truth with the localisation error."""
        return self.loc.measure(self.world.poses)

    def pose_messages(self, measured: np.ndarray) -> list[tuple[str, bytes]]:
        """One Pose per robot: measured pose, measured twist (the executed one with ideal
        sensing, the odometry's with a Kobuki model), radius, stamp t."""
        out = []
        ex = self.world.measured_twist
        for k, rid in enumerate(self.ids):
            x, y, th = (float(v) for v in measured[k])
            msg = wire.Pose(self._headers[rid].next(), x, y, th, float(ex[k, 0]),
                            float(ex[k, 1]), float(self.radii[k]), float(self.t),
                            int(self.applied_seq[k]))
            out.append((self._pose_keys[rid], wire.encode(msg)))
        return out

    def fix_messages(self, measured: np.ndarray) -> list[tuple[str, bytes]]:
        """One position Fix per robot (a rehearsal's bridges take them, as from motion
        capture): the measured pose (m, m, rad) and the robot's radius r_i (m)."""
        out = []
        for k, rid in enumerate(self.ids):
            x, y, th = (float(v) for v in measured[k])
            msg = wire.Fix(self._headers[rid].next(), x, y, th, float(self.radii[k]))
            out.append((keys.topic(self.fleet, rid, "fix"), wire.encode(msg)))
        return out

    def tick(self, t: float, items: Iterable[tuple[str, bytes, float]] = (),
             now: float | None = None) -> np.ndarray:
        """Apply the commands valid at ``t`` (the world's time, s) for one period; returns the
        commands applied. ``now``: the clock's scenario time (s; default ``t``), which runs
        ahead of ``t`` when the world has fallen behind the wall clock.

        The watchdog drives a robot with (0, 0) once its newest command is older than
        ``command_timeout_s`` on both clocks: delivered that long before ``now`` (no command
        is coming: the agent is gone or frozen) and taken that long before ``t`` (the world
        has moved the robot that long on it). Aged as ``t`` less the delivery time, a starved
        world 45 s behind drove every robot on its last command for the 26 s of world time it
        simulated after the agents had stopped (one left the workspace); aged on the world's
        time alone, a world catching up after a stall runs faster than the commands come and
        stops live robots."""
        self.ingest(items, t)
        now = t if now is None else now
        stale = ((now - self.command_at) > self.timeout) & ((t - self.taken_at) > self.timeout)
        onset = stale & ~self._holding
        self.stats.watchdog_events += onset & np.isfinite(self.command_at)  # it fired
        if onset.any():
            self._stopped_by = np.where(onset, t + self.world.stop_time(self.world.executed),
                                        self._stopped_by)
        self._holding = stale
        applied = np.where(stale[:, None], 0.0, self.commands)
        self.applied_seq = np.where(stale, -2, self.command_seq)  # -2: held by the watchdog
        self.stats.watchdog_stops += stale
        self.world.step(applied, self.dt)
        self.loc.advance(self.dt)
        ex = self.world.executed
        tol_v, tol_w = self.world.STOP_TOLERANCE
        moving = (np.abs(ex[:, 0]) > tol_v) | (np.abs(ex[:, 1]) > tol_w)
        self.stats.moved_after_watchdog += stale & (t + self.dt > self._stopped_by) & moving
        self.stats.max_speed = np.maximum(self.stats.max_speed, np.abs(ex[:, 0]))
        self.t = t + self.dt
        return applied

    def drive(self, t: float, commands: np.ndarray) -> None:
        """The period from ``t`` (s) of the bases executing ``commands`` ``(n, 2)`` (v m/s, omega rad/s) as
        given, with no watchdog here: the real bridges of a rehearsal hold it."""
        self.world.step(commands, self.dt)
        self.loc.advance(self.dt)
        ex = self.world.executed
        self.stats.max_speed = np.maximum(self.stats.max_speed, np.abs(ex[:, 0]))
        self.t = t + self.dt

    def status_values(self, k: int) -> dict[str, float | int]:
        """Counters of robot index ``k``'s drive for its status message."""
        s = self.stats
        vals: dict[str, float | int] = {
            "commands": int(s.commands[k]), "watchdog_stops": int(s.watchdog_stops[k]),
            "watchdog_events": int(s.watchdog_events[k]),
            "moved_after_watchdog": int(s.moved_after_watchdog[k]),
            "max_speed": float(s.max_speed[k]), "rejected": self.rejections.total,
            "t": float(self.t)}
        return vals

    def status_messages(self) -> list[tuple[str, bytes]]:
        """Status (role "drive") of every robot's simulated drive."""
        return [(keys.topic(self.fleet, rid, "drive_status"),
                 wire.encode(wire.Status(self._headers[rid].next(), "drive",
                                         self.status_values(k))))
                for k, rid in enumerate(self.ids)]
