"""Several agents in one process on one Zenoh session (``swarm host``), for big simulated fleets.

Each agent is a whole ``swarm.runtime.AgentProcess``, the same code one robot runs: its own
subscriptions, publishers, liveliness token, peer table, state and clock phase. They share the
session (one set of links to the world and the other processes; zenoh delivers a sample once
per session) and one thread that runs their periods. The session is a
``swarm.transport.SharedBus``: one zenoh subscriber per key expression for all the agents that
want it (every state, beacon and token, the tiles neighbours share), since zenoh-python gives
each callback subscriber a thread of its own.

The thread keeps a heap of the agents' next ticks (monotonic s) and runs whichever is due, each
agent's period through ``AgentProcess.iterate``, so every agent keeps its own phase and counts
its own deadline misses. An exception out of one agent's period is counted on that agent
(``host_crashes`` in its status), the agent is told to stop its robot and its schedule moves on;
the other agents are not touched. SIGINT or SIGTERM ends every agent (each sends its stop
commands and last status), then the session; a killed process takes every token with it, so the
peers drop all of its agents (liveliness).

With local gossip, a hosted agent hears only what it needs from the start
(``AgentProcess(hosted=True)``): while waiting for the start it beacons and bootstraps its
tiles from the beacons heard (``AgentProcess.pre_start``, ``TileGossip.bootstrap``), and it
drops at its screen the states from beyond its subscribed radius (``TileGossip.keep_near``).

One agent per process (``swarm agent``) stays what robots run; this is for simulation only.
"""

from __future__ import annotations

import heapq
import logging
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from . import wire
from .config import AgentConfig
from .cpu import PhaseCpu, write_report
from .plausibility import StaticMemo
from .runtime import AgentProcess, read_start_file, run_session
from .transport import SharedBus

log = logging.getLogger(__name__)


#: Seconds between two looks at the start file (the samples are handed on meanwhile).
START_POLL_S = 0.02
#: Wall seconds between two calls of the agents' ``pre_start`` before time 0.
PRE_START_POLL_S = 0.1


class HostError(ValueError):
    """The agents' configs cannot share one process (the message names the key)."""


def check_host_configs(cfgs: Sequence[AgentConfig]) -> None:
    """The configs of one host's agents: at least one, distinct robots, and the same fleet,
    Zenoh session, start (file or time) and time scale (one session, one clock axis);
    HostError otherwise."""
    if not cfgs:
        raise HostError("a host needs at least one agent config")
    robots = [c.robot for c in cfgs]
    twice = sorted({r for r in robots if robots.count(r) > 1})
    if twice:
        raise HostError(f"robot: {twice} named by more than one config")
    first = cfgs[0]
    for c in cfgs[1:]:
        for name in ("fleet", "zenoh", "start_file", "start_time", "time_scale"):
            if getattr(c, name) != getattr(first, name):
                raise HostError(f"{name}: robot {c.robot} has {getattr(c, name)!r}, robot "
                                f"{first.robot} {getattr(first, name)!r} (one host, one "
                                f"session and clock)")


class AgentHost:
    """The agents of ``cfgs`` on one session; ``run(bus)`` until ``stop`` is set."""

    def __init__(self, cfgs: Sequence[AgentConfig], cpu_report: Path | None = None,
                 profile: Path | None = None) -> None:
        check_host_configs(cfgs)
        self.cfgs = list(cfgs)
        self.agents = [AgentProcess(c, hosted=True) for c in self.cfgs]
        #: CPU time of the periods by phase (``swarm.cpu``), written to ``cpu_report`` at the
        #: end when given.
        self.cpu = PhaseCpu()
        self.cpu_report = cpu_report
        self.profile = profile  # where to dump a cProfile of the periods (a tool), or None
        #: The receiver-independent bounds of each peer state, computed once for all the
        #: agents (``swarm.plausibility.StaticMemo``; with ``wire``'s decode memo).
        self.screen_memo = StaticMemo()
        for a in self.agents:
            a.cpu = self.cpu
            a.node.share_screen(self.screen_memo)
        self._stop = threading.Event()
        self.stop = self._stop

    @property
    def stop(self) -> threading.Event:
        """Set to end every agent (``run_session`` installs its signal's event here)."""
        return self._stop

    @stop.setter
    def stop(self, event: threading.Event) -> None:
        self._stop = event
        for a in self.agents:
            a.stop = event

    def run(self, bus: SharedBus) -> int:
        """Declare every agent on ``bus`` (one subscriber per key for all of them), wait for
        the fleet's start, run their periods in tick order until ``stop``, each after handing
        the agents what arrived (``SharedBus.pump``); then each agent's stop commands and last
        status. 0."""
        wire.enable_decode_memo()  # the agents screen the same samples: decode each once
        for a in self.agents:
            a.declare(bus)
        start = None
        first = self.cfgs[0]
        pre_due = 0.0
        while first.start_file is not None and start is None:
            bus.pump()  # the tokens and states heard meanwhile
            if time.monotonic() >= pre_due:  # local gossip: beacons, tiles from the beacons
                pre_due = time.monotonic() + PRE_START_POLL_S
                for a in self.agents:
                    a.pre_start(bus)
            start = read_start_file(first.start_file)
            if start is None and self.stop.wait(START_POLL_S):
                return 0
        for a in self.agents:
            a.begin(start)
        log.info("host of %d agents (robots %s) up", len(self.agents),
                 ",".join(str(c.robot) for c in self.cfgs))
        due = [(a.next_tick, k) for k, a in enumerate(self.agents)]
        heapq.heapify(due)
        cpu = self.cpu
        cpu.restart()
        prof = None
        if self.profile is not None:
            import cProfile

            prof = cProfile.Profile()
            prof.enable()
        early = any(a.tiles is not None and a.tiles.params.bootstrap for a in self.agents)
        pre_due = 0.0
        try:
            while not self.stop.is_set():
                at, k = due[0]
                wait = max(0.0, at - time.monotonic())
                if self.stop.wait(min(wait, START_POLL_S) if early else wait):
                    break
                if early:  # before time 0: the start told, beacons, tiles from the beacons
                    bus.pump()
                    if time.monotonic() >= pre_due:
                        pre_due = time.monotonic() + PRE_START_POLL_S
                        for a in self.agents:
                            a.pre_start(bus)
                    early = self.agents[0].clock.now() < 0.0
                    if time.monotonic() < at:
                        continue
                heapq.heappop(due)
                a = self.agents[k]
                cpu.start()
                try:
                    bus.pump()
                    cpu.lap("receive")
                    a.iterate(bus)
                except Exception as exc:  # one agent's fault: the others go on
                    a.crashed(bus, exc)
                heapq.heappush(due, (a.next_tick, k))
        finally:
            if prof is not None:
                prof.disable()
                try:
                    prof.dump_stats(str(self.profile))
                except OSError as exc:
                    log.warning("could not write the profile %s: %s", self.profile, exc)
            self._report()
            for a in self.agents:
                a.finish(bus)
        return 0

    def _report(self) -> None:
        """Log the CPU per agent-step by phase, and write it to ``cpu_report`` if given (a
        failed write is logged: the agents still stop)."""
        report = self.cpu.report()
        per = report["ms_per_agent_step"]
        log.info("host CPU per agent-step (ms, %d steps): %s", report["agent_steps"],
                 ", ".join(f"{k} {v:.3f}" for k, v in per.items()))
        if self.cpu_report is not None:
            try:
                write_report(self.cpu_report, {**report, "robots": [c.robot for c in self.cfgs]})
            except OSError as exc:
                log.warning("could not write the CPU report %s: %s", self.cpu_report, exc)


def run_host(cfgs: Sequence[AgentConfig], cpu_report: Path | None = None,
             profile: Path | None = None) -> int:
    """Build the agents of ``cfgs``, open their one session (the configs' ``[zenoh]``), run
    until SIGINT/SIGTERM, close; the exit code. ``cpu_report``: where to write the CPU per
    agent-step by phase (``swarm.cpu``); ``profile``: where to dump a cProfile of the host's
    thread (the periods and the pump; a tool, it slows the host down)."""
    check_host_configs(cfgs)
    robots = ",".join(str(c.robot) for c in cfgs)

    return run_session(lambda: AgentHost(cfgs, cpu_report, profile), cfgs[0].zenoh,
                       f"host of robots {robots}", SharedBus)
