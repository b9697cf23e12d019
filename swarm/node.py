"""One agent's per-step logic between the wire and ``Agent.step``, with no I/O and no clock.

``AgentNode.tick(now, gossip, poses)`` takes what arrived since the last step (raw key and payload
pairs with their delivery times, s on the agent's clock), validates and sequence-checks every
message, keeps the peer table, runs the algorithm on the newest pose, and returns the
messages to publish (key, bytes). The process around it (``swarm.runtime``) only moves bytes and
keeps time, so this is tested without a network and runs the same in every setting.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Literal, overload

import numpy as np

from . import keys, wire
from .agent import Agent, AgentState, StepResult
from .control import offset_point
from .neighbours import PeerTable
from .ratelog import RejectionLog

log = logging.getLogger(__name__)

#: Gossip latencies kept for the percentiles of the status message.
LATENCY_WINDOW = 2048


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
    latencies: deque = field(default_factory=lambda: deque(maxlen=LATENCY_WINDOW))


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
    wall time stamped into outgoing headers.
    """

    def __init__(self, fleet: str, agent: Agent, *, neighbour_timeout_s: float,
                 pose_timeout_s: float, epoch_ns: int, wall_clock, wall_of,
                 initial_weight: float = 0.0) -> None:
        self.fleet = keys.check_fleet(fleet)
        self.agent = agent
        self.id = agent.id
        self.peers = PeerTable(agent.id, neighbour_timeout_s)
        self.pose_timeout_s = float(pose_timeout_s)
        self.state: AgentState = agent.initial_state(initial_weight)
        self.seq = wire.SequenceFilter(stale_s=min(neighbour_timeout_s, 1.0))
        self.rejections = RejectionLog(log)
        self.stats = NodeStats()
        self._headers = wire.Sequencer(agent.id, epoch_ns, wall_clock)
        self._wall_clock = wall_clock
        self._wall_of = wall_of
        self._pose: wire.Pose | None = None
        self._last_cmd_seq = -1
        self._pose_at = -math.inf
        self._keys = {name: keys.topic(fleet, agent.id, name) for name in ("state", "cmd",
                                                                             "status")}
        self._pose_key = keys.topic(fleet, agent.id, "pose")
        self.last_result: StepResult | None = None

    def rebase(self, wall_of) -> None:
        """Use a new clock mapping (the fleet's start time became known)."""
        self._wall_of = wall_of

    # -- incoming ---------------------------------------------------------------------------

    @overload
    def _decode(self, key: str, payload, topic: Literal["state"]) -> wire.State | None: ...
    @overload
    def _decode(self, key: str, payload, topic: Literal["pose"]) -> wire.Pose | None: ...
    def _decode(self, key: str, payload, topic: str) -> wire.Message | None:
        """The validated message of a received sample (already decoded when screened)."""
        if isinstance(payload, wire.MESSAGE_CLASSES[topic]):
            return payload
        try:
            return wire.decode_sample(key, payload, self.fleet, topic, self._wall_clock())
        except wire.WireError as exc:
            self.rejections.reject(exc.reason, f"on {key[:80]}: {exc}")
            return None

    def screen_state(self, key: str, payload: bytes) -> wire.State | None:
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
            h = msg.header
            if h.id == self.id:
                if h.epoch != self._headers.epoch:
                    self.stats.duplicate_id += 1
                    self.rejections.reject("duplicate_id",
                                           f"another process publishes as robot {self.id}")
                continue
            if not self.seq.accept(msg, at):
                self.rejections.reject("replay", f"from robot {h.id} seq {h.seq}")
                continue
            if not self.peers.update(msg, at):
                self.rejections.reject("table_full", f"robot {h.id}")
                continue
            self.stats.accepted_state += 1
            self.stats.latencies.append(self._wall_of(at) - h.t)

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

    def peer_gone(self, robot: int, at: float) -> None:
        """Peer ``robot``'s liveliness token disappeared at ``at`` (agent clock, s)."""
        self.peers.token_gone(robot, at)
        self.seq.forget("state", robot)

    # -- one step ---------------------------------------------------------------------------

    def _cmd(self, v: float, omega: float) -> tuple[str, bytes]:
        header = self._headers.next()
        self._last_cmd_seq = header.seq
        return self._keys["cmd"], wire.encode(wire.Cmd(header, v, omega))

    def stop_message(self) -> tuple[str, bytes]:
        """A (0, 0) command, sent on shutdown and whenever the agent cannot step."""
        return self._cmd(0.0, 0.0)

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
            return self._before_start(pose)
        neighbours = self.peers.fresh(now)
        # The drive names the command its twist was executed under: an older one than the last
        # sent, or none (-2: the drive held the robot), means the sample would pair y and pdot
        # of different instants (eq. 24). -1: the drive cannot tell; pair as before.
        paired = pose.cmd_seq == -1 or pose.cmd_seq == self._last_cmd_seq
        if not paired:
            self.stats.unpaired += 1
        try:
            res = self.agent.step(self.state, (pose.x, pose.y, pose.theta),
                                  (pose.v, pose.omega), pose.radius, neighbours, now,
                                  estimate=paired)
        except Exception as exc:  # never let one bad step end the loop: stop and report
            self.stats.step_errors += 1
            self.rejections.reject("step_error", f"{type(exc).__name__}: {str(exc)[:200]}")
            if self.stats.step_errors == 1:
                log.exception("first failed step (the robot is stopped while steps fail)")
            return TickResult([self.stop_message()], False, 0.0, 0.0, len(neighbours))
        self.state = res.state
        self.stats.steps += 1
        self.last_result = res
        cell = res.cell
        area = 0.0 if cell is None else float(cell.area)
        density = self.agent.density
        mass, cost = area, 0.0
        if cell is not None:
            m = cell.moments(density)
            mass, cost = float(m.mass), float(m.second - cell.weight * m.mass)
        state = wire.State(
            self._headers.next(), point=(float(res.point[0]), float(res.point[1])),
            radius=float(pose.radius), weight=float(res.weight), delta=float(res.delta),
            neighbours=res.state.cell_neighbours,
            target=(float(res.target[0]), float(res.target[1])),
            k_hat=(float(res.k_hat[0]), float(res.k_hat[1])), area=area, mass=mass, cost=cost)
        out = [self._cmd(float(res.v), float(res.omega)), (self._keys["state"], wire.encode(state))]
        return TickResult(out, True, float(res.v), float(res.omega), len(neighbours))

    def _before_start(self, pose: wire.Pose) -> TickResult:
        """Before scenario time 0 (a launcher's common start): hold the robot and tell the
        neighbours where it is, without stepping. Every agent then knows every other's initial
        point, weight and delta when the first step comes, as in the lockstep world's step 0."""
        px, py = (float(v) for v in offset_point((pose.x, pose.y, pose.theta),
                                                  self.agent.params.control.l))
        st = self.state
        assert st.k_hat is not None  # Agent.initial_state and every step set it
        self.stats.before_start += 1
        state = wire.State(
            self._headers.next(), point=(px, py), radius=float(pose.radius),
            weight=float(st.weight.w), delta=float(self.agent.delta(st)), neighbours=(),
            target=(px, py), k_hat=(float(st.k_hat[0]), float(st.k_hat[1])), area=0.0,
            mass=0.0, cost=0.0)
        return TickResult([self.stop_message(), (self._keys["state"], wire.encode(state))],
                          False, 0.0, 0.0, 0)

    # -- diagnostics ------------------------------------------------------------------------

    def status_values(self, extra: dict[str, float | int] | None = None) -> dict[str, float | int]:
        """Counters and figures for a status message."""
        s = self.stats
        k_hat = self.state.k_hat
        assert k_hat is not None  # Agent.initial_state and every step set it
        vals: dict[str, float | int] = {
            "steps": s.steps, "no_pose": s.no_pose, "before_start": s.before_start,
            "step_errors": s.step_errors,
            "duplicate_id": s.duplicate_id, "unpaired": s.unpaired,
            "accepted_state": s.accepted_state,
            "accepted_pose": s.accepted_pose, "rejected": self.rejections.total,
            "weight": float(self.state.weight.w),
            "k_hat_x": float(k_hat[0]), "k_hat_y": float(k_hat[1]),
            "neighbours": len(self.state.cell_neighbours),
        }
        if s.latencies:
            lat = np.asarray(s.latencies)
            vals["gossip_latency_p50_ms"] = float(np.percentile(lat, 50) * 1e3)
            vals["gossip_latency_p99_ms"] = float(np.percentile(lat, 99) * 1e3)
        for reason, n in sorted(self.rejections.counts.items())[:16]:
            vals[f"rej_{reason}"] = n
        if extra:
            vals.update(extra)
        return vals

    def status_message(self, extra: dict[str, float | int] | None = None) -> tuple[str, bytes]:
        """The status message (role "agent") to publish."""
        msg = wire.Status(self._headers.next(), "agent", self.status_values(extra))
        return self._keys["status"], wire.encode(msg)
