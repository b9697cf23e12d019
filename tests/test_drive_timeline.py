"""The drive's timeline (swarm.estimation.timeline) and "wls" fed the pose stream of a fleet.

In a fleet the drive takes a command when it arrives, on its own ticks, and the agent reads the
newest pose when it steps: the twist has seen the last command act for only part of the control
period (16.7-50 ms at 20 Hz control and 60 Hz poses, set by the agent's phase against the
drive's ticks), not the whole period the lockstep pairing assumes. The node-level test below
runs a drive with a first-order lag, ticking at 60 Hz, under an agent at 20 Hz whose ticks fall
on the drive's (the worst phase, the one robot 1 of `swarm demo` has) or 10 ms after: on the lockstep
pairing the estimate is 0.49 % (0.23 %) off; paired on the drive's timeline it is exact (2e-15).
Deterministic: no clock, no noise, no network.
"""

import math

import numpy as np
import pytest

from swarm import keys, wire
from swarm.agent import Agent, AgentParams
from swarm.control import ControlParams
from swarm.estimation import Measurement
from swarm.estimation.timeline import HELD, MAX_POSES, DriveTimeline
from swarm.estimation.windowed import WindowedEstimator, WindowedParams
from swarm.geometry import Workspace
from swarm.node import AgentNode

FLEET = "tl"


def test_pieces_name_the_command_of_each_interval():
    tl = DriveTimeline()
    tl.sent(3, (0.1, 0.0), 0.0)
    tl.sent(4, (0.2, -0.1), 0.5)
    assert tl.pieces() is None  # no pose
    tl.pose(1.0, HELD)
    assert tl.pieces() is None  # one pose: nothing between
    tl.pose(1.02, 3)
    tl.pose(1.04, 4)
    tl.pose(1.04, 4)  # a repeated stamp is ignored
    tl.pose(1.03, 3)  # and an older one
    got = tl.pieces()
    assert got is not None
    assert [p[1:] for p in got] == [(0.1, 0.0, 0.0), (0.2, -0.1, 0.5)]
    assert [p[0] for p in got] == pytest.approx([0.02, 0.02])
    tl.mark()
    assert tl.pieces() is None  # the newest pose was used
    tl.pose(1.06, HELD)  # the drive held the robot: (0, 0) at the last heading
    tl.pose(1.08, 4)
    got = tl.pieces()
    assert got is not None and got[0][1:] == (0.0, 0.0, 0.5)


def test_pieces_refuse_what_cannot_be_placed():
    tl = DriveTimeline()
    tl.sent(1, (0.1, 0.0), 0.0)
    tl.pose(0.0, 1)
    tl.pose(0.02, 9)  # a command never sent
    assert tl.pieces() is None
    tl.mark()
    tl.pose(0.04, HELD)  # the newest twist answers no command
    assert tl.pieces() is None
    tl.mark()
    tl.pose(0.06, -1)  # the drive cannot tell
    assert tl.pieces() is None
    tl.mark()
    for k in range(MAX_POSES + 1):  # poses dropped since the last sample
        tl.pose(1.0 + 0.01 * k, 1)
    assert tl.pieces() is None
    tl.mark()
    tl.pose(10.0, 1)
    assert tl.pieces() is not None
    tl.sent(2, (math.nan, 0.0), 0.0)  # a non-finite command is not kept
    tl.mark()
    tl.pose(10.02, 2)
    assert tl.pieces() is None


def test_measurement_pieces_are_checked():
    with pytest.raises(ValueError, match=r"pieces\[0\]"):
        Measurement(pdot=(0.0, 0.0), y=(0.0, 0.0), pieces=((0.1, 0.0),))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"pieces\[1\].duration"):
        Measurement(pdot=(0.0, 0.0), y=(0.0, 0.0), pieces=((0.1, 0, 0, 0), (-1.0, 0, 0, 0)))


def test_wls_on_pieces_is_exact_where_the_whole_step_pairing_is_biased():
    """A first-order drive (lag 0.07 s, g = 0.5 /s) that starts each command 30 ms into the
    step and is read 5 ms before the next: through the pieces the fit is exact; with the
    lockstep pairing (the command held over the step) it is off (0.7 %)."""
    tau, g, dt = 0.07, 0.5, 0.05
    est = WindowedEstimator(WindowedParams(lag_s=tau, hold_s=0.0, max_accel=100.0))
    timed, plain = est.initial_state(), est.initial_state()
    v, r_prev, pos = 0.0, 0.0, 1.0
    for k in range(200):
        r = 0.3 * math.exp(-0.02 * k) * (1.5 + math.sin(0.3 * k))  # a decaying, wandering command
        # the drive: r_prev until 30 ms, r from then, read at 45 ms
        v_mid = g * r_prev + (v - g * r_prev) * math.exp(-0.030 / tau)
        v_read = g * r + (v_mid - g * r) * math.exp(-0.015 / tau)
        v = g * r + (v_mid - g * r) * math.exp(-0.020 / tau)
        # since the last read (45 ms into the last step): r_prev for 5 + 30 ms, then r for 15
        pieces = ((0.035, -r_prev, 0.0, 0.0), (0.015, -r, 0.0, 0.0))
        timed = est.step(timed, Measurement(pdot=(v_read, 0.0), y=(-r, 0.0), heading=0.0,
                                            pieces=pieces), dt)
        plain = est.step(plain, Measurement(pdot=(v_read, 0.0), y=(-r, 0.0), heading=0.0), dt)
        r_prev, pos = r, pos - v * dt
    assert abs(est.gain(timed)[0] / g - 1.0) < 1e-9
    assert abs(est.gain(plain)[0] / g - 1.0) > 0.005  # 0.7 %: the short exposure


class LaggedDrive:
    """One unicycle whose (v, omega) follow g x the command through a first-order lag of tau s
    (exact per tick), integrated in 1 ms sub-steps; ticks at 60 Hz, each pose stamped with the
    drive's time and naming the command it was executed under, as the world process does."""

    def __init__(self, pose: tuple[float, float, float], gain: float, tau: float) -> None:
        self.x, self.y, self.th = pose
        self.v = self.w = 0.0
        self.gain, self.tau = gain, tau
        self.cmd, self.cmd_seq, self.applied = (0.0, 0.0), -2, -2
        self.t = 0.0

    def take(self, msg: wire.Cmd) -> None:
        self.cmd, self.cmd_seq = (msg.v, msg.omega), msg.header.seq

    def tick(self, h: float) -> None:
        self.applied = self.cmd_seq
        tv, tw = self.gain * self.cmd[0], self.gain * self.cmd[1]
        sub = 16
        for _ in range(sub):
            a = math.exp(-h / sub / self.tau)
            self.v, self.w = tv + (self.v - tv) * a, tw + (self.w - tw) * a
            self.x += self.v * math.cos(self.th) * h / sub
            self.y += self.v * math.sin(self.th) * h / sub
            self.th += self.w * h / sub
        self.t += h

    def pose(self, robot: int, seq: int, wall0: float) -> wire.Pose:
        return wire.Pose(wire.Header(robot, 7, seq, wall0 + self.t), self.x, self.y, self.th,
                         self.v, self.w, 0.05, self.t, self.applied)


def _run_fleet_stream(timed: bool, phase_ms: int) -> float:
    """An AgentNode (coverage of a 4 m square, alone) over a LaggedDrive for 8 s; poses and
    commands delivered 1 ms late; the agent ticks at 20 Hz, ``phase_ms`` after the drive's
    ticks. ``timed``: the drive's timeline (the fix) or the lockstep pairing (before it).
    Returns the final relative error of K_hat (largest axis)."""
    tau, gain = 0.07, 0.5
    params = AgentParams(control=ControlParams(kp=1.0), estimator="wls",
                         estimator_params={"lag_s": tau, "hold_s": 3 * tau})
    ws = Workspace.rectangle(0.0, 0.0, 4.0, 4.0)
    wall0 = 1.0e9
    clock = [0.0]
    node = AgentNode(FLEET, Agent(1, params, ws), neighbour_timeout_s=1.0, pose_timeout_s=0.5,
                     epoch_ns=11, wall_clock=lambda: wall0 + clock[0],
                     wall_of=lambda t: wall0 + t)
    node._timed = timed
    drive = LaggedDrive((0.6, 0.8, 0.3), gain, tau)
    key = keys.topic(FLEET, 1, "pose")
    inbox: list[tuple[float, str, bytes]] = []
    cmds: list[tuple[float, wire.Cmd]] = []
    seq = 0
    for ms in range(8000):  # a 1 ms grid; the drive ticks every 50 / 3 ms
        t = ms / 1000.0
        clock[0] = t
        while cmds and cmds[0][0] <= t:
            drive.take(cmds.pop(0)[1])
        if ms % 50 in (0, 17, 33):  # the drive's 60 Hz ticks, on the millisecond grid
            inbox.append((t + 0.001, key, wire.encode(drive.pose(1, seq, wall0))))
            seq += 1
            nxt = {0: 17, 17: 33, 33: 50}[ms % 50]
            drive.tick((nxt - ms % 50) / 1000.0)
        if ms % 50 == phase_ms:
            got = [(k, d, t) for due, k, d in inbox if due <= t]
            inbox = [x for x in inbox if x[0] > t]
            res = node.tick(t, poses=got)
            for k, d in res.publish:
                if k.endswith("/cmd"):
                    cmds.append((t + 0.001, wire.decode(d, "cmd")))
    k_hat = np.asarray(node.state.k_hat)
    return float(np.max(np.abs(k_hat / gain - 1.0)))


@pytest.mark.parametrize("phase_ms", [0, 10])
def test_wls_on_a_fleet_pose_stream_pairs_on_the_drive_timeline(phase_ms):
    assert _run_fleet_stream(True, phase_ms) < 1e-9
    if phase_ms == 0:  # the worst phase: the lockstep pairing is off by 0.49 %
        assert _run_fleet_stream(False, phase_ms) > 4e-3


def test_wls_on_pieces_takes_a_moving_robots_first_sample():
    """The gate on the modelled velocity's change waits for an estimate: with the prior gain
    (3.3 /s against 0.5) every step of a robot whose command ramps by 1 cm per step would look
    like a jump, and its first sample would never come."""
    tau, g, dt = 0.07, 0.5, 0.05
    est = WindowedEstimator(WindowedParams(lag_s=tau, hold_s=3 * tau))
    st = est.initial_state()
    v = 0.0
    for k in range(40):
        r = 0.1 + 0.01 * k
        v = g * r + (v - g * r) * math.exp(-dt / tau)
        st = est.step(st, Measurement(pdot=(v, 0.0), y=(-r, 0.0), heading=0.0,
                                      pieces=((dt, -r, 0.0, 0.0),)), dt)
    assert st.used[0] > 30
    assert abs(est.gain(st)[0] / g - 1.0) < 1e-3
