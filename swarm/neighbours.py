"""The peer table of one agent: the newest accepted state of every peer, with staleness.

Pure (times are given by the caller, in the agent's clock, s). A peer takes part in the cell
computation while (1) its newest state is at most ``timeout_s`` old and (2) its liveliness token
has not disappeared since that state arrived. A peer whose token went, or that fell silent,
rejoins with its next state. The table holds at most ``max_peers`` peers; states from more are
rejected and counted (a flood of invented ids cannot grow memory).
"""

from __future__ import annotations

from dataclasses import dataclass

from .agent import Neighbour
from .wire import State


@dataclass(frozen=True, slots=True)
class Entry:
    """A peer's newest accepted state and when it arrived (agent clock, s)."""

    state: State
    received: float


class PeerTable:
    """Newest state per peer id for agent ``me``."""

    def __init__(self, me: int, timeout_s: float, max_peers: int = 1024) -> None:
        if not timeout_s > 0:
            raise ValueError(f"timeout_s: must be > 0, got {timeout_s!r}")
        self.me = int(me)
        self.timeout_s = float(timeout_s)
        self.max_peers = int(max_peers)
        self._entries: dict[int, Entry] = {}
        self._gone: dict[int, float] = {}
        self.rejected_full = 0

    def update(self, state: State, received: float) -> bool:
        """Store a validated, sequence-checked state of a peer; False if the table is full."""
        j = state.header.id
        if j not in self._entries and len(self._entries) >= self.max_peers:
            self.rejected_full += 1
            return False
        self._entries[j] = Entry(state, float(received))
        return True

    def token_gone(self, robot: int, at: float) -> None:
        """Robot ``robot``'s liveliness token disappeared at time ``at``."""
        self._gone[int(robot)] = float(at)

    def gone_at(self, robot: int) -> float | None:
        """When robot ``robot``'s liveliness token last disappeared, or None."""
        return self._gone.get(int(robot))

    def ids(self) -> list[int]:
        """Every peer id ever stored (fresh or not)."""
        return sorted(self._entries)

    def is_fresh(self, robot: int, now: float) -> bool:
        """Whether peer ``robot`` takes part in the cell computation at ``now``."""
        e = self._entries.get(robot)
        if e is None or now - e.received > self.timeout_s:
            return False
        gone = self._gone.get(robot)
        return gone is None or gone < e.received

    def fresh(self, now: float) -> list[Neighbour]:
        """The peers that take part at ``now``, as ``swarm.agent.Neighbour`` (stamp = arrival)."""
        out = []
        for j in sorted(self._entries):
            if j == self.me or not self.is_fresh(j, now):
                continue
            s = self._entries[j].state
            out.append(Neighbour(j, s.point, s.radius, s.weight, s.delta,
                                 self._entries[j].received, s.neighbours))
        return out

    def silent(self, now: float) -> list[tuple[int, Entry]]:
        """The peers kept but not taking part at ``now`` (silent past the timeout, or their
        token went), with their newest entry, by id: robots that may still stand there."""
        return [(j, e) for j, e in sorted(self._entries.items())
                if j != self.me and not self.is_fresh(j, now)]

    def drop_stale(self, now: float, keep_s: float = 60.0) -> int:
        """Forget peers silent for more than ``keep_s`` (memory bound); returns how many."""
        old = [j for j, e in self._entries.items() if now - e.received > keep_s]
        for j in old:
            del self._entries[j]
            self._gone.pop(j, None)
        return len(old)
