"""``simworld serve``: the lockstep world's physics as a process on the fleet's Zenoh network.

It is the drive layer of every simulated robot. It subscribes to each robot's command, runs the
unicycles at the physics rate in real (or scaled) time, and publishes each robot's measured pose
at the sensor rate. It declares each robot's ``alive/drive`` token and applies the command
watchdog. Emulated network impairment of the command link (``[network]``, ``[[faults]]``) is
applied to the commands it receives. About once a second (``status_hz``) it publishes its own
status (``keys.world_status``, role "world"): the running safety figures of the true poses
(``simworld.process.safety_figures``: smallest true centre distance, contacts, in a room the
obstacle clearance, so far), which the live view shows. It also records the run
(``simworld.process.recorder``) and writes the same outputs as ``simworld run`` when stopped:
SIGTERM or SIGINT, or the end of ``--duration`` followed by a stop signal.

Timing: tick k happens at scenario time k / pose_hz: publish every robot's pose, take the commands
that arrived, integrate the world for one pose period (sub-stepped at physics_hz, so a command
acts at most one pose period after it arrives). The process sleeps until the wall time of each
tick. When it falls behind it does not sleep and counts the tick as late, and the
world's time then lags the wall clock (reported as ``max_lag_ms``).

With ``--drive kobuki`` (a rehearsal, ``simworld fleet --drive kobuki``) the robots' drive layer
is the real one: every robot's ``swarm-bridge kobuki`` process drives an emulated Kobuki on a pty
of this process (``simworld.process.kobuki_ports``), whose wheels the world's ``KobukiWorld``
moves. The world then takes its commands from the ptys, not from Zenoh, publishes no poses, no
drive status and no ``alive/drive`` tokens (the bridges do), and holds no watchdog (the bridges
do). It streams feedback from the moment the ptys are open, the bases standing still until
scenario time 0, and publishes each robot's position fix (``fix``: the localisation model's
pose and radius, as a motion-capture system would) at the control rate, which re-anchors the
bridge's odometry. It records the bridges' drive_status under ``fleet.bridges``.

Nothing received ends the loop: commands, states and statuses are screened and counted by
reason (``swarm.wire``, ``swarm.plausibility``), and a put that raises is counted
(``publish_errors``) and logged at most once per 5 s.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from simworld.fleet.fault_metrics import fault_outcomes
from simworld.process.drive import WorldNode
from simworld.process.kobuki_ports import R_MAX_M, KobukiPorts
from simworld.process.recorder import FleetRecorder
from simworld.process.safety_figures import RunningSafety
from simworld.world.kobuki import KobukiWorld
from swarm import keys, wire
from swarm.config import DEFAULT_ESTIMATOR
from swarm.impairment import Impairment
from swarm.mission.scenario import Scenario
from swarm.ratelog import RejectionLog
from swarm.runtime import Delay, ScenarioClock, await_start_file, read_start_file
from swarm.signals import stop_on_signals
from swarm.transport import Bus, Inbox, ZenohSettings

log = logging.getLogger(__name__)


@dataclass
class ServeOptions:
    """How ``simworld serve`` runs (times in s, scenario time unless said otherwise)."""

    fleet: str
    zenoh: ZenohSettings
    start_time: float | None = None  # wall clock of scenario time 0 (default: now)
    start_file: str | None = None  # or wait for a file holding it (fleet launcher)
    time_scale: float = 1.0
    duration_s: float | None = None  # stop recording (and moving robots) after this
    out_dir: Path | None = None
    estimator: str = DEFAULT_ESTIMATOR
    emulate_network: bool = True
    mcap: bool = True
    figures: bool = True  # the run's PNG figures (fig4-fig9, fig16)
    status_hz: float = 1.0
    extra_summary: dict = field(default_factory=dict)
    drive: str = "sim"  # "sim": the world's drive layer; "kobuki": bridges on ptys (rehearsal)
    kobuki_dir: Path | None = None  # with drive "kobuki": where the ptys' symlinks go

DRIVES = ("sim", "kobuki")
"""The drive layers ``simworld serve`` can run under (``ServeOptions.drive``)."""


def command_delay(imp: Impairment) -> Delay:
    """The delays (s) under ``imp`` of a command the world receives: (key, payload, now) -> delays."""

    def cmd_delay(key: str, payload: bytes, now: float) -> list[float]:
        parsed = keys.parse(key)
        if parsed is None:
            return [0.0]
        return imp.deliveries("cmd", parsed[1], parsed[1], now)

    return cmd_delay


class WorldServer:
    """The simworld process: ``run(bus)`` until ``stop`` is set."""

    def __init__(self, sc: Scenario, opts: ServeOptions) -> None:
        self.sc = sc
        self.opts = opts
        pose_hz = sc.drive.pose_hz(sc.control_hz)
        self.dt = 1.0 / pose_hz  # one tick per pose; the world sub-steps at physics_hz inside
        self.record_every = max(1, int(round(pose_hz / sc.control_hz)))
        self.clock = ScenarioClock.started(opts.start_time, opts.time_scale)
        if opts.drive not in DRIVES:
            raise ValueError(f"drive: {opts.drive!r} is not one of {', '.join(DRIVES)}")
        self.kobuki = opts.drive == "kobuki"
        if self.kobuki and (opts.kobuki_dir is None or sc.sensing.is_ideal):
            raise ValueError("drive kobuki: needs kobuki_dir and a Kobuki sensing preset")
        self.node = WorldNode(sc, opts.fleet, self.dt, time.time_ns(), time.time,
                              keep_feedback=self.kobuki)
        self.ports: KobukiPorts | None = None
        self.bridge_status: dict[str, dict] = {}
        self.drive_statuses = Inbox()
        self.fixes_sent = 0
        self.recorder = FleetRecorder(sc, opts.fleet, opts.estimator,
                                      r_max=R_MAX_M if self.kobuki else None)
        # The safety figures so far, on the recorder's samples (the summary's at the end).
        self.safety = RunningSafety(sc.params.r_robot, self.recorder.ws)
        self._world_header = wire.Sequencer(keys.WORLD_ID, time.time_ns(), time.time)
        self.stop = threading.Event()
        imp = None
        if opts.emulate_network and not sc.network.is_clean:
            imp = Impairment(sc.network, sc.seed, -1)
        self.impairment = imp
        now = lambda: self.clock.now()  # noqa: E731 (the clock is replaced at the start)
        self.commands = Inbox(now, None if imp is None else command_delay(imp), self.node.screen)
        self.states = Inbox(now, screen=self.recorder.screen)
        self.statuses = Inbox(now)
        self.latest_status: dict[str, dict] = {}
        self.late_ticks = 0
        self.max_lag = 0.0
        self.ticks = 0
        self.publish_errors = 0
        self._errors = RejectionLog(log)

    def _collect_status(self) -> None:
        """Keep the newest status of every agent and, in a rehearsal, every bridge."""
        for inbox, topic, role, into in (
                (self.statuses, "status", "agent", self.latest_status),
                (self.drive_statuses, "drive_status", "drive", self.bridge_status)):
            for key, payload, _ in inbox.take():
                try:
                    msg = self._status_of(key, payload, topic)
                except wire.WireError as exc:
                    self.node.rejections.reject(exc.reason, f"{topic} on {key[:80]}")
                    continue
                except Exception as exc:  # a bug, never a sender's doing: counted, not raised
                    self.node.rejections.reject("internal", f"{topic} on {key[:80]}: {exc}")
                    continue
                if msg.role == role:
                    into[str(msg.header.id)] = dict(msg.values)

    def _status_of(self, key: str, payload, topic: str) -> wire.Status:
        """The validated Status of a sample on ``topic`` ("status" or "drive_status")."""
        if topic == "status":
            return wire.decode_sample(key, payload, self.opts.fleet, "status", time.time(),
                                      self.node.index)
        parsed = keys.parse(key)  # a bridge's drive_status: a Status under a topic of its own
        if parsed is None or parsed[0] != self.opts.fleet or parsed[1] not in self.node.index \
                or parsed[2] != topic:
            raise wire.WireError("bad_key", key[:80])
        return wire.decode(payload, "status", parsed[1])

    def warm_up(self) -> None:
        """Load (or compile) every numeric kernel the loop uses before saying we are up: the
        world's integrator, the error model and the global cells of the recorder's frames."""
        from simworld.world.kobuki import make_world

        w = make_world(self.sc)  # the scenario's drive model (a Kobuki's kernel is its own)
        w.step(np.zeros((len(self.node.ids), 2)), self.dt)
        self.node.measured()
        probe = FleetRecorder(self.sc, self.opts.fleet, self.opts.estimator)
        probe.sample(0.0, self.sc.poses(), np.zeros((len(self.node.ids), 2)))
        row = dict(probe.rows[0], age=np.zeros(len(self.node.ids)))
        probe._global_cells(row, boundary=True)
        probe._global_cells(row, boundary=False)

    def run(self, bus: Bus) -> int:
        """Serve until stopped; writes the outputs if ``out_dir`` is set. Returns 0."""
        fleet = self.opts.fleet
        self.warm_up()
        bus.subscribe(keys.every(fleet, "state"), self.states)
        bus.subscribe(keys.every(fleet, "status"), self.statuses)

        def put(key: str, data: bytes) -> None:
            try:
                bus.put(key, data)
            except Exception as exc:  # zenoh errors: the world goes on, the next tick retries
                self.publish_errors += 1
                self._errors.reject("publish_error", f"on {key}: {type(exc).__name__}: {exc}")

        if self.kobuki:
            bus.subscribe(keys.every(fleet, "drive_status"), self.drive_statuses)
            assert self.opts.kobuki_dir is not None  # checked in __init__
            world = self.node.world
            assert isinstance(world, KobukiWorld)  # make_world with keep_feedback
            self.ports = KobukiPorts(world, self.node.ids, self.opts.kobuki_dir).open()
            try:
                self._run_kobuki(put)
            finally:
                self._collect_status()
                self.ports.close()
            if self.opts.out_dir is not None:
                self.write_outputs(self.opts.out_dir)
            return 0
        bus.subscribe(keys.every(fleet, "cmd"), self.commands)
        for rid in self.node.ids:
            bus.token(keys.alive(fleet, rid, "drive"))
        status_every = max(1, int(round(1.0 / (self.opts.status_hz * self.dt))))
        end = self.opts.duration_s
        if self.opts.start_file is not None:
            start = await_start_file(self.opts.start_file, self.stop)
            if start is None:
                return 0
            self.clock = ScenarioClock.started(start, self.opts.time_scale)
        # Until scenario time 0 (the launcher starts everyone a moment in the future) the
        # robots are held and their poses published, so that the agents can tell each other
        # where they start before the first step.
        while not self.stop.is_set() and self.clock.now() < 0:
            for key, data in self.node.pose_messages(self.node.measured()):
                put(key, data)
            self.stop.wait(min(self.dt, -self.clock.now()) / self.opts.time_scale)
        self.recorder.started = time.perf_counter()
        k = 0
        moving = True
        try:
            while not self.stop.is_set():
                t = k * self.dt
                if moving and end is not None and t > end + 1e-9:
                    moving = False  # hold the robots still; keep publishing until stopped
                for key, data in self.node.pose_messages(self.node.measured()):
                    put(key, data)
                cmds = self.commands.take()
                applied = (self.node.tick(t, cmds, self.clock.now()) if moving
                           else self._hold(cmds, t))
                if moving and k % self.record_every == 0:
                    self.recorder.ingest(self.states.take())
                    self.sample(t, self.node.world.poses, applied)
                if k % status_every == 0:
                    for key, data in self.node.status_messages():
                        put(key, data)
                    self._put_world_status(put)
                    self._collect_status()
                k += 1
                self._pace(k)
        finally:
            self._collect_status()
        if self.opts.out_dir is not None:
            self.write_outputs(self.opts.out_dir)
        return 0

    def _run_kobuki(self, put) -> None:
        """The rehearsal's loop (see the module docstring): until scenario time 0 the bases
        stand still and stream; then tick k at k dt: the packets of the last step out, the
        BaseControls in, one physics step, the fixes at the control rate."""
        ports, node = self.ports, self.node
        assert ports is not None
        world = node.world
        assert isinstance(world, KobukiWorld)
        wall_dt = self.dt / self.opts.time_scale
        known = self.opts.start_file is None  # else scenario time 0 is in the start file
        next_wall = time.monotonic()
        k = 0
        while not self.stop.is_set():
            if not known:
                assert self.opts.start_file is not None
                start = read_start_file(self.opts.start_file)
                if start is not None:
                    self.clock = ScenarioClock.started(start, self.opts.time_scale)
                    known = True
            if known and self.clock.now() >= 0:
                break
            world.hold(self.dt)
            ports.exchange()
            if known and k % self.record_every == 0:
                self._send_fixes(put)
            k += 1
            next_wall += wall_dt
            self.stop.wait(max(0.0, next_wall - time.monotonic()))
        self.recorder.started = time.perf_counter()
        status_every = max(1, int(round(1.0 / (self.opts.status_hz * self.dt))))
        end = self.opts.duration_s
        k = 0
        moving = True
        while not self.stop.is_set():
            t = k * self.dt
            if moving and end is not None and t > end + 1e-9:
                moving = False  # hold the robots still; keep streaming until stopped
            applied = ports.exchange()
            if moving:
                node.drive(t, applied)
            else:
                world.hold(self.dt)
            if k % self.record_every == 0:
                self._send_fixes(put)
                if moving:
                    self.recorder.ingest(self.states.take())
                    self.sample(t, world.poses, applied)
            if k % status_every == 0:
                self._put_world_status(put)
                self._collect_status()
            k += 1
            self._pace(k)

    def sample(self, t: float, poses: np.ndarray, applied: np.ndarray) -> None:
        """One recorded sample at scenario time ``t`` (s): the recorder's row and the running
        safety figures of the same true poses (n, 3), so that the figures the world publishes
        end equal to summary.json's."""
        self.recorder.sample(t, poses, applied)
        self.safety.update(t, poses)

    def _put_world_status(self, put) -> None:
        try:
            key, data = self.world_status()
        except Exception as exc:  # a bug, never a sender's doing: counted, the world goes on
            self.publish_errors += 1
            self._errors.reject("world_status_error", f"{type(exc).__name__}: {exc}")
            return
        put(key, data)

    def world_status(self) -> tuple[str, bytes]:
        """The world's own status (role "world", ``keys.world_status``): the running safety
        figures (``RunningSafety.values``), about once a second."""
        msg = wire.Status(self._world_header.next(), "world", self.safety.values())
        return keys.world_status(self.opts.fleet), wire.encode(msg)

    def _pace(self, k: int) -> None:
        """After tick k - 1: sleep until tick k is due, or count it late (and the lag) when it
        is due already."""
        self.ticks = k
        wait = (k * self.dt - self.clock.now()) / self.opts.time_scale
        if wait < 0:
            self.late_ticks += 1
            self.max_lag = max(self.max_lag, -wait)
        self.stop.wait(max(0.0, wait))

    def _send_fixes(self, put) -> None:
        """Every robot's position fix: the localisation model's pose and radius (m, rad)."""
        for key, data in self.node.fix_messages(self.node.measured()):
            put(key, data)
        self.fixes_sent += len(self.node.ids)

    def _hold(self, cmds, t: float) -> np.ndarray:
        """After the run's duration: accept commands (counted) but leave the robots still."""
        self.node.ingest(cmds, t)
        return np.zeros((len(self.node.ids), 2))

    def world_stats(self) -> dict:
        """Drive-layer and timing figures of this process."""
        s = self.node.stats
        out = {
            "ticks": self.ticks, "late_ticks": self.late_ticks,
            "max_lag_ms": self.max_lag * 1e3,
            "commands": dict(zip(map(str, self.node.ids), s.commands.tolist())),
            "watchdog_events": dict(zip(map(str, self.node.ids), s.watchdog_events.tolist())),
            "moved_after_watchdog": int(s.moved_after_watchdog.sum()),
            "max_speed_m_s": float(s.max_speed.max()) if len(s.max_speed) else 0.0,
            "rejected": dict(self.node.rejections.counts),
            "rejected_by_recorder": self.recorder.rejected,
            "recorder_rejections": dict(self.recorder.rejections),
            "recorder_frame_errors": self.recorder.frame_errors,
            "publish_errors": self.publish_errors,
            "command_inbox": vars(self.commands.stats).copy(),
        }
        if self.ports is not None:
            out["drive"] = "kobuki"
            out["kobuki_ports"] = self.ports.stats()
            out["fixes_sent"] = self.fixes_sent
        if self.impairment is not None:
            out["impaired_cmd"] = {"dropped": self.impairment.dropped,
                                   "duplicated": self.impairment.duplicated,
                                   "delayed": self.impairment.delayed}
        return out

    def write_outputs(self, out_dir: Path) -> dict:
        """summary.json (with ``fleet``: world, per-agent status), time series, figures, MCAP.

        Every file is written atomically and summary.json last (``write_run_outputs``). The
        summary says whether the run is complete: a stop before ``duration_s`` (on the scenario
        clock) or a dead launcher is ``cut_short``; after a launcher's death only the data is written (no figures,
        no MCAP: the process must end within ``lifeline.GRACE_S``), and under a launcher its
        statistics stay ``missing`` until it adds them."""
        from simworld.outputs.report.files import clear_outputs, write_json, write_run_outputs
        from simworld.outputs.report.summary import build_summary, completeness
        from swarm import lifeline
        from swarm.lifeline import LAUNCHER_SECTION

        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        clear_outputs(out)
        if not self.recorder.rows:
            write_json(out / "world.json", _finite(self.world_stats()))
            return {}
        orphan = lifeline.parent_gone()
        rec = self.recorder.recording()
        r = self.recorder
        outcomes = fault_outcomes(rec.t, rec.areas, r.ages(), r.neighbour_lists(), r.ids,
                                  self.sc.faults, r.live_timeout_s, rec.position_error,
                                  r.ideal_cover)
        summary = build_summary(rec)
        summary["fleet"] = {"world": self.world_stats(), "agents": self.latest_status,
                            **({"bridges": self.bridge_status} if self.kobuki else {}),
                            "fault_outcomes": outcomes, **self.opts.extra_summary}
        # When the stop came, on the scenario clock (a world that lagged behind the wall clock
        # recorded less, but was not cut short: that is max_lag_ms).
        t_stop, end = self.clock.now(), self.opts.duration_s
        of = "" if end is None else f" of {end:g} s"
        cut = None
        if orphan:
            cut = f"the launcher died; the world stopped at scenario time {t_stop:.2f} s{of}"
        elif end is not None and t_stop < end:
            cut = f"stopped at scenario time {t_stop:.2f} s{of}"
        missing = ((["figures"] if self.opts.figures else [])
                   + (["run.mcap"] if self.opts.mcap else [])) if orphan else []
        if lifeline.launcher_pid() is not None:
            missing.append(LAUNCHER_SECTION)
        summary.update(completeness(cut, missing))
        from simworld.outputs.mcap import fault_log, rejection_log

        mcap_log = fault_log(self.sc.faults) + rejection_log(float(rec.t[-1]), r.rejections)
        summary, _ = write_run_outputs(rec, out, mcap=self.opts.mcap and not orphan,
                                       summary=_finite(summary),
                                       draw=self.opts.figures and not orphan,
                                       arrays={"state_age.npy": r.ages()}, mcap_log=mcap_log)
        return summary


def _finite(obj):
    """JSON-safe copy: non-finite floats become None."""
    if isinstance(obj, dict):
        return {str(k): _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    if isinstance(obj, np.generic):
        return _finite(obj.item())
    return obj


def serve(sc: Scenario, opts: ServeOptions) -> int:
    """Open the session, serve until SIGINT/SIGTERM, close; the exit code."""
    server = WorldServer(sc, opts)

    restore_signals = stop_on_signals(server.stop)
    bus = Bus.open(opts.zenoh)
    try:
        return server.run(bus)
    finally:
        bus.close()
        restore_signals()
