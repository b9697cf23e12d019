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
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import msgpack
import numpy as np

from . import keys, wire
from .agent import Agent
from .config import AgentConfig
from .control import offset_point
from .cpu import NO_CPU, SAMPLE_EVERY, NoCpu
from .gossip import BEACON_PERIOD_S, GossipParams, TileGossip
from .impairment import Impairment
from .node import AgentNode
from .plausibility import PeerBounds
from .ratelog import RejectionLog
from .signals import stop_on_signals
from .tiles import ALL
from .transport import CLOSE_TIMEOUT_S, Bus, Inbox, Liveliness, ZenohSettings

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


#: Seconds within which the same sample on the same key is a second subscription's copy.
OVERLAP_S = 0.05
#: Wall seconds between two beacons of a hosted agent before the start (``pre_start``).
PRE_START_BEACON_S = 1.0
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
    """The Agent of ``cfg`` and its scenario (workspace, density, params; the config's
    ``[workspace]`` keys over the scenario's)."""
    from swarm.mission.build import agent_params_of, density_of, safety_params_of, workspace_of
    from swarm.mission.scenario import load_scenario, parse_safety

    sc = load_scenario(cfg.scenario_ref(), workspace=cfg.workspace)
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


def sender_point(payload: bytes) -> tuple[float, float] | None:
    """The ``point`` (m) of a state or beacon payload, or None when it has none (the screen
    rejects such a payload after)."""
    try:
        data = msgpack.unpackb(payload, raw=False, max_array_len=wire.MAX_NEIGHBOURS)
        x, y = data["point"]
        return float(x), float(y)
    except Exception:  # garbage of any kind: no point, left to the screen
        return None


def network_delays(imp: Impairment, me: int,
                   where: Callable[[], tuple[float, float] | None] = lambda: None
                   ) -> tuple[Delay, Delay]:
    """The delays of the gossip and of the poses agent ``me`` receives under ``imp``; with a
    range-limited radio, ``where()`` is this robot's point P (m; None: not known yet)."""

    def gossip_delay(key: str, payload: bytes, now: float) -> list[float]:
        parsed = keys.parse(key)
        if parsed is None or parsed[1] == me:
            return [0.0]
        if imp.spec.range_m is not None and not imp.in_range(sender_point(payload), where()):
            return []
        return imp.deliveries("gossip", parsed[1], me, now)

    def pose_delay(key: str, payload: bytes, now: float) -> list[float]:
        return imp.deliveries("pose", me, me, now)

    return gossip_delay, pose_delay


class Declarer:
    """Declares and undeclares subscribers on a thread of its own, for local gossip's tiles:
    under load a declaration can take long (zenoh routes it to every peer), and the control
    loop must never wait for one. ``done()`` gives (subscription, agent-clock time) of the
    declarations finished since the last call; ``slowest_s`` is the longest one (s)."""

    def __init__(self, bus: Bus, inbox: Inbox, clock: Callable[[], float]) -> None:
        import queue

        self._bus, self._inbox, self._clock = bus, inbox, clock
        self._todo: queue.SimpleQueue = queue.SimpleQueue()
        self._done: queue.SimpleQueue = queue.SimpleQueue()
        self._handles: dict = {}
        self.slowest_s = 0.0
        self.errors = 0
        self._thread = threading.Thread(target=self._run, name="tile-declarer", daemon=True)
        self._thread.start()

    def adopt(self, sub, handle) -> None:
        """A subscriber ``sub`` declared by the caller, to be undeclared here later."""
        self._handles[sub] = handle

    def request(self, sub, key: str | None) -> None:
        """Declare ``sub`` on ``key``, or (``key`` None) undeclare it."""
        self._todo.put((sub, key))

    def done(self) -> list:
        out = []
        while not self._done.empty():
            out.append(self._done.get())
        return out

    def _run(self) -> None:
        while True:
            item = self._todo.get()
            if item is None:
                return
            sub, key = item
            t0 = time.monotonic()
            try:
                if key is not None:
                    self._handles[sub] = self._bus.subscribe(key, self._inbox)
                    self._done.put((sub, self._clock()))
                else:
                    handle = self._handles.pop(sub, None)
                    if handle is not None:
                        self._bus.unsubscribe(handle)
            except Exception as exc:  # the session closing, or a zenoh error: counted
                self.errors += 1
                log.warning("tile subscription %s: %s: %s", sub, type(exc).__name__, exc)
            self.slowest_s = max(self.slowest_s, time.monotonic() - t0)

    def close(self, timeout_s: float = 1.0) -> None:
        """Stop the thread (what it declared is closed with the bus)."""
        self._todo.put(None)
        self._thread.join(timeout_s)


class AgentProcess:
    """Everything one agent process holds; ``run()`` until ``stop`` is set."""

    def __init__(self, cfg: AgentConfig, hosted: bool = False) -> None:
        """``hosted``: one of several agents of a ``swarm host`` process; with local gossip
        it then bootstraps its tiles from the beacons and drops far states at its screen
        (``GossipParams.bootstrap``, ``drop_far``)."""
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
        gossip_delay, pose_delay = (None, None) if imp is None else network_delays(
            imp, cfg.robot, lambda: None if self._told is None else self._told[:2])
        self._told: tuple[float, float, float, float] | None = None  # P x, y, r_i, w_i told
        now = lambda: self.clock.now()  # noqa: E731 (the clock is replaced at the start)
        self.tiles: TileGossip | None = None
        self.peer_beacons = 0  # beacons received from other robots
        screen = self.node.screen_state
        if cfg.gossip == "local":
            tiles = self.tiles = TileGossip(cfg.fleet, self.agent, bounds, self.node.rejections,
                                            GossipParams(tile_m=cfg.tile_m, bootstrap=hosted,
                                                         drop_far=hosted),
                                            range_m=None if imp is None else imp.spec.range_m)
            self.node.state_key = tiles.state_key
            if tiles.range_m is not None:  # the limited-range law, inside the node's step
                self.node.step_law = lambda step, before, nbs, r_i, now, law=tiles.step_law: \
                    law(step, before, nbs, r_i, now, self._alive_ids)

            def screen(key: str, payload: bytes, inner=self.node.screen_state, check=tiles):
                return check.keep_near(check.check_tile(key, inner(key, payload)))

            mine = keys.topic(cfg.fleet, cfg.robot, "beacon")

            def beacon_screen(key: str, payload: bytes) -> object:
                if key != mine:
                    self.peer_beacons += 1
                return tiles.screen_beacon(key, payload, time.time())

            self.beacons = Inbox(now, gossip_delay, beacon_screen)
        own = keys.topic(cfg.fleet, cfg.robot, "state")
        self.peer_states = 0  # states received from other robots (deliveries; echoes not)
        self.overlap_copies = 0  # the same sample again, through a second subscription
        last: dict[str, tuple[bytes, float]] = {}
        overlapping = cfg.gossip == "local"

        def counted(key: str, payload: bytes, inner=screen) -> object:
            # Local gossip's wildcard and tiles overlap while one replaces the other: zenoh
            # then hands each sample to both subscribers, one right after the other. The
            # second copy (the same bytes on the same key within OVERLAP_S) is neither screened
            # nor counted as a delivery; a replay, later, still is (``replay``).
            if overlapping:
                t = time.monotonic()
                seen = last.get(key)
                if seen is not None and seen[0] == payload and t - seen[1] <= OVERLAP_S:
                    self.overlap_copies += 1
                    return None
                if len(last) >= 4096:
                    last.clear()
                last[key] = (payload, t)
            if not key.startswith(own):
                self.peer_states += 1
            return inner(key, payload)

        self.gossip = Inbox(now, gossip_delay, counted)
        self.poses = Inbox(now, pose_delay, self.node.screen_pose)
        self.liveliness = Liveliness(now)
        self._gone_seen: dict[str, float] = {}
        self._alive_keys: dict[int, str] = {}  # robot id -> its agent token's key
        self._alive_held: tuple[int, frozenset[int]] | None = None  # (version, ids) read
        self._declarer: Declarer | None = None  # local gossip's subscriptions
        self._gossip_s = (0.0, 0)  # local gossip's own CPU time per step: sum (s), count
        self._beacon_due = -math.inf  # agent clock (s) of the next beacon
        self._pre_due = -math.inf  # monotonic s of the next beacon before the start
        self._begun = False  # ``begin`` anchored the clock on the fleet's start
        # The schedule of the loop (``begin``, ``iterate``): the next tick (monotonic s), the
        # ticks done, when the last one began, and the status and wall periods.
        self.next_tick = 0.0
        self._k = 0
        self._last_start: float | None = None
        self._status_every = 1
        self._wall_period = self.period / cfg.time_scale
        #: Where this agent's periods charge their CPU time (``swarm.cpu``; a host of several
        #: agents sets its ``PhaseCpu``, a single agent times nothing).
        self.cpu: NoCpu = NO_CPU
        #: Periods whose work raised out of ``iterate`` itself, caught by the host of several
        #: agents (``swarm.host``): the robot was stopped, the other agents went on.
        self.host_crashes = 0

    def _apply_liveliness(self) -> None:
        """Tell the node (and local gossip) of every known robot whose token went since the
        last look (one read of the tokens; nothing to do while none went)."""
        went = self.liveliness.gone()
        if not went:
            return
        known = set(self.node.peers.ids())
        if self.tiles is not None:
            known |= set(self.tiles.beacons)
        names = self._alive_keys
        for j in sorted(known):
            key = names.get(j)
            if key is None:
                key = names[j] = keys.alive(self.cfg.fleet, j, "agent")
            gone = went.get(key)
            if gone is not None and self._gone_seen.get(key) != gone:
                self._gone_seen[key] = gone
                self.node.peer_gone(j, gone)
                if self.tiles is not None:
                    self.tiles.robot_gone(j)

    def _alive_ids(self) -> frozenset[int]:
        """Robots whose agent liveliness token is up (read again only after a change)."""
        version = self.liveliness.version
        held = self._alive_held
        if held is not None and held[0] == version:
            return held[1]
        out = set()
        for key in self.liveliness.alive():
            parsed = keys.parse(key)
            if parsed is not None and parsed[0] == self.cfg.fleet:
                out.add(parsed[1])
        ids = frozenset(out)
        self._alive_held = (version, ids)
        return ids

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
            if self.impairment.spec.range_m is not None:
                extra["out_of_range"] = self.impairment.out_of_range
        extra["gossip_received"] = self.peer_states
        if self.host_crashes:
            extra["host_crashes"] = self.host_crashes
        if self.overlap_copies:
            extra["overlap_copies"] = self.overlap_copies
        if self.tiles is not None:
            extra["beacons_received"] = self.peer_beacons
            extra.update(self.tiles.status_values())
            total, count = self._gossip_s
            extra["gossip_cpu_ms_mean"] = 1e3 * total / max(1, count)
            if self._declarer is not None:
                extra["declare_ms_max"] = 1e3 * self._declarer.slowest_s
                if self._declarer.errors:
                    extra["declare_errors"] = self._declarer.errors
        return extra

    def _put(self, bus: Bus, key: str, data: bytes) -> None:
        """Publish, counting (never raising) a failed put. A tiled state changes key with its
        tile: put without declaring a publisher (no declaration in the control loop)."""
        try:
            if self.tiles is not None and keys.state_tile(key) is not None:
                bus.put(key, data, declare=False)
            else:
                bus.put(key, data)
        except Exception as exc:  # zenoh errors: the loop goes on, the next period tries again
            self.publish_errors += 1
            self._errors.reject("publish_error", f"on {key}: {type(exc).__name__}: {exc}")

    def step_once(self, bus: Bus, now: float, with_status: bool) -> None:
        """One period's work after the inboxes were read: tick, publish, maybe the status.
        An exception of the tick or of the status is counted and logged, never raised; a
        failed tick publishes a stop command instead of its messages."""
        before = self.node.state
        cpu = self.cpu
        try:
            self.node.ingest_gossip(self.gossip.take())  # what ``tick`` does first
            cpu.lap("ingest")
            tick = self.node.tick(now, (), self.poses.take())
            cpu.count(tick.stepped)
            cpu.lap("step")
            publish = tick.publish
            if self.tiles is None and self.impairment is not None \
                    and self.impairment.spec.range_m is not None:
                self._note_told(publish)  # the range-limited radio needs where this robot is
            if self.tiles is not None:
                # CPU time, not the waits for the GIL; in a host one step in SAMPLE_EVERY (the
                # clock is a system call, and the host's phases time it already).
                timed = cpu is NO_CPU or self._k % SAMPLE_EVERY == 0
                t0 = time.thread_time() if timed else 0.0
                publish = self._local_gossip(bus, now, before, tick.stepped, publish)
                if timed:
                    spent = time.thread_time() - t0
                    self._gossip_s = (self._gossip_s[0] + spent, self._gossip_s[1] + 1)
                cpu.lap("gossip")
        except Exception as exc:  # a bug: the robot stops, the loop goes on
            self.loop_errors += 1
            self._errors.reject("loop_error", f"tick: {type(exc).__name__}: {exc}")
            publish = [self.node.stop_message()]
        for key, data in publish:
            self._put(bus, key, data)
        cpu.lap("publish")
        if with_status:
            try:
                status = self.node.status_message(self._status_extra())
            except Exception as exc:  # the status is diagnostics: skip it, keep driving
                self.loop_errors += 1
                self._errors.reject("loop_error", f"status: {type(exc).__name__}: {exc}")
            else:
                self._put(bus, *status)
            cpu.lap("status")

    def _note_told(self, publish: list[tuple[str, bytes]]) -> None:
        """Keep P, r_i and w_i of the state among ``publish`` (what this robot told)."""
        state_prefix = keys.topic(self.cfg.fleet, self.cfg.robot, "state")
        for key, data in publish:
            if key.startswith(state_prefix):
                s = wire.decode(data, "state")
                self._told = (s.point[0], s.point[1], s.radius, s.weight)

    def _local_gossip(self, bus: Bus, now: float, before, stepped: bool,
                      publish: list[tuple[str, bytes]]) -> list[tuple[str, bytes]]:
        """Local gossip after a tick: beacons in, the step's certificate (an uncertified step's
        command becomes a stop), the subscriptions moved with P, the beacon out when due."""
        tiles = self.tiles
        assert tiles is not None
        tiles.ingest_beacons(self.beacons.take())
        self._note_told(publish)
        if tiles.params.bootstrap and not tiles.bounded and not stepped \
                and self._told is not None:  # a tick before the start: robots held
            x, y, r, w = self._told
            tiles.bootstrap(now, (x, y), r, w, self._alive_ids(), held_s=0.0)
        res = self.node.last_result
        if stepped and res is not None and self._told is not None:
            cert = tiles.certify_step(before, res, self.node.last_neighbours, self._told[2], now,
                                      self._alive_ids())
            if not cert.certified:  # hold the robot this step; the subscription widens now
                cmd_key = keys.topic(self.cfg.fleet, self.cfg.robot, "cmd")
                publish = [m for m in publish if m[0] != cmd_key] + [self.node.stop_message()]
        if self._told is not None:
            self._move_subscriptions(bus, now, self._told[:2])
            if now >= self._beacon_due:
                self._beacon_due = now + BEACON_PERIOD_S
                x, y, r, w = self._told
                publish = publish + [tiles.beacon_message(self._beacon_headers.next(), (x, y),
                                                          r, w)]
        return publish

    def _move_subscriptions(self, bus: Bus, now: float, point) -> None:
        """Ask for the tiles local gossip wants at P (``Declarer``); a tile counts as heard
        from its confirmed declaration on."""
        tiles = self.tiles
        assert tiles is not None
        if self._declarer is None:
            self._declarer = Declarer(bus, self.gossip, lambda: self.clock.now())
        for sub, at in self._declarer.done():
            tiles.subs.confirm(sub, at)
        add, remove = tiles.subscriptions(now, point)
        for sub in add:
            tiles.subs.pending(sub)
            self._declarer.request(sub, tiles.subscription_key(sub))
        for sub in remove:
            self._declarer.request(sub, None)

    def declare(self, bus: Bus) -> None:
        """Declare this agent's subscribers, publishers and liveliness token on ``bus`` (its own
        session, or one it shares with the other agents of a host, ``swarm.host``)."""
        fleet, me = self.cfg.fleet, self.cfg.robot
        if self.tiles is None:
            bus.subscribe(keys.every(fleet, "state"), self.gossip)
        else:
            self._beacon_headers = wire.Sequencer(me, time.time_ns(), time.time)
            bus.subscribe(keys.every(fleet, "beacon"), self.beacons)
            bus.prepare(keys.topic(fleet, me, "beacon"))  # not in the control loop
            # The whole fleet until a step says which tiles are enough: declared here, before
            # the token says the agent is up (a launcher then waits a margin before time 0).
            self._declarer = Declarer(bus, self.gossip, lambda: self.clock.now())
            self._declarer.adopt(ALL, bus.subscribe(keys.every(fleet, "state"), self.gossip))
            if self.tiles.params.bootstrap:  # ``pre_start`` may leave it before the start
                self.tiles.subs.adopt(ALL, -math.inf)
        bus.subscribe(keys.topic(fleet, me, "pose"), self.poses)
        bus.watch(keys.every_alive(fleet, "agent"), self.liveliness)
        bus.token(keys.alive(fleet, me, "agent"))

    def pre_start(self, bus: Bus) -> None:
        """Before scenario time 0 (robots held), between the agent's ticks, with
        ``GossipParams.bootstrap`` and no step made yet: every ``PRE_START_BEACON_S`` publish
        this robot's beacon (P from its last told state, else its newest pose), and bootstrap
        the subscribed radius from the beacons heard so far (``TileGossip.bootstrap``; no
        motion since the beacons), declaring its tiles: the wildcard then goes as soon as they
        are heard, and states beyond the radius are dropped at the screen meanwhile. A host
        calls it while it waits for the start file and until time 0 (``swarm.host``). Once
        the clock is the fleet's, the agent first tells its start: one tick before time 0
        (the start exchange of docs/protocol.md, which a short launcher margin would leave to
        the agents whose tick phase falls in it).
        Nothing without a pose or without local gossip. An exception is counted
        (``loop_errors``) and logged, never raised: the agent then starts on the wildcard."""
        try:
            self._pre_start(bus)
        except Exception as exc:  # a bug: the agent keeps the wildcard, the host goes on
            self.loop_errors += 1
            self._errors.reject("loop_error", f"pre-start: {type(exc).__name__}: {exc}")

    def _pre_start(self, bus: Bus) -> None:
        tiles = self.tiles
        if tiles is None or not tiles.params.bootstrap or tiles.bounded \
                or self.node.stats.steps > 0:
            return
        begun = self._begun
        now = self.clock.now()
        if begun and now >= 0.0:
            return
        if begun and self.node.stats.before_start == 0:
            # Tell the start now, whatever the tick phase (the launcher's margin may be shorter
            # than a period on the agent clock): a tick before time 0 publishes the state and
            # the beacon, and the robot is held (``AgentNode.tick``); the schedule is not moved.
            self.step_once(bus, now, False)
            if self.node.stats.before_start == 0:  # no pose yet: again at the next call
                return
        if self._told is not None:
            px, py, r, w = self._told
        else:
            poses = [p for _, p, _ in self.poses.peek() if isinstance(p, wire.Pose)]
            if not poses:  # no pose yet: look again at the next call
                return
            pose = poses[-1]
            px, py = (float(v) for v in offset_point((pose.x, pose.y, pose.theta),
                                                      self.agent.params.control.l))
            r, w = float(pose.radius), float(self.node.state.weight.w)
        t = time.monotonic()
        if t >= self._pre_due:
            self._pre_due = t + PRE_START_BEACON_S
            self._put(bus, *tiles.beacon_message(self._beacon_headers.next(), (px, py), r, w))
        if begun:  # on this clock: what ``begin`` and the ticks ingested
            tiles.ingest_beacons(self.beacons.take())
            heard = None
        else:  # stamped on the clock before the start's: their points only (robots held)
            heard = [(b, 0.0) for _, b, _ in self.beacons.peek() if isinstance(b, wire.Beacon)]
        if math.isfinite(tiles.bootstrap(now, (px, py), r, w, self._alive_ids(), heard, 0.0)):
            self._move_subscriptions(bus, now, (px, py))

    def begin(self, start_wall: float | None) -> None:
        """Anchor the clock on the fleet's scenario time 0 (``start_wall``, wall-clock s; None:
        keep the config's) and schedule the first tick (``next_tick``, monotonic s) at this
        robot's phase of the period: tick k at scenario time (k + phase) * period, on the
        fleet's common time axis."""
        if start_wall is not None:
            self.clock = ScenarioClock.started(start_wall, self.cfg.time_scale)
            self.node.rebase(self.clock.wall_of)
        self._begun = True
        if self.tiles is not None and self.tiles.params.bootstrap:
            # What was heard and declared before the start (``pre_start``), on this clock.
            if self._declarer is not None:
                for sub, _at in self._declarer.done():
                    self.tiles.subs.confirm(sub, -math.inf)
            self.tiles.restart(self.clock.now(), self.beacons.take())
        elif self.tiles is not None:
            self.beacons.take()  # stamped on the clock before the start's: heard again in 1 s
            # The wildcard was declared before this clock began (and before the token).
            self.tiles.subs.adopt(ALL, -math.inf)
        self._status_every = max(1, int(round(1.0 / (self.cfg.status_hz * self.period))))
        log.info("agent %d of fleet %s up: %.1f Hz", self.cfg.robot, self.cfg.fleet,
                 1.0 / self.period)
        phase = tick_phase(self.cfg.robot, self.cfg.tick_phase) * self.period
        k_next = math.ceil((self.clock.now() - phase) / self.period)
        self.next_tick = self.clock.mono_of(k_next * self.period + phase)
        self._k = 0
        self._last_start = None

    def iterate(self, bus: Bus) -> None:
        """One control period, run at (or after) ``next_tick``: liveliness, tick, publish,
        maybe the status; then ``next_tick`` moves on by a period, and a step that ended after
        it counts as a deadline miss (the schedule then skips to the following one instead of
        bursting)."""
        start = time.monotonic()
        if self._last_start is not None:
            self.periods.append(start - self._last_start)
            if len(self.periods) > 10000:
                del self.periods[:5000]
        self._last_start = start
        self._apply_liveliness()
        self.cpu.lap("liveliness")
        now = self.clock.now()
        self.step_once(bus, now, self._k % self._status_every == 0)
        if self._k % 1200 == 0:
            self.node.drop_stale(now)
        self._k += 1
        self.next_tick += self._wall_period
        self.skip_missed()

    def skip_missed(self) -> None:
        """If ``next_tick`` has passed, count a deadline miss and move it to the next tick
        still ahead."""
        late = time.monotonic() - self.next_tick
        if late > 0:
            self.deadline_misses += 1
            self.next_tick += self._wall_period * (int(late / self._wall_period) + 1)

    def crashed(self, bus: Bus, exc: Exception) -> None:
        """This agent's period raised out of ``iterate`` (caught by its host of several
        agents, ``swarm.host``): counted (``host_crashes``), the robot told to stop, and the
        schedule moved to the next tick still ahead (not a deadline miss)."""
        self.host_crashes += 1
        self._errors.reject("host_crash", f"period: {type(exc).__name__}: {exc}")
        try:
            self._put(bus, *self.node.stop_message())
        except Exception as again:  # even the stop failed: counted, the others go on
            self.loop_errors += 1
            self._errors.reject("loop_error", f"stop: {type(again).__name__}: {again}")
        behind = time.monotonic() - self.next_tick
        if behind >= 0:
            self.next_tick += self._wall_period * (int(behind / self._wall_period) + 1)

    def finish(self, bus: Bus) -> None:
        """Stop the tile declarations and tell the robot to stop (3 times) with a last status;
        a session already gone is logged, not raised."""
        if self._declarer is not None:
            self._declarer.close()
        try:
            for _ in range(3):
                bus.put(*self.node.stop_message())
            bus.put(*self.node.status_message(self._status_extra()))
        except Exception as exc:  # the session may be gone already: closing anyway
            log.warning("could not send the stop command: %s", exc)

    def run(self, bus: Bus) -> int:
        """Control loop on an open ``bus``; returns the exit code (0 after a clean stop)."""
        self.declare(bus)
        start = None
        if self.cfg.start_file is not None:
            start = await_start_file(self.cfg.start_file, self.stop)
            if start is None:
                return 0
        self.begin(start)
        self.stop.wait(max(0.0, self.next_tick - time.monotonic()))
        try:
            while not self.stop.is_set():
                self.iterate(bus)
                self.stop.wait(max(0.0, self.next_tick - time.monotonic()))
        finally:
            self.finish(bus)
        return 0


def run_agent(cfg: AgentConfig) -> int:
    """Build the agent, open the session, run until SIGINT/SIGTERM, close; the exit code."""
    return run_session(lambda: AgentProcess(cfg), cfg.zenoh, f"agent {cfg.robot}")


class Loop(Protocol):
    """What ``run_session`` runs: an agent (``AgentProcess``) or a host of several
    (``swarm.host.AgentHost``), stopped by setting ``stop``."""

    stop: threading.Event

    def run(self, bus: Any) -> int: ...  # the ``Bus`` (or subclass) of ``run_session``


def run_session(make: Callable[[], Loop], zenoh: ZenohSettings, name: str,
                bus_type: type[Bus] = Bus) -> int:
    """Build the loop (``make``), open its one Zenoh session (a ``bus_type``), run it until
    SIGINT/SIGTERM, close; the exit code.

    The signal handlers are installed first: a stop asked for while the loop is still
    starting (loading its kernels) ends it cleanly with 0 as soon as it can.
    """
    stop = threading.Event()
    restore_signals = stop_on_signals(stop)
    try:
        proc = make()
        proc.stop = stop
        if stop.is_set():
            log.info("%s stopped during start-up", name)
            return 0
        try:
            bus = bus_type.open(zenoh)
        except Exception as exc:  # zenoh raises ZError (a bad endpoint, a port in use, TLS)
            log.error("cannot open the Zenoh session: %s", exc)
            return 1
        code = 1
        try:
            code = proc.run(bus)
            return code
        finally:
            # The robots were told to stop already (``AgentProcess.finish``); a session that
            # does not close in time is left to the exit. The C-level watchdog also ends the
            # process (code 1, the stacks in the log) should the close hold the interpreter.
            faulthandler.dump_traceback_later(CLOSE_TIMEOUT_S + 3.0, exit=True)
            closed = bus.close()
            faulthandler.cancel_dump_traceback_later()
            log.info("%s stopped", name)
            if not closed:
                logging.shutdown()
                os._exit(code)
    finally:
        restore_signals()
