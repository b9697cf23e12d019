"""CPU seconds per phase of a host's periods, per agent-step (``swarm host --cpu-report``).

A host of several agents (``swarm.host``) runs every period on one thread, so the thread's CPU
time (``time.thread_time``, s) split by phase says where an agent-step's cost goes whatever the
machine's load: waiting for a core is not counted, only the work. ``PhaseCpu.lap(phase)``
charges the CPU time since the previous lap to ``phase``, in one period of ``SAMPLE_EVERY``;
``NO_CPU`` does nothing (one agent per process, ``swarm agent``, times nothing). The process's
own CPU time (``os.times``: every thread, zenoh's included) is reported beside it.

Phases (the order of a period): ``receive`` (the host's pump: each sample handed to the agents'
inboxes, which decode and screen it), ``liveliness`` (tokens that went), ``ingest`` (the
screened states into the peer table: sequence, epoch, exchange bounds), ``step`` (the
neighbours' rows, ``Agent.step``: cell, estimator, control, safety, and the state's encoding),
``gossip`` (local gossip: beacons in, the certificate, the tiles, the beacon out), ``publish``
(the puts) and ``status`` (the status message, 1 Hz).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

#: The phases of a period, in order (see the module docstring).
PHASES = ("receive", "liveliness", "ingest", "step", "gossip", "publish", "status")


class NoCpu:
    """Times nothing (``swarm agent``: the single agent's loop is unchanged)."""

    def start(self) -> None:
        """Nothing."""

    def lap(self, phase: str) -> None:
        """Nothing."""

    def count(self, stepped: bool) -> None:
        """Nothing."""


NO_CPU = NoCpu()


#: One period in this many is timed by phase (``PhaseCpu``): reading a thread's CPU clock is a
#: system call (15 us here, nearly 200 us under load), and 8 of them per period would weigh on
#: what they measure.
SAMPLE_EVERY = 8


class PhaseCpu(NoCpu):
    """Thread CPU seconds per phase (``PHASES``) of the thread that calls it, over one period
    in ``every`` (``start`` begins a period: the periods of a host's agents come in turn, so
    the sample takes each agent alike), and the steps of every period and of those timed."""

    def __init__(self, every: int = SAMPLE_EVERY) -> None:
        if not (isinstance(every, int) and every >= 1):
            raise ValueError(f"every: must be an integer >= 1, got {every!r}")
        self.every = every
        self.restart()

    def start(self) -> None:
        """Begin a period: timed if it is the ``every``-th since the last timed one."""
        self._n += 1
        self._timing = self._n % self.every == 0
        if self._timing:
            self._last = time.thread_time()

    def lap(self, phase: str) -> None:
        """Charge the thread's CPU time since the last lap (or ``start``) to ``phase``, in a
        timed period."""
        if self._timing:
            now = time.thread_time()
            self.seconds[phase] += now - self._last
            self._last = now

    def count(self, stepped: bool) -> None:
        """One agent period ran; ``stepped``: its node made a step."""
        self.periods += 1
        self.steps += bool(stepped)
        if self._timing:
            self.timed_steps += bool(stepped)

    def restart(self) -> None:
        """Forget what was counted (the host's start: what came before is loading)."""
        self.seconds: dict[str, float] = dict.fromkeys(PHASES, 0.0)
        self.steps = 0  # agent-steps made (``AgentNode`` stepped)
        self.periods = 0  # agent periods run (steps, and periods without a pose or before 0)
        self.timed_steps = 0  # steps of the periods timed by phase
        self._n = 0
        self._timing = False
        self._last = 0.0
        self._process0 = _process_cpu_s()

    def report(self) -> dict:
        """The figures since ``restart``: CPU s per phase (of the timed periods), ms per
        agent-step per phase and in total (the thread's, over the timed steps), and the whole
        process's CPU (every thread) per agent-step (over every step)."""
        timed = max(1, self.timed_steps)
        thread = sum(self.seconds.values())
        process = _process_cpu_s() - self._process0
        return {
            "agent_steps": self.steps, "periods": self.periods, "timed_steps": self.timed_steps,
            "thread_cpu_s": round(thread, 6), "process_cpu_s": round(process, 6),
            "cpu_s": {k: round(v, 6) for k, v in self.seconds.items()},
            "ms_per_agent_step": {**{k: round(1e3 * v / timed, 4)
                                     for k, v in self.seconds.items()},
                                  "total": round(1e3 * thread / timed, 4),
                                  "process": round(1e3 * process / max(1, self.steps), 4)},
        }


def _process_cpu_s() -> float:
    """User plus system CPU seconds of this process (every thread)."""
    t = os.times()
    return t.user + t.system


def write_report(path: Path, report: dict) -> None:
    """Write ``report`` as JSON to ``path`` (atomically: a reader never sees half of it)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(report, indent=1, sort_keys=True))
    os.replace(tmp, path)


def merge_reports(reports: list[dict]) -> dict | None:
    """Several hosts' reports as one: CPU s summed, ms per agent-step over all their steps;
    None without any."""
    if not reports:
        return None
    steps = sum(int(r.get("agent_steps", 0)) for r in reports)
    timed = max(1, sum(int(r.get("timed_steps", 0)) for r in reports))
    secs = {k: sum(float(r.get("cpu_s", {}).get(k, 0.0)) for r in reports) for k in PHASES}
    thread = sum(float(r.get("thread_cpu_s", 0.0)) for r in reports)
    process = sum(float(r.get("process_cpu_s", 0.0)) for r in reports)
    return {"hosts": len(reports), "agent_steps": steps, "timed_steps": timed,
            "ms_per_agent_step": {**{k: round(1e3 * v / timed, 4) for k, v in secs.items()},
                                  "total": round(1e3 * thread / timed, 4),
                                  "process": round(1e3 * process / max(1, steps), 4)}}
