"""The agent process (``swarm agent``): one Zenoh peer session, a fixed-rate control loop.

Per period: drain the gossip and pose inboxes, apply liveliness changes, run ``AgentNode.tick``
(validation, plausibility bounds of the scenario's fleet, peer table, ``Agent.step``), publish the
command and the state, and now and then a status message. No exception of a tick or a publish
ends the loop: each is counted (``loop_errors``, ``publish_errors`` in the status), logged at
most once per 5 s, and a failed tick sends a stop command instead. The loop measures its period
and counts deadline misses (a step that ends after the next deadline; the loop then skips to the
following one instead of bursting). SIGINT and SIGTERM end it cleanly: a stop command is sent,
the liveliness token dropped, the session closed, and the process exits 0.

Time: the agent's clock is scenario time, ``(wall - start_time) * time_scale``, anchored on the
monotonic clock at start so that wall-clock steps do not disturb the loop.
"""

from __future__ import annotations

import faulthandler
import logging
import math
import os
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import keys
from .agent import Agent
from .config import AgentConfig
from .impairment import Impairment
from .node import AgentNode
from .plausibility import PeerBounds
from .ratelog import RejectionLog
from .transport import CLOSE_TIMEOUT_S, Bus, Inbox, Liveliness

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ScenarioClock:
    """Scenario time (s) from the monotonic clock: t = (wall - start) * scale."""

    start_wall: float
    scale: float
    mono0: float
    wall0: float

    @classmethod
    def started(cls, start_wall: float | None, scale: float) -> ScenarioClock:
        wall0, mono0 = time.time(), time.monotonic()
        return cls(wall0 if start_wall is None else float(start_wall), float(scale), mono0, wall0)

    def now(self) -> float:
        return ((self.wall0 - self.start_wall) + (time.monotonic() - self.mono0)) * self.scale

    def wall_of(self, t: float) -> float:
        """Wall-clock seconds of scenario time ``t``."""
        return self.start_wall + t / self.scale

    def mono_of(self, t: float) -> float:
        """Monotonic-clock seconds of scenario time ``t``."""
        return self.mono0 + t / self.scale - (self.wall0 - self.start_wall)


#: Golden-ratio fraction: ``frac(id * GOLDEN)`` spreads any set of robot ids over a period.
GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


def tick_phase(robot: int, phase: float | None) -> float:
    """The fraction of the control period (in [0, 1)) at which robot ``robot`` steps.

    Robots that share a machine (a loopback fleet) and all stepped at the same instant would
    wake, compute and publish in one burst: each message then waits for the CPU behind the
    others' steps (gossip p50 5 ms, p99 7 ms with 16 idle processes on 2 cores, against
    0.7 / 1.1 ms spread). ``phase`` given (the launcher spreads k / n) wins; otherwise the
    golden-ratio sequence of the id spreads the ticks without knowing the fleet.
    """
    if phase is not None:
        return float(phase) % 1.0
    return (int(robot) * GOLDEN) % 1.0


def await_start_file(path: str, stop: threading.Event, poll_s: float = 0.02) -> float | None:
    """Wait until ``path`` exists and holds the wall-clock start time (s); None if stopped.

    Used by the loopback fleet launcher: every process is up (liveliness) before the launcher
    fixes scenario time 0, a moment in the future, for all of them at once.
    """
    while not stop.is_set():
        value = read_start_file(path)
        if value is not None:
            return value
        stop.wait(poll_s)
    return None


def read_start_file(path: str) -> float | None:
    """The wall-clock start time (s) in ``path``, or None while it is missing or incomplete."""
    try:
        text = Path(path).read_text().strip()
        if text:
            value = float(text)
            if math.isfinite(value):
                return value
    except (FileNotFoundError, ValueError):
        pass
    return None


def warm_up(agent: Agent) -> None:
    """One throw-away step with two made-up neighbours, so that the compiled kernels are loaded
    (or compiled, on a cold cache) before the process says it is up."""
    from .agent import Neighbour

    xmin, ymin, xmax, ymax = agent.ws.bounds
    c = agent.ws.centroid
    d = 0.1 * min(xmax - xmin, ymax - ymin)
    nbs = [Neighbour(-1, (float(c[0] + d), float(c[1])), 0.01, 0.0, 0.0, 0.0),
           Neighbour(-2, (float(c[0]), float(c[1] + d)), 0.01, 0.0, 0.0, 0.0)]
    st = agent.initial_state(0.0)
    res = agent.step(st, (float(c[0]), float(c[1]), 0.0), (0.0, 0.0), 0.01, nbs, 0.0)
    agent.step(res.state, (float(c[0]), float(c[1]), 0.0), (0.1, 0.1), 0.01, nbs, 0.05)


def build_agent(cfg: AgentConfig):
    """The Agent of ``cfg`` and its scenario (workspace, density, params)."""
    from swarm.mission.build import agent_params_of, density_of, safety_params_of, workspace_of
    from swarm.mission.scenario import load_scenario, parse_safety

    sc = load_scenario(cfg.scenario_ref())
    params = agent_params_of(sc, cfg.estimator, cfg.weight_law)
    period = 1.0 / (cfg.control_hz or sc.control_hz)
    from dataclasses import replace

    # The guard's bound on a neighbour's radius is never below what the node accepts from a
    # peer (the configured r_max, else the scenario robots' largest radius).
    accepted = max([cfg.r_max or 0.0, *(float(r.radius) for r in sc.robots)])
    params = replace(params, period_s=period, neighbour_timeout_s=cfg.neighbour_timeout_s,
                     r_max=max(params.r_max, accepted))
    if cfg.safety is not None:  # the config's [safety] keys over the scenario's
        params = replace(params, safety=safety_params_of(parse_safety(cfg.safety,
                                                                      default=sc.safety)))
    goal = next((rb.goal for rb in sc.robots if rb.id == cfg.robot), None)
    return Agent(cfg.robot, params, workspace_of(sc), density_of(sc), goal), sc


#: Delivery delays (s) of one received sample on the emulated network: (key, payload, now) -> delays.
Delay = Callable[[str, bytes, float], list[float]]


def network_delays(imp: Impairment, me: int) -> tuple[Delay, Delay]:
    """The delays of the gossip and of the poses agent ``me`` receives under ``imp``."""

    def gossip_delay(key: str, payload: bytes, now: float) -> list[float]:
        parsed = keys.parse(key)
        if parsed is None or parsed[1] == me:
            return [0.0]
        return imp.deliveries("gossip", parsed[1], me, now)

    def pose_delay(key: str, payload: bytes, now: float) -> list[float]:
        return imp.deliveries("pose", me, me, now)

    return gossip_delay, pose_delay


class AgentProcess:
    """Everything one agent process holds; ``run()`` until ``stop`` is set."""

    def __init__(self, cfg: AgentConfig) -> None:
        self.cfg = cfg
        self.agent, self.scenario = build_agent(cfg)
        warm_up(self.agent)
        self.period = self.agent.params.period_s
        self.clock = ScenarioClock.started(cfg.start_time, cfg.time_scale)
        bounds = PeerBounds.for_scenario(self.scenario, self.agent, r_max=cfg.r_max,
                                         initial_weight=cfg.initial_weight)
        self.node = AgentNode(cfg.fleet, self.agent, neighbour_timeout_s=cfg.neighbour_timeout_s,
                              pose_timeout_s=cfg.pose_timeout_s, epoch_ns=time.time_ns(),
                              wall_clock=time.time, wall_of=self.clock.wall_of,
                              initial_weight=cfg.initial_weight, bounds=bounds)
        self.stop = threading.Event()
        self.deadline_misses = 0
        self.loop_errors = 0  # ticks or status messages that raised (the robot was stopped)
        self.publish_errors = 0  # puts that raised
        self._errors = RejectionLog(log)
        self.periods: list[float] = []
        imp = None
        if cfg.emulate_network and not self.scenario.network.is_clean:
            imp = Impairment(self.scenario.network, self.scenario.seed, cfg.robot)
        self.impairment = imp
        gossip_delay, pose_delay = (None, None) if imp is None else network_delays(imp, cfg.robot)
        now = lambda: self.clock.now()  # noqa: E731 (the clock is replaced at the start)
        self.gossip = Inbox(now, gossip_delay, self.node.screen_state)
        self.poses = Inbox(now, pose_delay, self.node.screen_pose)
        self.liveliness = Liveliness(now)
        self._gone_seen: dict[str, float] = {}

    def _apply_liveliness(self) -> None:
        for j in self.node.peers.ids():
            key = keys.alive(self.cfg.fleet, j, "agent")
            gone = self.liveliness.gone_since(key)
            if gone is not None and self._gone_seen.get(key) != gone:
                self._gone_seen[key] = gone
                self.node.peer_gone(j, gone)

    def _status_extra(self) -> dict[str, float | int]:
        p = np.asarray(self.periods[-1000:]) if self.periods else np.zeros(1)
        g, q = self.gossip.stats, self.poses.stats
        extra: dict[str, float | int] = {
            "deadline_misses": self.deadline_misses,
            "period_mean_ms": float(p.mean() * 1e3), "period_max_ms": float(p.max() * 1e3),
            "received": g.received + q.received, "superseded": g.superseded + q.superseded,
            "inbox_limit": g.key_limit + g.queue_limit + q.key_limit + q.queue_limit,
            "impaired_drop": g.impaired_drop + q.impaired_drop,
            "loop_errors": self.loop_errors, "publish_errors": self.publish_errors,
            "t": float(self.clock.now()),
        }
        if self.impairment is not None:
            extra["impaired_duplicated"] = self.impairment.duplicated
        return extra

    def _put(self, bus: Bus, key: str, data: bytes) -> None:
        """Publish, counting (never raising) a failed put."""
        try:
            bus.put(key, data)
        except Exception as exc:  # zenoh errors: the loop goes on, the next period tries again
            self.publish_errors += 1
            self._errors.reject("publish_error", f"on {key}: {type(exc).__name__}: {exc}")

    def step_once(self, bus: Bus, now: float, with_status: bool) -> None:
        """One period's work after the inboxes were read: tick, publish, maybe the status.
        An exception of the tick or of the status is counted and logged, never raised; a
        failed tick publishes a stop command instead of its messages."""
        try:
            publish = self.node.tick(now, self.gossip.take(), self.poses.take()).publish
        except Exception as exc:  # a bug: the robot stops, the loop goes on
            self.loop_errors += 1
            self._errors.reject("loop_error", f"tick: {type(exc).__name__}: {exc}")
            publish = [self.node.stop_message()]
        for key, data in publish:
            self._put(bus, key, data)
        if with_status:
            try:
                status = self.node.status_message(self._status_extra())
            except Exception as exc:  # the status is diagnostics: skip it, keep driving
                self.loop_errors += 1
                self._errors.reject("loop_error", f"status: {type(exc).__name__}: {exc}")
            else:
                self._put(bus, *status)

    def run(self, bus: Bus) -> int:
        """Control loop on an open ``bus``; returns the exit code (0 after a clean stop)."""
        fleet, me = self.cfg.fleet, self.cfg.robot
        put = bus.put

        bus.subscribe(keys.every(fleet, "state"), self.gossip)
        bus.subscribe(keys.topic(fleet, me, "pose"), self.poses)
        bus.watch(keys.every_alive(fleet, "agent"), self.liveliness)
        bus.token(keys.alive(fleet, me, "agent"))
        if self.cfg.start_file is not None:
            start = await_start_file(self.cfg.start_file, self.stop)
            if start is None:
                return 0
            self.clock = ScenarioClock.started(start, self.cfg.time_scale)
            self.node.rebase(self.clock.wall_of)
        status_every = max(1, int(round(1.0 / (self.cfg.status_hz * self.period))))
        wall_period = self.period / self.cfg.time_scale
        log.info("agent %d of fleet %s up: %.1f Hz", me, fleet, 1.0 / self.period)
        # Tick k at scenario time (k + phase) * period: a phase of its own per robot, on the
        # fleet's common time axis.
        phase = tick_phase(me, self.cfg.tick_phase) * self.period
        k_next = math.ceil((self.clock.now() - phase) / self.period)
        next_tick = self.clock.mono_of(k_next * self.period + phase)
        self.stop.wait(max(0.0, next_tick - time.monotonic()))
        last_start = None
        k = 0
        try:
            while not self.stop.is_set():
                start = time.monotonic()
                if last_start is not None:
                    self.periods.append(start - last_start)
                    if len(self.periods) > 10000:
                        del self.periods[:5000]
                last_start = start
                self._apply_liveliness()
                now = self.clock.now()
                self.step_once(bus, now, k % status_every == 0)
                if k % 1200 == 0:
                    self.node.drop_stale(now)
                k += 1
                next_tick += wall_period
                late = time.monotonic() - next_tick
                if late > 0:
                    self.deadline_misses += 1
                    next_tick += wall_period * (int(late / wall_period) + 1)
                self.stop.wait(max(0.0, next_tick - time.monotonic()))
        finally:
            try:
                for _ in range(3):
                    put(*self.node.stop_message())
                put(*self.node.status_message(self._status_extra()))
            except Exception as exc:  # the session may be gone already: closing anyway
                log.warning("could not send the stop command: %s", exc)
        return 0


def run_agent(cfg: AgentConfig) -> int:
    """Build the agent, open the session, run until SIGINT/SIGTERM, close; the exit code.

    The signal handlers are installed first: a stop asked for while the agent is still
    starting (loading its kernels) ends it cleanly with 0 as soon as it can.
    """
    stop = threading.Event()

    def on_signal(signum, frame) -> None:
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        proc = AgentProcess(cfg)
        proc.stop = stop
        if stop.is_set():
            log.info("agent %d stopped during start-up", cfg.robot)
            return 0
        try:
            bus = Bus.open(cfg.zenoh)
        except Exception as exc:  # zenoh raises ZError (a bad endpoint, a port in use, TLS)
            log.error("cannot open the Zenoh session: %s", exc)
            return 1
        code = 1
        try:
            code = proc.run(bus)
            return code
        finally:
            # The robot was told to stop already (``AgentProcess.run``); a session that does
            # not close in time is left to the exit. The C-level watchdog also ends the
            # process (code 1, the stacks in the log) should the close hold the interpreter.
            faulthandler.dump_traceback_later(CLOSE_TIMEOUT_S + 3.0, exit=True)
            closed = bus.close()
            faulthandler.cancel_dump_traceback_later()
            log.info("agent %d stopped", cfg.robot)
            if not closed:
                logging.shutdown()
                os._exit(code)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
