"""The drive's own timeline of commands, for pairing a measured twist with what produced it.

A fleet agent does not see its commands act over whole control steps, as the lockstep world
pairs them (command k held over [t_k, t_k + dt], the twist read at t_k + dt). The drive (the
world process, or a bridge on a real base) takes a command when it arrives, on its own clock,
and stamps each pose with the time it measured it and the sequence number of the command it was
executing (``wire.Pose.stamp``, ``wire.Pose.cmd_seq``). Between two of its poses stamped s_{j-1}
and s_j the drive executed the command the pose at s_j names (the world process applies one
command per pose period and names it in the next pose; a bridge names the command it last sent
to the base, so there the switch is known to within one feedback period).

``DriveTimeline`` keeps the poses since the last estimator sample and the commands the agent
sent (sequence number -> P's commanded velocity, m/s, and the heading it was issued at, rad);
``pieces`` returns, per interval between consecutive poses, (duration s, u_x, u_y, heading) of
the command executed there, in time order: the last interval's command is the one the newest
twist was executed under. Pure (no clock, no I/O): the node feeds it what it receives and sends.
"""

from __future__ import annotations

import math
from collections import OrderedDict

HELD = -2
"""``cmd_seq`` of a pose while the drive held the robot (no command): it executed (0, 0)."""

MAX_POSES = 256
"""Poses kept since the last sample (about 4 s at 60 Hz): beyond, the oldest is dropped and the
timeline is incomplete (``pieces`` returns None)."""

MAX_COMMANDS = 64
"""Commands remembered (3 s at 20 Hz); a pose naming an older one cannot be placed."""


class DriveTimeline:
    """Poses (stamp s on the drive's clock, cmd_seq) since the last sample and the commands sent;
    see the module docstring."""

    def __init__(self) -> None:
        self._poses: list[tuple[float, int]] = []
        self._complete = True
        self._commands: OrderedDict[int, tuple[float, float, float]] = OrderedDict()

    def sent(self, seq: int, u: tuple[float, float], heading: float) -> None:
        """Command ``seq`` asks P to move at ``u`` (m/s, world frame), issued at ``heading``
        (rad)."""
        ux, uy, h = float(u[0]), float(u[1]), float(heading)
        if not (math.isfinite(ux) and math.isfinite(uy) and math.isfinite(h)):
            return
        self._commands[int(seq)] = (ux, uy, h)
        self._commands.move_to_end(int(seq))
        while len(self._commands) > MAX_COMMANDS:
            self._commands.popitem(last=False)

    def pose(self, stamp: float, cmd_seq: int) -> None:
        """An accepted pose measured at ``stamp`` (s, the drive's clock) under ``cmd_seq``. A
        stamp not after the newest one kept (a reordered or repeated pose) is ignored."""
        stamp = float(stamp)
        if not math.isfinite(stamp) or (self._poses and stamp <= self._poses[-1][0]):
            return
        self._poses.append((stamp, int(cmd_seq)))
        if len(self._poses) > MAX_POSES:
            del self._poses[0]
            self._complete = False

    def pieces(self) -> tuple[tuple[float, float, float, float], ...] | None:
        """(duration s, u_x m/s, u_y m/s, heading rad) of every interval between the poses since
        the last ``mark``, oldest first; None when there is no new pose (the twist was paired
        already), when the newest pose names no command of ours (held, -1: the drive cannot
        tell, or forgotten), when a pose between names one the agent never sent or forgot, or
        when poses were dropped. A held interval counts as (0, 0) at the previous command's
        heading."""
        if len(self._poses) < 2 or not self._complete or self._poses[-1][1] < 0:
            return None
        out: list[tuple[float, float, float, float]] = []
        # a held interval keeps the heading of the command before it (the lag state's frame)
        first = self._commands.get(self._poses[0][1])
        heading = first[2] if first is not None else \
            (next(reversed(self._commands.values()))[2] if self._commands else 0.0)
        for (s0, _), (s1, seq) in zip(self._poses[:-1], self._poses[1:]):
            if seq == HELD:
                out.append((s1 - s0, 0.0, 0.0, heading))
                continue
            cmd = self._commands.get(seq)
            if cmd is None:
                return None
            heading = cmd[2]
            out.append((s1 - s0, cmd[0], cmd[1], cmd[2]))
        return tuple(out)

    def mark(self) -> None:
        """A step used the newest pose: the next pieces start there."""
        if self._poses:
            del self._poses[:-1]
        self._complete = True
