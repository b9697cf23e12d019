"""The emulated Kobukis of a rehearsal: one pty per robot, its wheels moved by the world's physics.

``simworld serve --drive kobuki`` (under ``simworld fleet --drive kobuki``) runs the real
``swarm-bridge kobuki`` process of every robot on a pty of this module. Each pty is the
``bridge.kobuki.emulator.KobukiEmulator`` of the bridge's own tests, in its driven mode: it
parses the bridge's commands with the bridge's resynchronising finder, answers RequestExtra and
GetControllerGain, and frames 20 ms feedback packets. What it reports is not its own unicycle
but the world's ``KobukiWorld`` (``simworld.world.kobuki``): the encoder counters, gyro angle and
firmware timestamp of each packet the world made, and the twist the base executes. Only the
motors and sensors are simulated; serial protocol, odometry and watchdog are the bridge's.

Per world tick (:meth:`KobukiPorts.exchange`): the packets the last physics step made (their
instants are now in the past) go out, each on its robot's pty; then every BaseControl that arrived
is taken, and the one in force becomes that robot's command (v m/s, omega rad/s) for the next
step. A base keeps its last BaseControl, as the real one may; stopping it is the bridge's job.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bridge.kobuki.emulator import KobukiEmulator
from bridge.kobuki.feedback import BasicSensorData, Inertial
from bridge.kobuki.kinematics import speed_radius_to_velocity
from bridge.kobuki.model import KobukiModel
from deploy.render import DEFAULT_R_MAX_M
from simworld.world.kobuki import KobukiWorld

R_MAX_M = DEFAULT_R_MAX_M
"""Cap (m) of the radius a rehearsal's bridges report, and the largest radius its agents and
recorder believe of a peer: what ``deploy render`` gives a deployment."""


class WorldBase(KobukiModel):
    """A ``KobukiModel`` whose counters are the world's: the emulator builds its packets from
    the fields set by :meth:`show` (one of ``KobukiWorld.take_feedback``'s packets) instead of
    integrating a unicycle of its own; a BaseControl is only stored (``command``)."""

    def __init__(self) -> None:
        super().__init__()
        self._basic = BasicSensorData()
        self._angle = 0
        self.command = (0.0, 0.0)  # (v m/s, omega rad/s) of the BaseControl in force
        self.base_controls = 0

    def set_command(self, speed_mm_s: int, radius_mm: int) -> None:
        """Store BaseControl (speed mm/s, radius mm) as the command in force."""
        self.speed_mm_s, self.radius_mm = speed_mm_s, radius_mm
        self.command = speed_radius_to_velocity(speed_mm_s, radius_mm)
        self.base_controls += 1

    def advance_to(self, t: float) -> None:
        """The world moves the base: nothing to integrate here."""

    def show(self, basic: BasicSensorData, inertial: Inertial, v: float) -> None:
        """The next packet reports these counters, this angle, and an executed twist with
        linear speed ``v`` (m/s) and the inertial's angle rate."""
        self._basic, self._angle = basic, inertial.angle_cdeg
        self.v, self.omega = v, math.radians(inertial.angle_rate_cdeg_s / 100.0)

    def encoders(self) -> tuple[int, int]:
        """The world's left and right encoder counters (16-bit)."""
        return self._basic.left_encoder, self._basic.right_encoder

    def timestamp_ms(self) -> int:
        """The world's firmware timestamp (ms, 16-bit)."""
        return self._basic.timestamp_ms

    def angle_cdeg(self) -> int:
        """The world's gyro heading (0.01 deg)."""
        return self._angle


@dataclass
class PortStats:
    """Counters of one robot's emulated Kobuki (for summary.json)."""

    base_controls: int
    packets_sent: int
    packets_unread: int
    packets_stalled: int
    command_problems: int


class KobukiPorts:
    """One driven ``KobukiEmulator`` per robot of ``world``, at ``folder/kobuki-<id>``."""

    def __init__(self, world: KobukiWorld, ids: list[int], folder: str | Path) -> None:
        if not world.keep_feedback:
            raise ValueError("world: needs keep_feedback=True (the packets go to the ptys)")
        if len(ids) != world.n:
            raise ValueError(f"ids: expected {world.n}, got {len(ids)}")
        self.world = world
        self.ids = [int(i) for i in ids]
        self.folder = Path(folder)
        self.bases = [WorldBase() for _ in self.ids]
        self.emulators = [KobukiEmulator(self.path(rid), base=b)
                          for rid, b in zip(self.ids, self.bases)]
        self.commands = np.zeros((len(self.ids), 2))

    def path(self, rid: int) -> Path:
        """Device path (a symlink to the pty) of robot ``rid``."""
        return self.folder / f"kobuki-{rid}"

    def open(self) -> KobukiPorts:
        """Open every pty (its symlink appears at ``path(rid)``)."""
        self.folder.mkdir(parents=True, exist_ok=True)
        for emu in self.emulators:
            emu.open()
        return self

    def close(self) -> None:
        """Close every pty and remove its symlink."""
        for emu in self.emulators:
            emu.stop()

    def exchange(self) -> np.ndarray:
        """Send the world's packets made since the last call, take the commands that arrived;
        returns the commands in force ``(n, 2)`` (v m/s, omega rad/s)."""
        vw = self.world.executed
        for k, basic, inertial in self.world.take_feedback():
            self.bases[k].show(basic, inertial, float(vw[k, 0]))
            self.emulators[k].send_feedback()
        for k, emu in enumerate(self.emulators):
            emu.poll()
            if len(emu.commands) > 2000:  # the received log is for tests: keep it bounded
                del emu.commands[:1000]
            self.commands[k] = self.bases[k].command
        return self.commands.copy()

    def stats(self) -> dict[str, dict]:
        """Counters per robot id."""
        out = {}
        for rid, emu, base in zip(self.ids, self.emulators, self.bases):
            s = emu.stats
            out[str(rid)] = vars(PortStats(base.base_controls, s.packets_sent, s.packets_unread,
                                           s.packets_stalled, s.command_problems))
        return out
