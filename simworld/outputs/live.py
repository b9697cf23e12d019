"""Live view of a running fleet (``swarm view``): a read-only Zenoh peer that serves a Foxglove
WebSocket and can draw PNG frames.

The viewer joins the fleet's Zenoh network like any monitor. It subscribes to every robot's
``state`` (the gossip), ``pose`` (the drive layer's measured pose), ``event`` (the drive layer's
events) and ``alive/agent`` tokens, and
publishes nothing and declares no token. A few times a second it:

1. drains the inboxes (newest sample per key), validates every message (``swarm.wire``), drops
   implausible states (``swarm.plausibility``: the scenario's roster, workspace and weights; no
   bound on the radius, which grows on hardware, and no check of eq. 30) and replays; a robot
   counts as present while its newest state is younger than ``stale_s`` and its
   ``alive/agent`` token did not go after it;
2. recomputes the global GPVD of the present robots from their gossip (points, radii, weights),
   as the world's recorder does for the replays (``simworld.process.recorder``); in a room (a
   scenario with obstacles) the room's cells of the scenario's kind
   (``swarm.rooms.room_partition``), some 0.5 s a frame for 15 robots, so the view's rate drops;
3. logs the same scene messages as the MCAP replay (``simworld.outputs.mcap.SceneBuilder``):
   ``/workspace``, ``/robots`` (from the poses), ``/uncertainty``, ``/centroids``, ``/cells``,
   ``/metrics`` and ``/tf`` (a ``robot_<id>`` frame per robot), and on ``/log`` the robots that
   joined or were lost, the messages rejected by reason and the drive layers' events
   (``swarm/F/N/event``: bumper, cliff, stops, fixes), to a Foxglove WebSocket server
   (foxglove-sdk; open ``ws://HOST:PORT`` in Foxglove);
4. every ``png_every_s`` writes ``frame-NNNNNN.png`` (``swarm.viz.cells.plot_cells``);
5. with ``ros2``, publishes the same frame as RViz markers and a PoseStamped per robot
   (``simworld.outputs.ros2_view``).

The workspace polygon and its obstacles are not on the wire, so the viewer takes the fleet's
scenario (``/workspace`` draws the obstacles). Log times are
wall-clock times (ns since the Unix epoch). Nothing received ends the view: rejections are
counted (``rejected``, by reason in ``rejections``), and a frame that cannot be computed or
published is counted (``frame_errors``) and logged at most once per 5 s.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from swarm import keys, wire
from swarm.mission.scenario import Scenario
from swarm.plausibility import PeerBounds, screen_sample
from swarm.ratelog import RejectionLog
from swarm.signals import stop_on_signals
from swarm.transport import Bus, Inbox, Liveliness, ZenohSettings

log = logging.getLogger(__name__)


#: Drive events (``swarm/F/N/event``, ``bridge.core.EVENT_KINDS``) logged as info on ``/log``;
#: every other kind (bumper, cliff, wheel_drop, stop, stall, ...) is a warning.
INFO_EVENTS = ("resume", "position_fix", "device_connected", "device_alive", "device_info")


class EventQueue:
    """Every received sample in arrival order, at most ``limit`` (the oldest dropped and
    counted): events are rare and each matters, unlike states, of which the newest suffices."""

    def __init__(self, clock=time.monotonic, limit: int = 1000) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        self._items: deque[tuple[str, bytes, float]] = deque(maxlen=limit)
        self.dropped = 0

    def put(self, key: str, payload: bytes) -> None:
        with self._lock:
            if len(self._items) == self._items.maxlen:
                self.dropped += 1
            self._items.append((key, payload, self._clock()))

    def take(self) -> list[tuple[str, bytes, float]]:
        with self._lock:
            out = list(self._items)
            self._items.clear()
        return out


@dataclass
class Frame:
    """What the viewer knows at wall time ``t`` (s), one row per scenario robot."""

    t: float
    present: np.ndarray  # bool: newest state fresh and token not gone
    points: np.ndarray  # (n, 2) generator points P from the gossip
    targets: np.ndarray  # (n, 2) centroids C
    radii: np.ndarray
    weights: np.ndarray
    deltas: np.ndarray
    k_hat: np.ndarray  # (n, 2)
    areas: np.ndarray
    costs: np.ndarray
    poses: np.ndarray  # (n, 3) measured base poses
    has_pose: np.ndarray  # bool
    cells: list  # per robot its Cell (None: absent; the Cell may be empty)
    rejections: dict = field(default_factory=dict)  # messages rejected so far, by reason
    events: list = field(default_factory=list)  # drive events since the last frame: (t, id,
    #                                             kind, detail), t the sender's wall time (s)
    safety: dict = field(default_factory=dict)  # LiveState.safety_figures: the world's and
    #                                             the agents' safety figures (m, counts)

    def safety_line(self) -> str:
        """The safety figures as one line (the PNG frames' title): min true distance (m),
        contacts, filtered and braked steps over the agents, obstacle clearance (m, rooms)."""
        s = self.safety
        d = s.get("min_true_distance_m")
        parts = ["min dist " + ("-" if d is None else f"{d:.3f} m"),
                 f"contacts {s.get('contacts', '-')}",
                 f"filtered {s.get('filtered_steps', '-')}",
                 f"braked {s.get('braked_steps', '-')}"]
        if "min_obstacle_clearance_m" in s:
            parts.append(f"clearance {s['min_obstacle_clearance_m']:.3f} m")
        return ", ".join(parts)

    @property
    def position_error(self) -> np.ndarray:
        return np.hypot(*(self.targets - self.points).T)

    def boundaries(self, tol: float) -> list:
        return [None if c is None or c.is_empty else c.boundary_points(tol) for c in self.cells]


class LiveState:
    """Newest validated state and pose per robot of a fleet; ``frame()`` computes the cells."""

    def __init__(self, sc: Scenario, fleet: str, stale_s: float = 1.0,
                 clock=time.monotonic) -> None:
        from swarm.agent import Agent
        from swarm.mission.build import agent_params_of, density_of, workspace_of

        self.sc = sc
        self.fleet = keys.check_fleet(fleet)
        self.ids = [int(i) for i in sc.ids()]
        self.index = {rid: k for k, rid in enumerate(self.ids)}
        self.ws = workspace_of(sc)
        self.density = density_of(sc) if sc.cells == "geodesic" else None
        self.stale_s = float(stale_s)
        self.clock = clock
        self.states = Inbox(clock)
        self.poses = Inbox(clock)
        self.agents = Liveliness(clock)
        self.event_queue = EventQueue(clock)
        self.statuses = Inbox(clock)  # the agents' statuses (their filtered / braked counters)
        self.world_statuses = Inbox(clock)  # the world's status (keys.world_status)
        self.world_seq = wire.SequenceFilter(stale_s=stale_s)  # its id is no robot's
        self.world: dict[str, float | int] = {}  # the newest accepted world status's values
        self.agent_counts: dict[int, tuple[int, int]] = {}  # id -> (filtered, braked)
        self.pending_events: list[tuple[float, int, str, str]] = []
        self.seq = wire.SequenceFilter(stale_s=stale_s)
        self.latest: dict[int, tuple[wire.State, float]] = {}
        self.latest_pose: dict[int, wire.Pose] = {}
        self.rejected = 0
        self.rejections: Counter[str] = Counter()  # by reason (their sum is ``rejected``)
        self.frame_errors = 0
        self.errors = RejectionLog(log)
        self.received = 0
        probe = Agent(self.ids[0], agent_params_of(sc), self.ws, density_of(sc))
        self.bounds = PeerBounds.for_scenario(sc, probe, r_max=math.inf, eq30=False)

    def attach(self, bus: Bus) -> None:
        """Subscribe on ``bus`` (read-only: nothing is published or declared)."""
        bus.subscribe(keys.every(self.fleet, "state"), self.states)
        bus.subscribe(keys.every(self.fleet, "pose"), self.poses)
        bus.watch(keys.every_alive(self.fleet, "agent"), self.agents)
        bus.subscribe(keys.every(self.fleet, "event"), self.event_queue)
        bus.subscribe(keys.every(self.fleet, "status"), self.statuses)
        bus.subscribe(keys.world_status(self.fleet), self.world_statuses)

    def _reject(self, reason: str, detail: str) -> None:
        self.rejected += 1
        self.rejections[reason] += 1
        self.errors.reject(reason, detail)

    def _ingest_statuses(self) -> None:
        """The agents' ``filtered`` / ``braked`` counters and the world's figures, validated:
        anything else is a counted rejection (``status_role``, ``status_values``, ``world_<wire
        reason>``, ``world_values``)."""
        from simworld.process.safety_figures import world_values_problem

        for key, payload, at in self.statuses.take():
            msg = self._decode(key, payload, "status")
            if msg is None or not self.seq.accept(msg, at):
                continue
            if msg.role != "agent":
                self._reject("status_role", f"role {msg.role!r} on {key[:80]}")
                continue
            counts = [msg.values.get(name, 0) for name in ("filtered", "braked")]
            if not all(isinstance(c, int) and c >= 0 for c in counts):
                self._reject("status_values", f"filtered/braked {counts!r} on {key[:80]}")
                continue
            self.agent_counts[msg.header.id] = (counts[0], counts[1])
        for key, payload, at in self.world_statuses.take():
            try:
                world = wire.decode_world_status(key, payload, self.fleet, time.time())
            except wire.WireError as exc:
                self._reject(f"world_{exc.reason}", str(exc)[:120])
                continue
            problem = world_values_problem(world.values)
            if problem is not None:
                self._reject("world_values", problem)
            elif self.world_seq.accept(world, at):
                self.world = dict(world.values)

    def safety_figures(self) -> dict:
        """What the view shows of safety: the world's figures (``min_true_distance_m``,
        ``contacts``, ``contact_distance_m``, in a room ``min_obstacle_clearance_m``, and
        ``world_t``, the scenario time of its last sample, s), once a world status came, and
        ``filtered_steps`` / ``braked_steps`` summed over the ``agents_reporting`` agents."""
        w = self.world
        out: dict[str, Any] = {k: w[k] for k in ("min_true_distance_m", "contacts",
                                                  "contact_distance_m",
                                                  "min_obstacle_clearance_m") if k in w}
        if "t" in w:
            out["world_t"] = w["t"]
        if self.agent_counts:
            out["filtered_steps"] = sum(c[0] for c in self.agent_counts.values())
            out["braked_steps"] = sum(c[1] for c in self.agent_counts.values())
        out["agents_reporting"] = len(self.agent_counts)
        return out

    def _decode(self, key: str, payload: bytes, kind: str):
        """The validated (for a state, plausible) message of a sample, or None (counted)."""
        msg, reason = screen_sample(key, payload, self.fleet, kind, time.time(), self.index,
                                    self.bounds, self.errors)
        if reason is None:
            return msg
        self.rejected += 1
        self.rejections[reason] += 1
        return None

    def ingest(self) -> None:
        """Drain the inboxes into the newest state and pose per robot."""
        for key, payload, at in self.states.take():
            msg = self._decode(key, payload, "state")
            if msg is not None and self.seq.accept(msg, at):
                self.latest[msg.header.id] = (msg, at)
                self.received += 1
        for key, payload, at in self.poses.take():
            msg = self._decode(key, payload, "pose")
            if msg is not None and self.seq.accept(msg, at):
                self.latest_pose[msg.header.id] = msg
        for key, payload, at in self.event_queue.take():
            msg = self._decode(key, payload, "event")
            if msg is not None and self.seq.accept(msg, at):
                self.pending_events.append((msg.header.t, msg.header.id, msg.event, msg.detail))
        self._ingest_statuses()

    def warm_up(self) -> None:
        """Load (or compile) the cell kernels once before serving: the scenario's start."""
        from swarm.control import offset_point
        from swarm.geometry import gpvd_cells

        pts = offset_point(self.sc.poses(), self.sc.params.l)
        gpvd_cells(pts, np.asarray(self.sc.radii(), dtype=float), np.zeros(len(self.ids)),
                   self.ws)

    def frame(self, wall_t: float) -> Frame:
        """The present robots' newest values and their global cells, at wall time ``wall_t``."""
        from swarm.geometry import gpvd_cells

        self.ingest()
        now = self.clock()
        n = len(self.ids)
        f = Frame(t=wall_t, present=np.zeros(n, bool), points=np.zeros((n, 2)),
                  targets=np.zeros((n, 2)), radii=np.asarray(self.sc.radii(), dtype=float).copy(),
                  weights=np.zeros(n), deltas=np.zeros(n), k_hat=np.zeros((n, 2)),
                  areas=np.zeros(n), costs=np.zeros(n), poses=np.zeros((n, 3)),
                  has_pose=np.zeros(n, bool), cells=[None] * n)
        for rid, (s, at) in self.latest.items():
            k = self.index[rid]
            gone = self.agents.gone_since(keys.alive(self.fleet, rid, "agent"))
            f.present[k] = now - at <= self.stale_s and (gone is None or gone < at)
            f.points[k], f.targets[k], f.k_hat[k] = s.point, s.target, s.k_hat
            f.radii[k], f.weights[k], f.deltas[k] = s.radius, s.weight, s.delta
            f.areas[k], f.costs[k] = s.area, s.cost
        for rid, p in self.latest_pose.items():
            k = self.index[rid]
            f.poses[k] = (p.x, p.y, p.theta)
            f.has_pose[k] = True
        f.rejections = dict(self.rejections)
        f.safety = self.safety_figures()
        f.events, self.pending_events = self.pending_events, []
        idx = np.flatnonzero(f.present)
        if len(idx):
            try:
                cells: list[Any]
                if self.ws.has_obstacles:  # a room's cells, as the agents compute them
                    from swarm.rooms import room_partition

                    cells = room_partition(self.ws, f.points[idx], f.radii[idx], f.weights[idx],
                                           self.sc.cells, self.density)
                else:
                    cells = gpvd_cells(f.points[idx], f.radii[idx], f.weights[idx], self.ws)
            except Exception as exc:  # the view goes on: this frame shows no cells
                self.frame_errors += 1
                self.errors.reject("frame_error", f"{type(exc).__name__}: {exc}")
                cells = []
            for j, c in zip(idx, cells):
                f.cells[j] = c
        return f


class FoxgloveSink:
    """A Foxglove WebSocket server on ``host:port`` (0: any free port) with the scene topics."""

    def __init__(self, sc: Scenario, host: str = "127.0.0.1", port: int = 8765) -> None:
        import foxglove
        from foxglove.channels import FrameTransformsChannel, LogChannel, SceneUpdateChannel

        from simworld.outputs.mcap import (
            LOG_TOPIC,
            METRICS_SCHEMA,
            SCENE_TOPICS,
            TF_TOPIC,
            SceneBuilder,
        )
        from swarm.mission.build import workspace_of

        ws = workspace_of(sc)
        self.scene = SceneBuilder(sc.ids(), sc.radii(), sc.params.r_robot, ws.vertices,
                                  ws.obstacles)
        self.ids = self.scene.ids
        self.ctx = foxglove.Context()
        self.channels: dict[str, Any] = {
            name: SceneUpdateChannel(name, context=self.ctx) for name in SCENE_TOPICS[:-1]}
        self.channels["/metrics"] = foxglove.Channel("/metrics", schema=METRICS_SCHEMA,
                                                     context=self.ctx)
        self.channels[TF_TOPIC] = FrameTransformsChannel(TF_TOPIC, context=self.ctx)
        self.channels[LOG_TOPIC] = LogChannel(LOG_TOPIC, context=self.ctx)
        self._was_present = np.zeros(len(self.ids), bool)
        self._rejected: Counter[str] = Counter()
        self.server = foxglove.start_server(name=f"swarm {sc.name}", host=host, port=port,
                                            context=self.ctx)
        self.port = self.server.port
        self.counts = dict.fromkeys((*SCENE_TOPICS, TF_TOPIC, LOG_TOPIC), 0)

    def log_entries(self, f: Frame) -> list:
        """``/log`` lines for what changed since the last frame: robots that joined or were lost
        (no fresh state, or their agent's token went), messages rejected by reason, and the
        drive layers' events (bumper, cliff, stops, fixes, ...)."""
        out = []
        for k in np.flatnonzero(f.present != self._was_present):
            out.append((f.t, "info", "fleet", f"robot {self.ids[k]} joined") if f.present[k]
                       else (f.t, "warning", "fleet", f"robot {self.ids[k]} lost (no fresh "
                             "state, or its agent's token went)"))
        self._was_present = f.present.copy()
        for reason, n in sorted(f.rejections.items()):
            if n > self._rejected[reason]:
                out.append((f.t, "warning", "rejected", f"{n - self._rejected[reason]} more "
                            f"message(s) rejected: {reason} ({n} in all)"))
                self._rejected[reason] = n
        for t, rid, kind, detail in f.events:
            out.append((t, "info" if kind in INFO_EVENTS else "warning", f"robot {rid}",
                        f"{kind} {detail}".strip()))
        return out

    def publish(self, f: Frame) -> None:
        from simworld.lockstep import FRAME_TOL
        from simworld.outputs.mcap import frame_transforms, log_message, metrics_fields

        ns = int(f.t * 1e9)
        t = f.t

        def put(topic: str, msg) -> None:
            self.channels[topic].log(msg, log_time=ns)
            self.counts[topic] += 1

        # The workspace every frame: a client that connects later sees it at once.
        put("/workspace", self.scene.workspace(t))
        put("/robots", self.scene.robots(t, f.poses, f.present & f.has_pose))
        put("/uncertainty", self.scene.uncertainty(t, f.points, f.present, f.radii))
        put("/centroids", self.scene.centroids(t, f.points, f.targets, f.present))
        put("/cells", self.scene.cells(t, f.boundaries(FRAME_TOL)))
        put("/tf", frame_transforms(t, self.ids, f.poses, f.present & f.has_pose))
        for entry in self.log_entries(f):
            put("/log", log_message(entry))
        idx = np.flatnonzero(f.present)
        metrics = metrics_fields(
            t, float(f.costs[idx].sum()), [self.ids[k] for k in idx], f.k_hat[idx], None,
            f.weights[idx], f.deltas[idx], f.position_error[idx], f.areas[idx])
        metrics["safety"] = f.safety
        put("/metrics", metrics)

    def close(self) -> None:
        self.server.stop()


class PngSink:
    """``frame-NNNNNN.png`` in ``folder`` every ``every_s`` seconds (wall clock).

    Drawing takes a good fraction of a second on a busy machine, so it runs on a thread of its
    own with a one-frame mailbox: the WebSocket stream never waits for it, and a frame that
    comes due while the previous one is still being drawn is skipped (counted in ``skipped``).
    """

    def __init__(self, sc: Scenario, folder: Path, every_s: float = 1.0) -> None:
        from swarm.mission.build import workspace_of

        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.every_s = float(every_s)
        self.ws = workspace_of(sc)
        self.ids = [int(i) for i in sc.ids()]
        self.name = sc.name
        self.written = 0
        self.skipped = 0
        self.errors = 0
        self._next = 0.0
        self._mail: Frame | None = None
        self._cv = threading.Condition()
        self._closing = False
        self._thread = threading.Thread(target=self._work, name="png-frames", daemon=True)
        self._thread.start()

    def publish(self, f: Frame) -> None:
        if f.t < self._next:
            return
        self._next = f.t + self.every_s
        with self._cv:
            if self._mail is not None:
                self.skipped += 1
            self._mail = f
            self._cv.notify()

    def _work(self) -> None:
        while True:
            with self._cv:
                while self._mail is None and not self._closing:
                    self._cv.wait()
                if self._mail is None:
                    return
                f, self._mail = self._mail, None
            try:
                self.draw(f)
            except Exception as exc:  # a bad frame must not end the view
                self.errors += 1
                log.warning("PNG frame failed: %s", exc)

    def draw(self, f: Frame) -> Path:
        from swarm.viz.cells import plot_cells

        idx = np.flatnonzero(f.present)
        cells = [f.cells[k] for k in idx]  # c.index: position among the present robots
        stamp = time.strftime("%H:%M:%S", time.localtime(f.t))
        err = f.position_error[idx]
        title = (f"{self.name}: {len(idx)}/{len(self.ids)} robots at {stamp}, max |C-P| "
                 + ("-" if len(idx) == 0 else f"{float(err.max()):.3f} m")
                 + "\n" + f.safety_line())
        path = self.folder / f"frame-{self.written + 1:06d}.png"
        plot_cells(path, cells, f.points[idx], f.radii[idx], self.ws, title=title,
                   ids=[self.ids[k] for k in idx])
        self.written += 1
        return path

    def close(self) -> None:
        """Draw the frame still waiting, then stop the thread."""
        with self._cv:
            self._closing = True
            self._cv.notify()
        self._thread.join(30)


@dataclass
class ViewOptions:
    fleet: str
    zenoh: ZenohSettings
    host: str = "127.0.0.1"
    port: int | None = 8765  # None: no WebSocket server
    png_dir: Path | None = None
    png_every_s: float = 2.0
    hz: float = 4.0
    stale_s: float = 1.0
    duration_s: float | None = None  # stop by itself after this long (wall clock)
    ros2: bool = False  # also publish markers and poses to ROS 2 (simworld.outputs.ros2_view)
    ros2_frame: str = "map"
    ros2_prefix: str = "swarm"
    ros2_domain_id: int | None = None


def run_view(sc: Scenario, opts: ViewOptions, stop: threading.Event | None = None,
             on_ready=None) -> int:
    """Watch the fleet until SIGINT/SIGTERM (or ``stop``, or ``duration_s``); 0 on a clean stop.
    ``on_ready(sinks)`` is called once the sinks are up."""
    if not (opts.hz > 0 and math.isfinite(opts.hz)):
        raise ValueError(f"--hz must be > 0, got {opts.hz!r}")
    if not (opts.png_every_s > 0):
        raise ValueError(f"--every must be > 0, got {opts.png_every_s!r}")
    stop = stop or threading.Event()
    restore_signals: Callable[[], None] = lambda: None  # noqa: E731
    if threading.current_thread() is threading.main_thread():
        restore_signals = stop_on_signals(stop)
    live = LiveState(sc, opts.fleet, opts.stale_s)
    live.warm_up()
    sinks: list = []
    bus = Bus.open(opts.zenoh)
    try:
        live.attach(bus)
        if opts.port is not None:
            fox = FoxgloveSink(sc, opts.host, opts.port)
            sinks.append(fox)
            log.info("live view of fleet %s: Foxglove WebSocket on ws://%s:%d", opts.fleet,
                     opts.host, fox.port)
        if opts.ros2:
            from simworld.outputs.ros2_view import RosViewSink

            ros = RosViewSink.for_scenario(sc, frame=opts.ros2_frame, prefix=opts.ros2_prefix,
                                           domain_id=opts.ros2_domain_id)
            sinks.append(ros)
            log.info("ROS 2: markers on %s/markers, poses on %s/r<id>/pose, frame %s",
                     ros.prefix, ros.prefix, opts.ros2_frame)
        if opts.png_dir is not None:
            sinks.append(PngSink(sc, opts.png_dir, opts.png_every_s))
            log.info("PNG frames every %g s in %s", opts.png_every_s, opts.png_dir)
        if on_ready is not None:
            on_ready(sinks)
        period = 1.0 / opts.hz
        t_end = None if opts.duration_s is None else time.monotonic() + opts.duration_s
        frames, busy = 0, 0.0
        next_tick = time.monotonic()
        while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
            t0 = time.perf_counter()
            try:
                f = live.frame(time.time())
                for s in sinks:
                    s.publish(f)
            except Exception as exc:  # one bad frame must not end the view
                live.frame_errors += 1
                live.errors.reject("frame_error", f"{type(exc).__name__}: {exc}")
                stop.wait(period)
                continue
            busy += time.perf_counter() - t0
            frames += 1
            if frames == 1 or frames % int(max(1, 30 * opts.hz)) == 0:
                log.info("frame %d: %d/%d robots present, %d states accepted, %d rejected",
                         frames, int(f.present.sum()), len(live.ids), live.received,
                         live.rejected)
            next_tick = max(next_tick + period, time.monotonic() - period)
            stop.wait(max(0.0, next_tick - time.monotonic()))
        log.info("stopped after %d frames (%.1f ms each on average)", frames,
                 1e3 * busy / max(frames, 1))
    finally:
        for s in sinks:
            try:
                s.close()
            except Exception as exc:  # closing anyway
                log.warning("closing %s: %s", type(s).__name__, exc)
            if isinstance(s, PngSink):
                log.info("%d PNG frames written, %d skipped (drawing busy)", s.written,
                         s.skipped)
        bus.close()
        restore_signals()
    return 0
