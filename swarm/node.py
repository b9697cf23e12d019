"""One agent's per-step logic between the wire and ``Agent.step``, with no I/O and no clock.

``AgentNode.tick(now, gossip, poses)`` takes what arrived since the last step (raw key and payload
pairs with their delivery times, s on the agent's clock), validates, bounds
(``swarm.plausibility``) and sequence-checks every message, keeps the peer table, runs the
algorithm on the newest pose with the neighbours' weights and deltas bounded
(``ExchangeLimiter``), and returns the messages to publish (key, bytes). The process around it
(``swarm.runtime``) only moves bytes and keeps time, so this is tested without a network and runs
the same in every setting. Nothing a peer sends raises out of ``tick`` or ``status_message``.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Literal, overload

import numpy as np

from . import keys, wire
from .agent import OBSTACLE_WEIGHT, Agent, AgentState, Neighbour, StepResult
from .control import offset_point
from .estimation.timeline import DriveTimeline
from .neighbours import PeerTable
from .plausibility import (
    ExchangeLimiter,
    PeerBounds,
    StaticMemo,
    exchange_rejection,
    state_rejection,
)
from .ratelog import RejectionLog
from .safety import OwnDelay, SpeedCommitment, committed_travel, delay_pace, top_speed
from .weights import weight_delta

log = logging.getLogger(__name__)

#: Gossip latencies kept for the percentiles of the status message.
LATENCY_WINDOW = 2048
#: A gossip latency (s) further from 0 than this is a clock offset between hosts, not a
#: delivery time: it is counted (``latency_outliers``) and left out of the percentiles.
LATENCY_PLAUSIBLE_S = 10.0
#: Most named values a status message carries (``wire``'s limit).
MAX_STATUS_VALUES = 48
#: How long (s) a robot that fell silent may still drive after the last state it sent: its
#: drive's command watchdog (``[drive] command_timeout_s`` and the bridges' default, 0.5 s)
#: stops it that long after its last command, which it sent with that state.
SILENT_MOTION_S = 0.5


@dataclass
class NodeStats:
    """Counters of one agent node (reported in its status messages)."""

    steps: int = 0
    no_pose: int = 0
    before_start: int = 0  # ticks before scenario time 0: state published, robot held
    step_errors: int = 0
    duplicate_id: int = 0
    unpaired: int = 0  # steps whose twist belonged to an older command (estimator held)
    accepted_state: int = 0
    accepted_pose: int = 0
    latency_outliers: int = 0  # states whose latency was not plausible (not in the percentiles)
    filtered: int = 0  # steps whose command the safety layer changed
    braked: int = 0  # steps at which the barrier filter found no safe velocity and stopped
    capped: int = 0  # steps whose command was slowed to keep the speed promises or the pace
    encode_errors: int = 0  # own messages that did not encode (the robot was stopped instead)
    off_clock_state: int = 0  # states rejected for their clock alone, kept as obstacles
    status_dropped: int = 0  # status values left out so far (not finite, or past the limit)
    latencies: deque = field(default_factory=lambda: deque(maxlen=LATENCY_WINDOW))


@dataclass(frozen=True, slots=True)
class OffClock:
    """A peer's state rejected for its sender's clock alone (``wire.CLOCK_REASONS``): its point
    and radius passed every other bound. A robot whose clock is off still drives, so the node
    keeps its newest such state as an obstacle of the collision guard (never a generator of the
    cell, never in the weight exchange) until it falls silent like any peer."""

    state: wire.State


@dataclass(frozen=True)
class TickResult:
    """Messages to publish after one tick, and what the step did."""

    publish: list[tuple[str, bytes]]
    stepped: bool
    v: float
    omega: float
    neighbours: int


class AgentNode:
    """Agent ``agent`` of fleet ``fleet`` on the wire: validation, table, step, outgoing messages.

    ``wall_of(t)`` maps a time of the agent's clock to wall-clock seconds (for gossip latency,
    against the senders' ``t``); ``epoch_ns`` is this process's boot stamp; ``wall_clock()`` the
    wall time stamped into outgoing headers. ``bounds``: what a peer's state may say, from the
    mission (``PeerBounds.for_scenario``); by default those of the agent's workspace and
    parameters alone (no roster, no bound on the radius).
    """

    def __init__(self, fleet: str, agent: Agent, *, neighbour_timeout_s: float,
                 pose_timeout_s: float, epoch_ns: int, wall_clock, wall_of,
                 initial_weight: float = 0.0, bounds: PeerBounds | None = None) -> None:
        self.fleet = keys.check_fleet(fleet)
        self.agent = agent
        self.id = agent.id
        self.peers = PeerTable(agent.id, neighbour_timeout_s)
        self.pose_timeout_s = float(pose_timeout_s)
        self.state: AgentState = agent.initial_state(initial_weight)
        self.seq = wire.SequenceFilter(stale_s=min(neighbour_timeout_s, 1.0))
        # Claims known only as obstacles, per (robot id, boot epoch): a state rejected for its
        # clock alone (``OffClock``) or for an epoch that conflicts with the live one of its id
        # (``epoch_conflict``); the newest state of each and its arrival.
        self.obstacle_claims: dict[tuple[int, int], tuple[wire.State, float]] = {}
        # The epoch of each peer's accepted states and when the last one arrived; an epoch is
        # live for as long as the sender memory lasts.
        self._epochs: dict[int, tuple[int, float]] = {}
        self._epoch_live_s = min(neighbour_timeout_s, 1.0)
        self.rejections = RejectionLog(log)
        self.stats = NodeStats()
        self.bounds = bounds if bounds is not None else PeerBounds.for_agent(
            agent, initial_weight=initial_weight)
        self._static: StaticMemo | None = None  # ``share_screen``
        self._delta_of: tuple[AgentState, float] | None = None  # ``_own_delta`` of a state
        self.limiter = ExchangeLimiter(self.bounds.exchange, self.bounds.exchange_step,
                                       agent.params.period_s)
        self._headers = wire.Sequencer(agent.id, epoch_ns, wall_clock)
        self._wall_clock = wall_clock
        self._wall_of = wall_of
        self._pose: wire.Pose | None = None
        self._last_cmd_seq = -1
        #: The drive's poses and our commands on its clock, for an estimator that follows the
        #: drive's timeline (``swarm.estimation.timeline``; "wls").
        self.timeline = DriveTimeline()
        self._timed = bool(getattr(agent.estimator, "drive_timeline", False))
        self._pose_at = -math.inf
        self._keys = {name: keys.topic(fleet, agent.id, name) for name in ("state", "cmd",
                                                                             "status")}
        self._pose_key = keys.topic(fleet, agent.id, "pose")
        self.last_result: StepResult | None = None
        #: The key of this robot's state at point P (m): the plain key, or with local gossip
        #: the tiled one (``swarm.gossip.TileGossip.state_key``).
        self.state_key: Callable[[tuple[float, float]], str] = lambda point: self._keys["state"]
        #: The neighbours the last step used (obstacle claims included), for its certificate.
        self.last_neighbours: list[Neighbour] = []
        #: The limited-range law of local gossip (``swarm.gossip.TileGossip.step_law``):
        #: (the step as a function of its cut radius m or None, the state before, the
        #: neighbours, r_i m, now s) -> the step to take. None: the paper's step.
        self.step_law: Callable[..., StepResult] | None = None
        # The safety filter's delays: when each peer's newest accepted state was sent, and when
        # the newest pose was measured (agent clock, s, from the latency seen), and the own
        # command delays (``swarm.safety.OwnDelay``).
        self._sent_at: dict[int, float] = {}
        self._pose_measured = -math.inf
        self.own_delay = OwnDelay(agent.params.period_s, neighbour_timeout_s)
        # Speed commitments (``swarm.safety.SpeedCommitment``): the promises this robot makes in
        # its states and the cap that keeps them; each peer's newest promise (speed m/s,
        # accel m/s^2), from its newest accepted state.
        cp = agent.params.control
        self.v_top = top_speed(cp.v_max, cp.omega_max, cp.l)
        self.commitment = SpeedCommitment(agent.params.safety.accel, self.v_top)
        self._promised: dict[int, tuple[float, float]] = {}

    def rebase(self, wall_of) -> None:
        """Use a new clock mapping (the fleet's start time became known)."""
        self._wall_of = wall_of

    # -- incoming ---------------------------------------------------------------------------

    @overload
    def _decode(self, key: str, payload, topic: Literal["state"]
                ) -> wire.State | OffClock | None: ...
    @overload
    def _decode(self, key: str, payload, topic: Literal["pose"]) -> wire.Pose | None: ...
    def _decode(self, key: str, payload, topic: str) -> wire.Message | OffClock | None:
        """The validated (and, for a peer's state, plausible) message of a received sample
        (already decoded when screened), or None with the rejection counted; a peer's state
        rejected for its clock alone (counted too) comes back as ``OffClock``."""
        if isinstance(payload, (wire.MESSAGE_CLASSES[topic], OffClock)):
            return payload
        try:
            msg = wire.decode_sample(key, payload, self.fleet, topic, self._wall_clock(),
                                     self.bounds.roster if topic == "state" else None)
        except wire.WireError as exc:
            self.rejections.reject(exc.reason, f"on {key[:80]}: {exc}")
            late = exc.decoded
            if (exc.reason in wire.CLOCK_REASONS and isinstance(late, wire.State)
                    and late.header.id != self.id and self.implausible(late) is None):
                return OffClock(late)
            return None
        except Exception as exc:  # a bug, never a peer's doing: counted, not raised
            self.rejections.reject("internal", f"on {key[:80]}: {type(exc).__name__}: {exc}")
            return None
        if isinstance(msg, wire.State) and msg.header.id != self.id:
            reason = self.implausible(msg)
            if reason is not None:
                self.rejections.reject(reason, f"from robot {msg.header.id}")
                return None
        return msg

    def implausible(self, msg: wire.State) -> str | None:
        """The bound a peer's state breaks (``swarm.plausibility``), its weight and delta taken
        around this robot's own, or None. With a shared memo (``share_screen``) the bounds
        that do not depend on this robot come from it; its own weight and delta never do."""
        memo = self._static
        if memo is None:
            return state_rejection(msg, self.bounds, self.state.weight.w, self._own_delta())
        before, after = memo.get(msg, self.bounds)
        if before is not None:
            return before
        return exchange_rejection(msg, self.bounds, self.state.weight.w,
                                  self._own_delta()) or after

    def share_screen(self, memo: StaticMemo) -> None:
        """Screen peers' states with ``memo``, shared by the agents of one process
        (``swarm.host``): the receiver-independent bounds of each state are computed once
        there, for equal bounds (this node's become the memo's equal ones)."""
        self.bounds = memo.canonical(self.bounds)
        self._static = memo

    def _own_delta(self) -> float:
        """delta_i of eq. 30 as ``Agent.step`` computes it this step (m^2); computed once per
        state (every received sample is screened around it)."""
        st = self.state
        held = self._delta_of
        if held is not None and held[0] is st:
            return held[1]
        k_hat = st.k_hat
        assert k_hat is not None  # Agent.initial_state and every step set it
        delta = weight_delta(st.weight.w, k_hat)
        self._delta_of = (st, delta)
        return delta

    def screen_state(self, key: str, payload: bytes) -> wire.State | OffClock | None:
        """Inbox screen for gossip (zenoh's thread): the decoded state, or None (counted)."""
        return self._decode(key, payload, "state")

    def screen_pose(self, key: str, payload: bytes) -> wire.Pose | None:
        """Inbox screen for poses (zenoh's thread)."""
        if key != self._pose_key:
            self.rejections.reject("bad_key", key[:80])
            return None
        return self._decode(key, payload, "pose")

    def ingest_gossip(self, items: Iterable[tuple[str, bytes, float]]) -> None:
        """Validate and store peers' states (own echoes are ignored; another process using this
        robot's id is counted as ``duplicate_id``)."""
        for key, payload, at in items:
            msg = self._decode(key, payload, "state")
            if msg is None:
                continue
            if isinstance(msg, OffClock):
                self.stats.off_clock_state += 1
                self._keep_obstacle(msg.state, at)
                continue
            h = msg.header
            if h.id == self.id:
                if h.epoch != self._headers.epoch:
                    self.stats.duplicate_id += 1
                    self.rejections.reject("duplicate_id",
                                           f"another process publishes as robot {self.id}")
                continue
            live = self._epochs.get(h.id)
            if live is not None and live[0] != h.epoch and at - live[1] <= self._epoch_live_s:
                # Two processes claim one id: the one already live keeps it; the other is
                # kept clear of (a second robot with a wrong id is real), never believed.
                self.rejections.reject("epoch_conflict", f"robot {h.id}: epoch {h.epoch} "
                                                         f"while epoch {live[0]} is live")
                self._keep_obstacle(msg, at)
                continue
            if not self.seq.accept(msg, at):
                self.rejections.reject("replay", f"from robot {h.id} seq {h.seq}")
                continue
            self._epochs[h.id] = (h.epoch, at)
            if not self.peers.update(msg, at):
                self.rejections.reject("table_full", f"robot {h.id}")
                continue
            self.limiter.update(h.id, msg.weight, msg.delta, at)
            self.stats.accepted_state += 1
            latency = self._wall_of(at) - h.t
            if abs(latency) <= LATENCY_PLAUSIBLE_S:
                self.stats.latencies.append(latency)
            else:
                self.stats.latency_outliers += 1
            self._sent_at[h.id] = at - self._agent_seconds(latency, self.peers.timeout_s)
            self._promised[h.id] = (msg.speed_bound, msg.accel_bound)

    def _agent_seconds(self, latency: float, cap: float) -> float:
        """A latency seen (wall s) in agent-clock seconds, bounded to [0, cap]; 0 if it is not
        plausible (a clock offset between hosts, ``LATENCY_PLAUSIBLE_S``)."""
        if not abs(latency) <= LATENCY_PLAUSIBLE_S:
            return 0.0
        per_wall = self._wall_of(1.0) - self._wall_of(0.0)
        return min(max(0.0, latency / per_wall), cap) if per_wall > 0 else 0.0

    def _aged(self, nb: Neighbour, now: float, weight: float | None = None) -> Neighbour:
        """``nb`` stamped when it was sent (its age includes the latency seen), the age at most
        the neighbour timeout, with ``weight`` if given (``OBSTACLE_WEIGHT`` for a silent one:
        then its age stops at ``SILENT_MOTION_S``, by which its drive's watchdog has stopped
        it)."""
        cap = self.agent.params.neighbour_timeout_s
        if weight is not None:
            cap = min(cap, SILENT_MOTION_S)
        stamp = now - min(now - self._sent_at.get(nb.id, nb.stamp), cap)
        while now - stamp > cap:  # rounding: the row must stay fresh for the agent
            stamp = math.nextafter(stamp, math.inf)
        return Neighbour(nb.id, nb.position, nb.radius, nb.weight if weight is None else weight,
                         nb.delta if weight is None else 0.0, stamp, nb.neighbours)

    def _travelled(self, nb: Neighbour, now: float, delay: float,
                   promise: tuple[float, float] | None,
                   limit: float | None = None) -> tuple[Neighbour, float]:
        """``nb`` (stamped when it was sent, `_aged`) as the filter takes it: restamped so that
        its age times v_top is how far that robot may have moved from its state's point until
        this step's command applies, ``delay`` (s) after ``now``: `committed_travel` over its
        age plus ``delay`` (at most ``limit`` s, a silent robot's `SILENT_MOTION_S`) under
        ``promise`` (speed m/s, accel m/s^2: its newest), or at v_top without one (an obstacle
        claim's promise is never believed). That age stops at the neighbour timeout (the row must stay fresh);
        what is left over (s at v_top, 0 but for ages near the timeout) is returned, for the
        step's own delay term (``swarm.safety.with_delays``)."""
        tau = max(0.0, now - nb.stamp) + delay
        if limit is not None:
            tau = min(tau, limit)
        travel = self.v_top * tau if promise is None else \
            committed_travel(tau, promise[0], promise[1], self.v_top)
        age = travel / self.v_top
        cap = self.agent.params.neighbour_timeout_s
        stamp = now - min(age, cap)
        while now - stamp > cap:  # rounding: the row must stay fresh for the agent
            stamp = math.nextafter(stamp, math.inf)
        return (Neighbour(nb.id, nb.position, nb.radius, nb.weight, nb.delta, stamp,
                          nb.neighbours), max(0.0, age - cap))

    def filter_rows(self, now: float, delay: float) -> tuple[list[Neighbour], list[Neighbour],
                                                             float]:
        """The neighbours of a step at ``now`` (fresh peers, then silent peers and obstacle
        claims, each stamped when it was sent: `_aged`), the same rows restamped for the
        filter with the command ``delay`` (s) folded in (`_travelled`), and the delay (s) left
        for the step's own term (``swarm.safety.with_delays``)."""
        fresh, fresh_rows, left = self._fresh_rows(now, delay)
        silent = self.silent_peers(now, fresh)
        claims = self._claims(now, fresh)
        promised = self._promised.get
        rows = [self._travelled(nb, now, delay, promised(nb.id), SILENT_MOTION_S)
                for nb in silent]
        rows += [self._travelled(nb, now, delay, None) for nb in claims]
        left += [x for _, x in rows]
        return fresh + silent + claims, fresh_rows + [r for r, _ in rows], max(left,
                                                                               default=0.0)

    def _fresh_rows(self, now: float, delay: float) -> tuple[list[Neighbour], list[Neighbour],
                                                              list[float]]:
        """`filter_rows` of the fresh peers in one pass: each with its bounded weight and delta
        (`bounded_neighbours`) stamped when it was sent (`_aged`), the same restamped for the
        filter (`_travelled` under its promise), and what each leaves over (s). The very
        arithmetic of those three, without their intermediate rows: it runs for every peer
        heard, every step."""
        cap = self.agent.params.neighbour_timeout_s
        v_top = self.v_top
        own_w, own_d = self.state.weight.w, self._own_delta()
        bounded, sent_at, promised = self.limiter.bounded, self._sent_at.get, self._promised.get
        fresh: list[Neighbour] = []
        rows: list[Neighbour] = []
        left: list[float] = []
        for nb in self.peers.fresh(now):
            j = nb.id
            w, d = bounded(j, nb.weight, nb.delta, own_w, own_d)
            if w == nb.weight and d == nb.delta:  # unchanged: the published values, as is
                w, d = nb.weight, nb.delta
            stamp = now - min(now - sent_at(j, nb.stamp), cap)
            while now - stamp > cap:  # rounding: the row must stay fresh for the agent
                stamp = math.nextafter(stamp, math.inf)
            fresh.append(Neighbour(j, nb.position, nb.radius, w, d, stamp, nb.neighbours))
            tau = max(0.0, now - stamp) + delay
            promise = promised(j)
            travel = v_top * tau if promise is None else \
                committed_travel(tau, promise[0], promise[1], v_top)
            age = travel / v_top
            restamp = now - min(age, cap)
            while now - restamp > cap:
                restamp = math.nextafter(restamp, math.inf)
            rows.append(Neighbour(j, nb.position, nb.radius, w, d, restamp, nb.neighbours))
            left.append(max(0.0, age - cap))
        return fresh, rows, left

    def _pace(self, now: float, pose: wire.Pose, rows: list[Neighbour], delay: float) -> float:
        """`swarm.safety.delay_pace` of this step: P from ``pose``, the filter's ``rows``
        (radii bounded by r_max, grown by their travel), over the pose age plus ``delay``."""
        if not rows:
            return math.inf
        p = self.agent.params
        cp = p.control
        age = min(max(0.0, now - self._pose_measured), self.own_delay.cap_s) \
            if math.isfinite(self._pose_measured) else self.own_delay.cap_s
        r_i = float(pose.radius)
        others = np.array([nb.position for nb in rows], dtype=float)
        sigma = np.array([r_i + min(max(0.0, nb.radius), p.r_max)
                          + self.v_top * (now - nb.stamp) for nb in rows])
        px, py = (float(v) for v in offset_point((pose.x, pose.y, pose.theta), cp.l))
        return delay_pace((px, py), others, sigma, cp.rho, p.safety.margin, age + delay)

    def _keep_obstacle(self, state: wire.State, at: float) -> None:
        """Keep a claim known only as an obstacle, if newer than the one held for its id and
        epoch (a replayed older state is ignored)."""
        h = state.header
        claim = (h.id, h.epoch)
        held = self.obstacle_claims.get(claim)
        if held is not None and held[0].header.seq >= h.seq:
            return
        if held is None and len(self.obstacle_claims) >= self.peers.max_peers:
            self.rejections.reject("table_full", f"robot {h.id} (an obstacle claim)")
            return
        self.obstacle_claims[claim] = (state, at)

    def obstacles(self, now: float, neighbours: list[Neighbour]) -> list[Neighbour]:
        """The claims known only as obstacles at ``now`` (``OBSTACLE_WEIGHT`` rows), other than
        those of the ``neighbours`` in use (a peer whose accepted states come from the same
        epoch): not older than the neighbour timeout, and not from before their id's
        liveliness token went."""
        return self.silent_peers(now, neighbours) + self._claims(now, neighbours)

    def _claims(self, now: float, neighbours: list[Neighbour]) -> list[Neighbour]:
        """The obstacle claims of `obstacles` (stamped at their arrival)."""
        used = {(nb.id, self._epochs[nb.id][0]) for nb in neighbours if nb.id in self._epochs}
        out = []
        for (j, epoch), (s, at) in sorted(self.obstacle_claims.items()):
            if j == self.id or (j, epoch) in used or now - at > self.peers.timeout_s:
                continue
            gone = self.peers.gone_at(j)
            if gone is not None and gone >= at:
                continue
            out.append(Neighbour(j, s.point, s.radius, OBSTACLE_WEIGHT, 0.0, at, ()))
        return out

    def silent_peers(self, now: float, neighbours: list[Neighbour]) -> list[Neighbour]:
        """Peers that fell silent (older than the neighbour timeout, or their token went), as
        ``OBSTACLE_WEIGHT`` rows at their last point: a frozen or dead robot still stands
        somewhere near there. Its age (so the filter's disk, grown by v_top per second) stops
        at ``SILENT_MOTION_S``, by which its drive's watchdog has stopped it. Kept while the
        peer table keeps it (``drop_stale``), unless its id is among ``neighbours`` again."""
        live = {nb.id for nb in neighbours}
        return [self._aged(Neighbour(j, e.state.point, e.state.radius, OBSTACLE_WEIGHT, 0.0,
                                     e.received), now, OBSTACLE_WEIGHT)
                for j, e in self.peers.silent(now) if j not in live]

    def ingest_poses(self, items: Iterable[tuple[str, bytes, float]]) -> None:
        """Validate the drive layer's poses and keep the newest."""
        for key, payload, at in items:
            msg = self.screen_pose(key, payload)
            if msg is None:
                continue
            if not self.seq.accept(msg, at):
                self.rejections.reject("replay", f"pose seq {msg.header.seq}")
                continue
            self.stats.accepted_pose += 1
            self._pose, self._pose_at = msg, at
            self._pose_measured = at - self._agent_seconds(self._wall_of(at) - msg.header.t,
                                                           self.pose_timeout_s)
            self.own_delay.applied(msg.cmd_seq, self._pose_measured)
            self.timeline.pose(msg.stamp, msg.cmd_seq)

    def peer_gone(self, robot: int, at: float) -> None:
        """Peer ``robot``'s liveliness token disappeared at ``at`` (agent clock, s)."""
        self.peers.token_gone(robot, at)
        self.seq.forget("state", robot)
        self._epochs.pop(robot, None)

    def drop_stale(self, now: float) -> int:
        """Forget peers silent for a minute (memory bound); returns how many."""
        n = self.peers.drop_stale(now)
        for c in [c for c, (_, at) in self.obstacle_claims.items()
                  if now - at > self.peers.timeout_s]:
            del self.obstacle_claims[c]
        for j in [j for j, (_, at) in self._epochs.items() if now - at > self.peers.timeout_s]:
            del self._epochs[j]
        known = set(self.peers.ids())
        for j in [j for j in self._sent_at if j not in known]:
            del self._sent_at[j]
        for j in [j for j in self._promised if j not in known]:
            del self._promised[j]
        for j in self.limiter.held():
            if j not in known:
                self.limiter.forget(j)
        return n

    def bounded_neighbours(self, neighbours: list[Neighbour]) -> list[Neighbour]:
        """``neighbours`` with the weight and delta each may bring into this step
        (``ExchangeLimiter``: unchanged for honest ones)."""
        w, d = self.state.weight.w, self._own_delta()
        out = []
        for nb in neighbours:
            bw, bd = self.limiter.bounded(nb.id, nb.weight, nb.delta, w, d)
            if bw != nb.weight or bd != nb.delta:
                nb = Neighbour(nb.id, nb.position, nb.radius, bw, bd, nb.stamp, nb.neighbours)
            out.append(nb)
        return out

    # -- one step ---------------------------------------------------------------------------

    def _cmd(self, v: float, omega: float) -> tuple[str, bytes]:
        header = self._headers.next()
        self._last_cmd_seq = header.seq
        return self._keys["cmd"], wire.encode(wire.Cmd(header, v, omega))

    def stop_message(self) -> tuple[str, bytes]:
        """A (0, 0) command, sent on shutdown and whenever the agent cannot step."""
        out = self._cmd(0.0, 0.0)
        self.timeline.sent(self._last_cmd_seq, (0.0, 0.0), self.state.heading)
        return out

    def tick(self, now: float, gossip: Iterable[tuple[str, bytes, float]] = (),
             poses: Iterable[tuple[str, bytes, float]] = ()) -> TickResult:
        """One control step at ``now`` (agent clock, s)."""
        self.ingest_gossip(gossip)
        self.ingest_poses(poses)
        pose = self._pose
        if pose is None or now - self._pose_at > self.pose_timeout_s:
            self.stats.no_pose += 1
            return TickResult([self.stop_message()], False, 0.0, 0.0, 0)
        if now < 0.0:
            return self._before_start(pose, now)
        spread, delay = self.own_delay.delays(now, self._pose_measured)
        neighbours, rows, left = self.filter_rows(now, delay)
        # The drive names the command its twist was executed under: an older one than the last
        # sent, or none (-2: the drive held the robot), means the sample would pair y and pdot
        # of different instants (eq. 24). -1: the drive cannot tell; pair as before.
        # With an estimator that follows the drive's timeline the twist is paired with the
        # command the pose names, whichever it is, and the lag runs through the drive's
        # intervals (``DriveTimeline.pieces``); no new pose since the last step: no sample.
        pieces = None
        if self._timed and pose.cmd_seq != -1:
            pieces = self.timeline.pieces()
            paired = pieces is not None
        else:
            paired = pose.cmd_seq == -1 or pose.cmd_seq == self._last_cmd_seq
        if not paired:
            self.stats.unpaired += 1
        try:
            cap = min(self.commitment.cap(now), self._pace(now, pose, rows, delay))

            def run(cut_m: float | None) -> StepResult:
                return self.agent.step(self.state, (pose.x, pose.y, pose.theta),
                                       (pose.v, pose.omega), pose.radius, rows, now,
                                       estimate=paired, delays=(spread, left), speed_cap=cap,
                                       cut_m=cut_m, pieces=pieces)

            res = run(None) if self.step_law is None else \
                self.step_law(run, self.state, neighbours, float(pose.radius), now)
        except Exception as exc:  # never let one bad step end the loop: stop and report
            self.stats.step_errors += 1
            self.rejections.reject("step_error", f"{type(exc).__name__}: {str(exc)[:200]}")
            if self.stats.step_errors == 1:
                log.exception("first failed step (the robot is stopped while steps fail)")
            return TickResult([self.stop_message()], False, 0.0, 0.0, len(neighbours))
        self.state = res.state
        self.timeline.mark()
        self.last_neighbours = neighbours
        self.stats.steps += 1
        self.stats.filtered += bool(res.diagnostics["guarded"])
        self.stats.braked += bool(res.diagnostics["braked"])
        self.stats.capped += bool(res.diagnostics["capped"])
        self.last_result = res
        try:
            speed = math.hypot(*res.command.point_velocity)
            # The promise covers this step's command and those that may still run before it.
            promise = self.commitment.commit(now, max(self.own_delay.running_speed(now), speed))
            told = (self.state_key((float(res.point[0]), float(res.point[1]))),
                    wire.encode(self._state_of(res, pose, promise)))
            out = [self._cmd(float(res.v), float(res.omega)), told]
            self.timeline.sent(self._last_cmd_seq, res.state.command, res.state.heading)
            self.own_delay.sent(self._last_cmd_seq, now, speed)
        except Exception as exc:  # e.g. a non-finite figure: say nothing wrong, stop the robot
            self.stats.encode_errors += 1
            self.rejections.reject("encode_error", f"{type(exc).__name__}: {str(exc)[:200]}")
            return TickResult([self.stop_message()], False, 0.0, 0.0, len(neighbours))
        return TickResult(out, True, float(res.v), float(res.omega), len(neighbours))

    def _state_of(self, res: StepResult, pose: wire.Pose,
                  promise: tuple[float, float]) -> wire.State:
        """The gossip of a step: P, r_i, w_i, delta_i, the cell's neighbours, diagnostics and
        the speed ``promise`` (`SpeedCommitment.commit`)."""
        cell = res.cell
        area = 0.0 if cell is None else float(cell.area)
        mass, cost = area, 0.0
        if cell is not None:
            m = cell.moments(self.agent.density)
            mass, cost = float(m.mass), float(m.second - cell.weight * m.mass)
        return wire.State(
            self._headers.next(), point=(float(res.point[0]), float(res.point[1])),
            radius=float(pose.radius), weight=float(res.weight), delta=float(res.delta),
            neighbours=res.state.cell_neighbours,
            target=(float(res.target[0]), float(res.target[1])),
            k_hat=(float(res.k_hat[0]), float(res.k_hat[1])), area=area, mass=mass, cost=cost,
            speed_bound=promise[0], accel_bound=promise[1])

    def _before_start(self, pose: wire.Pose, now: float) -> TickResult:
        """Before scenario time 0 (a launcher's common start): hold the robot and tell the
        neighbours where it is, without stepping. Every agent then knows every other's initial
        point, weight and delta when the first step comes, as in the lockstep world's step 0."""
        px, py = (float(v) for v in offset_point((pose.x, pose.y, pose.theta),
                                                  self.agent.params.control.l))
        st = self.state
        assert st.k_hat is not None  # Agent.initial_state and every step set it
        self.stats.before_start += 1
        self.timeline.mark()
        try:
            promise = self.commitment.commit(now, self.own_delay.running_speed(now))
            state = wire.State(
                self._headers.next(), point=(px, py), radius=float(pose.radius),
                weight=float(st.weight.w), delta=float(self.agent.delta(st)), neighbours=(),
                target=(px, py), k_hat=(float(st.k_hat[0]), float(st.k_hat[1])), area=0.0,
                mass=0.0, cost=0.0, speed_bound=promise[0], accel_bound=promise[1])
            gossip = [(self.state_key((px, py)), wire.encode(state))]
        except Exception as exc:  # as in tick: count, and hold the robot without gossip
            self.stats.encode_errors += 1
            self.rejections.reject("encode_error", f"{type(exc).__name__}: {str(exc)[:200]}")
            gossip = []
        return TickResult([self.stop_message(), *gossip], False, 0.0, 0.0, 0)

    # -- diagnostics ------------------------------------------------------------------------

    def status_values(self, extra: dict[str, float | int] | None = None) -> dict[str, float | int]:
        """Counters and figures for a status message: only finite numbers, at most
        ``MAX_STATUS_VALUES`` (the rejection counts ``rej_<reason>`` fill what is left, by
        name); what is left out is counted in ``status_dropped``."""
        s = self.stats
        k_hat = self.state.k_hat
        assert k_hat is not None  # Agent.initial_state and every step set it
        vals: dict[str, float | int] = {
            "steps": s.steps, "no_pose": s.no_pose, "before_start": s.before_start,
            "step_errors": s.step_errors, "encode_errors": s.encode_errors,
            "off_clock_state": s.off_clock_state,
            "duplicate_id": s.duplicate_id, "unpaired": s.unpaired,
            "accepted_state": s.accepted_state,
            "accepted_pose": s.accepted_pose, "rejected": self.rejections.total,
            "latency_outliers": s.latency_outliers,
            "filtered": s.filtered, "braked": s.braked, "capped": s.capped,
            "exchange_rate_limited": self.limiter.rate_limited,
            "exchange_clamped": self.limiter.clamped,
            "weight": float(self.state.weight.w),
            "k_hat_x": float(k_hat[0]), "k_hat_y": float(k_hat[1]),
            "neighbours": len(self.state.cell_neighbours),
        }
        if s.latencies:
            lat = np.asarray(s.latencies)
            vals["gossip_latency_p50_ms"] = float(np.percentile(lat, 50) * 1e3)
            vals["gossip_latency_p99_ms"] = float(np.percentile(lat, 99) * 1e3)
        if extra:
            vals.update(extra)
        given = len(vals)
        vals = finite_values(vals)
        dropped = given - len(vals)
        while len(vals) >= MAX_STATUS_VALUES:  # extras alone too many: keep room for the count
            vals.popitem()
            dropped += 1
        vals["status_dropped"] = 0
        for reason, n in sorted(self.rejections.counts.items()):
            if len(vals) >= MAX_STATUS_VALUES:
                dropped += 1
            else:
                vals[f"rej_{reason}"] = n
        vals["status_dropped"] = dropped
        s.status_dropped += dropped
        return vals

    def status_message(self, extra: dict[str, float | int] | None = None) -> tuple[str, bytes]:
        """The status message (role "agent") to publish."""
        msg = wire.Status(self._headers.next(), "agent", self.status_values(extra))
        return self._keys["status"], wire.encode(msg)


#: The int range msgpack and the status decoder carry.
_INT_RANGE = (-(2**63), 2**64 - 1)


def finite_values(values: dict[str, float | int]) -> dict[str, float | int]:
    """The entries of ``values`` a status message can carry: ints in msgpack's range and finite
    floats (numpy scalars converted); names of at most 64 characters. Others are left out."""
    out: dict[str, float | int] = {}
    for name, v in values.items():
        if not isinstance(name, str) or len(name) > 64 or isinstance(v, bool):
            continue
        if isinstance(v, (int, np.integer)):
            if _INT_RANGE[0] <= int(v) <= _INT_RANGE[1]:
                out[name] = int(v)
        elif isinstance(v, (float, np.floating)) and math.isfinite(v):
            out[name] = float(v)
    return out
