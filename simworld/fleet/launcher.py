"""``simworld fleet``: a whole simulated fleet as separate OS processes on loopback.

The launcher:

1. writes one agent config per robot and picks free loopback ports;
2. starts ``simworld serve`` and one ``swarm agent`` process per robot, each with its own log;
3. waits until every process is up, shown by the agents' ``alive/agent`` and the world's
   ``alive/drive`` tokens, seen through a Zenoh session of its own;
4. fixes scenario time 0 a moment in the future, for all processes at once, by writing it to a
   start file that they all wait for;
5. runs the scenario's process faults (kill, freeze, restart) at their times;
6. stops the agents and then the world by PID (SIGTERM, then SIGKILL after a grace period);
7. returns the world's summary.json, extended with the network and loop statistics and the
   fault outcomes (``simworld.fleet.fault_metrics``).

With ``drive="kobuki"`` (``simworld fleet --drive kobuki``, a rehearsal of a deployment) every
robot also gets the real ``swarm-bridge kobuki`` process, on an emulated Kobuki that the world
process serves on a pty and moves with its physics (``simworld.process.kobuki_ports``): the
world starts first and opens the ptys (symlinks ``out/dev/kobuki-<id>``), the bridges start once
they exist, each with a config like the one ``deploy render`` writes (its initial pose, r0 = the
robot's radius; its watchdog and stall timeouts are wall-clock times, divided by the time
scale). A bridge listens on a port of its own and connects to its agent and to the world; the
``alive/drive`` tokens the launcher waits for are then the bridges'. At the end the agents stop
first, then the bridges (each writes a stop to its base), then the world.

Every child runs through ``swarm.lifeline``, so that it dies with the launcher, even
a SIGKILLed one: the world then writes its outputs marked cut short, the others end at once.

Topology: the world listens on one port. Each agent listens on its own port and connects to the
world and to the two agents started before it. Zenoh's gossip scouting completes the peer mesh;
multicast is off.

Across hosts (``HostPart``; docs/fleet.md, "One fleet on several hosts"): one launcher per host,
all with the same fleet name and scenario, each starting the agents of its share of the robots,
listening on that host's address. The head host's launcher also runs the world on a fixed port;
the others join it there (their agents connect to the world's endpoint, gossip scouting meshes
them with the agents of every host). The head waits until every robot of the scenario, on any
host, is up, fixes scenario time 0 and publishes it (with the end) on ``LAUNCH_KEY``, about
``LAUNCH_EVERY_S``; the other launchers write it to their own start file when it arrives. The
hosts' clocks must agree (NTP) to well within a control period. The head writes the fleet's
summary (it holds every agent's status, heard over Zenoh); another host writes ``part.json``
(its processes and their exits).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
import subprocess
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tomli_w import dumps

from simworld.outputs.report.files import clear_outputs, read_summary, write_json, write_text
from simworld.outputs.report.summary import summary_gaps
from simworld.process.kobuki_ports import R_MAX_M
from swarm import keys, lifeline, wire
from swarm.config import DEFAULT_ESTIMATOR
from swarm.cpu import merge_reports
from swarm.mission.faults import ProcessFault
from swarm.mission.scenario import Scenario, resolve_scenario
from swarm.transport import Bus, Inbox, Liveliness, ZenohSettings, endpoints, free_ports

log = logging.getLogger(__name__)

#: Seconds between "everyone is up" and scenario time 0.
START_MARGIN_S = 1.0
#: With several agents per process, at least this many seconds per robot: before time 0 each
#: hosted agent tells its start and beacons, and bootstraps its tiles from every robot's
#: beacon (``swarm.runtime.AgentProcess.pre_start``); 200 robots on 2 loaded cores did not
#: exchange their beacons within 1 s (docs/fleet.md, "What a hosted agent hears").
HOSTED_MARGIN_PER_ROBOT_S = 0.03
#: Seconds a process gets to exit after SIGTERM before SIGKILL.
GRACE_S = 10.0
#: Seconds a hung child gets to write its stacks (``lifeline.STACKS_SIGNAL``) before SIGKILL.
STACKS_WAIT_S = 0.5
#: Zenoh runtime of the children (``ZENOH_RUNTIME``, unless the caller set one): every runtime
#: on one worker thread. With 16 processes on 2 cores, zenoh's default pools (rx, tx, net, acc,
#: app threads in each process) only add threads that compete for the cores: measured on
#: paper-15, gossip p99 8.8-9.6 ms with the defaults and 5.7 ms with this, and 8.7% of a core
#: per agent instead of 9.6%.
CHILD_ZENOH_RUNTIME = ("(app: (worker_threads: 1), rx: (handover: app), "
                       "acc: (handover: app), tx: (handover: app), net: (handover: app))")




#: The key on which the head host's launcher publishes scenario time 0 and the end (JSON, wall
#: clock seconds) for the launchers of the other hosts; outside every robot's prefix
#: (``keys.parse`` gives None for it), so no agent or world subscriber sees it.
LAUNCH_KEY = "swarm/{fleet}/launch"
#: Seconds between two publications of the start on ``LAUNCH_KEY`` (a late launcher gets it).
LAUNCH_EVERY_S = 0.25
#: Seconds between "everyone is up" and scenario time 0 when the fleet spans hosts (the start
#: must reach the other launchers before it).
SPREAD_START_MARGIN_S = 2.0
#: Process faults that a launcher runs itself on one of its robots' agents; the others (the
#: injectors) run on the world's host.
AGENT_FAULTS = ("kill", "freeze", "restart", "duplicate_id")
#: Process faults run by an injector process (``simworld inject``, started with the fleet), and
#: the injector's ``--mode`` for each.
INJECTOR_MODES = {"flood": "flood", "nan_state": "nan", "spoof": "spoof", "hostile": "hostile"}


class FleetError(RuntimeError):
    """The fleet could not be started or run; the message says which process and why."""


@dataclass(frozen=True)
class HostPart:
    """This host's share of a fleet spread over several hosts (see the module docstring).

    robots: the robots whose agents run here; address: this host's address, on which its
    processes listen (an IP literal the other hosts can reach); world_port: the world's port
    when the world runs here (the head host; fixed, so the others can be told it); join: the
    world's endpoint (``tcp/HEAD:PORT``) when it runs on another host. Exactly one of
    ``world_port`` and ``join``."""

    robots: tuple[int, ...]
    address: str
    world_port: int | None = None
    join: str | None = None

    def __post_init__(self) -> None:
        if (self.world_port is None) == (self.join is None):
            raise ValueError("a host part either runs the world (world_port) or joins it "
                             "(join), not both or neither")
        if not self.robots:
            raise ValueError("a host part needs at least one robot")


def parse_robots(text: str) -> tuple[int, ...]:
    """Robot ids from ``"1-7"``, ``"1,3,5"`` or ``"1-3,9"`` (ValueError on anything else)."""
    ids: list[int] = []
    for item in (x.strip() for x in text.split(",")):
        lo, sep, hi = item.partition("-")
        if not lo.isdecimal() or (sep and not hi.isdecimal()):
            raise ValueError(f"robots: {text!r} is not a list like 1-7 or 1,3,5")
        a, b = int(lo), int(hi) if sep else int(lo)
        if b < a:
            raise ValueError(f"robots: {item!r} is an empty range")
        ids.extend(range(a, b + 1))
    if len(set(ids)) != len(ids):
        raise ValueError(f"robots: {text!r} names a robot twice")
    return tuple(ids)


@dataclass
class Child:
    """One started process: its role, robot id (None for the world), Popen and log file."""

    role: str
    robot: int | None
    popen: subprocess.Popen
    log_path: Path
    argv: list[str]  # the command line after ``python -m``: module and arguments
    faulted: bool = False  # killed on purpose by a kill or restart fault
    robots: tuple[int, ...] = ()  # a host's agents (``--agents-per-process`` > 1)


def agent_config_text(fleet: str, robot: int, scenario_path: str, estimator: str,
                      start_file: str, time_scale: float, listen: list[str],
                      connect: list[str], lease_ms: int, neighbour_s: float,
                      pose_s: float, tick_phase: float, gossip: str = "all",
                      tile_m: float = 1.0, r_max: float | None = None) -> str:
    """The TOML of one agent's config (docs/protocol.md); ``r_max`` (m), when given, the
    largest radius a peer may report."""
    extra = {} if r_max is None else {"r_max": r_max}
    return dumps({**extra,
        "fleet": fleet, "robot": robot, "scenario": scenario_path, "estimator": estimator,
        "start_file": start_file, "time_scale": time_scale, "tick_phase": tick_phase,
        "emulate_network": True, "gossip": gossip, "tile_m": tile_m,
        "timeouts": {"neighbour_s": neighbour_s, "pose_s": pose_s},
        "zenoh": {"mode": "peer", "listen": listen, "connect": connect, "multicast": False,
                  "lease_ms": lease_ms}})


#: Seconds the world gets to open the ptys of a rehearsal before the launch fails.
PTY_WAIT_S = 60.0
#: The drive layers a fleet can run on (see the module docstring).
DRIVES = ("sim", "kobuki")


def bridge_config_text(fleet: str, robot: int, device: str, pose: tuple[float, float, float],
                       radius: float, listen: list[str], connect: list[str], lease_ms: int,
                       command_timeout_s: float, stall_timeout_s: float) -> str:
    """The TOML of one rehearsal bridge's config (docs/bridge.md, "The config file"): the keys
    ``deploy render`` sets (initial pose, r0 = the robot's radius, the watchdog) and the pty."""
    return dumps({
        "fleet": fleet, "robot": robot, "status_hz": 1.0,
        "zenoh": {"mode": "peer", "listen": listen, "connect": connect, "multicast": False,
                  "lease_ms": lease_ms},
        "kobuki": {"device": device, "initial_pose": [float(v) for v in pose],
                   "r0": float(radius), "r_max": R_MAX_M, "command_timeout_s": command_timeout_s,
                   "stall_timeout_s": stall_timeout_s, "reconnect_interval_s": 0.2}})


def warm_caches(sc: Scenario, estimator: str) -> float:
    """Make the numeric kernels once, before the many processes start: the agents' ahead-of-time
    build (``swarm.kernels``, in a subprocess, if missing) and, meanwhile, numba's on-disk cache
    of the JIT kernels in this process (the world's, and the agents' for a JIT fallback), so that
    no process compiles them all at once on a fresh machine. Returns the seconds it took."""
    from simworld.process.server import ServeOptions, WorldServer
    from swarm import kernels
    from swarm.agent import Agent
    from swarm.mission.build import agent_params_of, density_of, workspace_of
    from swarm.runtime import warm_up

    t0 = time.monotonic()
    build = None
    if os.environ.get("SWARM_KERNELS") != "jit" and not kernels.build_path().exists():
        build = kernels.start_build()
    try:
        warm_up(Agent(int(sc.ids()[0]), agent_params_of(sc, estimator), workspace_of(sc),
                      density_of(sc)))
        WorldServer(sc, ServeOptions(fleet="warmup", zenoh=ZenohSettings())).warm_up()
    finally:
        if build is not None:
            kernels.finish_build(build)  # logs why, if it failed: the agents then use the JIT
    return time.monotonic() - t0


def _dump_stacks(popen: subprocess.Popen) -> None:
    """Ask a hung child for the stacks of its threads (into its log) before it is killed."""
    try:
        os.kill(popen.pid, lifeline.STACKS_SIGNAL)
        popen.wait(STACKS_WAIT_S)
    except (ProcessLookupError, subprocess.TimeoutExpired):
        pass


class Fleet:
    """A running loopback fleet (see the module docstring)."""

    def __init__(self, sc: Scenario, scenario_ref: str, out_dir: Path, *,
                 estimator: str = DEFAULT_ESTIMATOR, duration_s: float | None = None,
                 time_scale: float = 1.0, lease_ms: int = 1000, mcap: bool = True,
                 figures: bool = True,
                 startup_timeout_s: float = 180.0, progress=None, say=None,
                 view_port: int | None = None, part: HostPart | None = None,
                 fleet_name: str | None = None, gossip: str = "all", tile_m: float = 1.0,
                 drive: str = "sim", agents_per_process: int = 1,
                 host_profile: bool = False) -> None:
        if drive not in DRIVES:
            raise FleetError(f"drive: {drive!r} is not one of {', '.join(DRIVES)}")
        if drive == "kobuki" and sc.sensing.is_ideal:
            raise FleetError("drive kobuki: the scenario needs a Kobuki [sensing] preset")
        if drive == "kobuki" and part is not None:
            raise FleetError("drive kobuki: a rehearsal runs on one host (the bridges need "
                             "the world's ptys)")
        self.per_process = _per_process(agents_per_process, sc, drive, part)
        #: Each host of several agents dumps a cProfile of its periods (``logs/host-A-B.prof``).
        self.host_profile = bool(host_profile)
        self.drive = drive
        self.sc = sc
        self.scenario_path = str(resolve_scenario(scenario_ref).resolve())
        self.out = Path(out_dir).resolve()
        self.estimator = estimator
        self.duration = sc.duration_s if duration_s is None else float(duration_s)
        self.time_scale = float(time_scale)
        self.lease_ms = int(lease_ms)
        self.mcap = mcap
        self.figures = bool(figures)
        self.startup_timeout_s = float(startup_timeout_s)
        self.progress = progress
        self.say = say or (lambda text: log.info("%s", text))
        self.view_port = view_port  # a live viewer (swarm view) on this port, or None
        if gossip not in ("all", "local"):
            raise FleetError(f"gossip: must be all or local, got {gossip!r}")
        self.gossip, self.tile_m = gossip, float(tile_m)
        self.warm_s = 0.0  # seconds the numeric kernels took to make before the launch
        self.fleet = keys.check_fleet(fleet_name) if fleet_name is not None else \
            f"sim{os.getpid()}x{time.time_ns() % 100000}"
        self.ids = [int(i) for i in sc.ids()]
        self.part = part
        if part is not None:
            unknown = sorted(set(part.robots) - set(self.ids))
            if unknown:
                raise FleetError(f"robots {unknown} are not in scenario {sc.name} "
                                 f"(its robots: {self.ids[0]}..{self.ids[-1]})")
        self.local_ids = self.ids if part is None else \
            [i for i in self.ids if i in set(part.robots)]
        self.runs_world = part is None or part.join is None
        #: The robots of each agent process: one each, or ``agents_per_process`` per host.
        k = self.per_process
        self.groups = [tuple(self.local_ids[i:i + k]) for i in range(0, len(self.local_ids), k)]
        self.address = "127.0.0.1" if part is None else part.address
        self.children: list[Child] = []
        self.fault_log: list[dict] = []
        self.start_wall: float | None = None
        self._latest: dict = {}
        self._spawner: int | None = None  # the thread that starts every child

    # -- processes --------------------------------------------------------------------------

    def _spawn(self, role: str, robot: int | None, argv: list[str],
               robots: tuple[int, ...] = ()) -> Child:
        """Start ``python -m argv...`` through ``lifeline`` (it dies with this process), with
        its own log. Every child comes from the same thread: the kernel's parent-death signal
        follows the thread that forked, and this one outlives every child (``run``)."""
        me = threading.get_ident()
        if self._spawner is None:
            self._spawner = me
        elif self._spawner != me:
            raise FleetError("every child of a fleet must be started from the thread that "
                             "runs it (the parent-death signal follows that thread)")
        logs = self.out / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        name = role if role in ("world", "viewer") else \
            f"{role}-{robots[0]}-{robots[-1]}" if robots else \
            f"{role}-{robot if robot is not None else 'all'}"
        suffix = sum(1 for c in self.children
                     if c.role == role and c.robot == robot and c.robots == robots)
        path = logs / (f"{name}.log" if suffix == 0 else f"{name}.{suffix}.log")
        f = open(path, "ab")
        env = dict(os.environ, PYTHONUNBUFFERED="1", **lifeline.parent_env())
        env.setdefault("ZENOH_RUNTIME", CHILD_ZENOH_RUNTIME)
        popen = subprocess.Popen(lifeline.child_argv(role, argv[0], argv[1:]), stdout=f,
                                 stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env,
                                 start_new_session=True)
        f.close()
        child = Child(role, robot, popen, path, argv, robots=robots)
        self.children.append(child)
        return child

    def _agent_argv(self, robot: int, impostor: bool = False) -> list[str]:
        name = f"impostor-{robot}" if impostor else f"agent-{robot}"
        cfg = self.out / "config" / f"{name}.toml"
        return ["swarm.cli", "agent", "--id", str(robot), "--config", str(cfg),
                "--log-level", "info"]

    def _host_argv(self, robots: tuple[int, ...]) -> list[str]:
        """``swarm host`` with the configs of ``robots`` (one process, one session)."""
        name = f"host-{robots[0]}-{robots[-1]}"
        argv = ["swarm.cli", "host", "--log-level", "info",
                "--cpu-report", str(self.out / "logs" / f"{name}.cpu.json")]
        if self.host_profile:
            argv += ["--profile", str(self.out / "logs" / f"{name}.prof")]
        for rid in robots:
            argv += ["--config", str(self.out / "config" / f"agent-{rid}.toml")]
        return argv

    def _bridge_argv(self, robot: int) -> list[str]:
        cfg = self.out / "config" / f"bridge-{robot}.toml"
        return ["bridge.cli", "kobuki", "--robot", str(robot), "--config", str(cfg),
                "--log-level", "INFO"]

    def _viewer_argv(self) -> list[str]:
        return ["swarm.cli", "view", "--fleet", self.fleet,
                "--scenario", self.scenario_path, "--connect", self.world_endpoint,
                "--port", str(self.view_port)]

    def _write_configs(self, world_ep: list[str], ports: list[int],
                       bridge_ports: list[int]) -> None:
        """One config per agent of this host, and with ``--drive kobuki`` one per bridge
        (``bridge_ports``, in ``local_ids`` order). ``ports``: one per agent process, in
        ``groups`` order; the agents of one process share its ``[zenoh]`` table."""
        cfg_dir = self.out / "config"
        cfg_dir.mkdir(parents=True, exist_ok=True)
        agent_eps = endpoints(ports, self.address)
        bridge_eps = endpoints(bridge_ports, self.address)
        pose_hz = self.sc.drive.pose_hz(self.sc.control_hz)
        for k, rid in enumerate(self.local_ids):
            g = k // self.per_process  # its process
            connect = world_ep + agent_eps[max(0, g - 2):g]
            text = agent_config_text(
                self.fleet, rid, self.scenario_path, self.estimator,
                str(self.start_file), self.time_scale, [agent_eps[g]], connect, self.lease_ms,
                neighbour_s=max(1.0, 5.0 / self.sc.control_hz),
                pose_s=max(0.5, 5.0 / pose_hz), tick_phase=self.ids.index(rid) / len(self.ids),
                gossip=self.gossip, tile_m=self.tile_m,
                r_max=R_MAX_M if self.drive == "kobuki" else None)
            (cfg_dir / f"agent-{rid}.toml").write_text(text)
            if self.drive == "kobuki":
                i = self.ids.index(rid)
                scale = self.time_scale
                text = bridge_config_text(
                    self.fleet, rid, str(self.kobuki_dir / f"kobuki-{rid}"),
                    tuple(self.sc.poses()[i]), float(self.sc.radii()[i]), [bridge_eps[k]],
                    [agent_eps[k]] + world_ep, self.lease_ms,
                    command_timeout_s=self.sc.drive.command_timeout_s / scale,
                    stall_timeout_s=max(0.1, 0.1 / scale))
                (cfg_dir / f"bridge-{rid}.toml").write_text(text)
            if any(f.kind == "duplicate_id" and f.robot == rid for f in self.sc.faults):
                # Same robot id, its own process: no listener of its own (the port is taken).
                text = agent_config_text(
                    self.fleet, rid, self.scenario_path, self.estimator,
                    str(self.start_file), self.time_scale, [], world_ep + agent_eps[:2],
                    self.lease_ms, neighbour_s=max(1.0, 5.0 / self.sc.control_hz),
                    pose_s=max(0.5, 5.0 / pose_hz),
                    tick_phase=self.ids.index(rid) / len(self.ids),
                    gossip=self.gossip, tile_m=self.tile_m)
                (cfg_dir / f"impostor-{rid}.toml").write_text(text)

    def _drain(self, states: Inbox) -> None:
        """Keep the newest gossip state of every robot (``_latest``)."""
        for key, payload, _ in states.take():
            parsed = keys.parse(key)
            if parsed is None:
                continue
            try:
                self._latest[parsed[1]] = wire.decode(payload, "state", parsed[1])
            except wire.WireError:
                continue

    def cell_neighbours(self) -> dict[str, list[int]]:
        """Per robot, the robots its newest gossip state lists as bounding its cell."""
        return {str(rid): sorted(int(j) for j in s.neighbours)
                for rid, s in sorted(self._latest.items())}

    def _live_view(self, states: Inbox, agents: Liveliness) -> dict:
        """What the progress line shows: agents alive, the largest |C - P| (m) and K_hat of
        every robot, from the newest gossip."""
        self._drain(states)
        alive = self._live_agents(agents)
        errs = [float(np.hypot(s.target[0] - s.point[0], s.target[1] - s.point[1]))
                for rid, s in self._latest.items() if rid in alive]
        return {"alive": len(alive), "robots": len(self.ids),
                "max_position_error_m": max(errs) if errs else None,
                "k_hat": {rid: s.k_hat for rid, s in self._latest.items()}}

    def _live_agents(self, live: Liveliness) -> set[int]:
        out = set()
        for key in live.alive():
            parsed = keys.parse(key)
            if parsed is not None:
                out.add(parsed[1])
        return out

    def _check_alive(self) -> None:
        for c in self.children:
            if c.popen.poll() is not None and c.role == "world":
                raise FleetError(f"the world process exited with {c.popen.returncode} "
                                 f"(log: {c.log_path})")

    # -- faults -----------------------------------------------------------------------------

    def _agent_child(self, robot: int) -> Child | None:
        for c in reversed(self.children):
            if c.role == "agent" and c.robot == robot:
                return c
        return None

    def _injector_argv(self, f: ProcessFault) -> list[str]:
        """The injector of fault ``f``, started with the fleet: it connects at once and begins
        at the fault's time (``--start-file``, ``--at``; ``inject.Begin``)."""
        mode = INJECTOR_MODES[f.kind]
        argv = ["simworld.cli", "inject", "--fleet", self.fleet,
                "--connect", self.world_endpoint, "--mode", mode, "--rate", str(f.rate),
                "--duration", str(f.duration_s / self.time_scale),
                "--start-file", str(self.start_file), "--at", repr(f.at_s / self.time_scale),
                "--robots", ",".join(map(str, self.ids)), "--seed", str(self.sc.seed),
                "--gossip", self.gossip, "--tile-m", repr(self.tile_m)]
        if f.robot is not None:
            argv += ["--robot", str(f.robot)]
        if f.hostile is not None:
            from simworld.fleet.inject import hostile_argv

            argv += hostile_argv(f.hostile)
        return argv

    def _do_fault(self, f: ProcessFault, phase: str) -> None:
        entry = {"kind": f.kind, "robot": f.robot, "at_s": f.at_s, "phase": phase,
                 "wall": time.time()}
        if f.kind in INJECTOR_MODES:  # its injector, started with the fleet, begins itself
            self.fault_log.append(entry)
            return
        robot = f.robot
        assert robot is not None  # swarm.mission.faults: only a flood may name no robot
        if f.kind == "duplicate_id":
            if phase == "start":
                self._spawn("impostor", robot, self._agent_argv(robot, impostor=True))
            else:
                for child in self.children:
                    if child.role == "impostor" and child.robot == robot and child.popen.poll() is None:
                        child.faulted = True
                        os.kill(child.popen.pid, signal.SIGKILL)
                        child.popen.wait()
            self.fault_log.append(entry)
            return
        c = self._agent_child(robot)
        if c is None:
            entry["error"] = "no such agent process"
        elif phase == "start":
            if f.kind == "freeze":
                os.kill(c.popen.pid, signal.SIGSTOP)
            else:
                c.faulted = True
                os.kill(c.popen.pid, signal.SIGKILL)
                c.popen.wait()
        elif f.kind == "freeze":
            os.kill(c.popen.pid, signal.SIGCONT)
        elif f.kind == "restart":
            self._spawn("agent", robot, self._agent_argv(robot))
        self.fault_log.append(entry)

    def _mine(self, f: ProcessFault) -> bool:
        """Whether this launcher runs fault ``f``: an agent's fault on the host of that agent,
        an injector on the world's host."""
        if f.kind in AGENT_FAULTS:
            return f.robot in self.local_ids
        return self.runs_world

    def _schedule(self) -> list[tuple[float, ProcessFault, str]]:
        items = []
        for f in self.sc.faults:
            if not self._mine(f):
                continue
            items.append((f.at_s, f, "start"))
            if f.kind in ("freeze", "restart", "duplicate_id"):
                items.append((f.at_s + f.duration_s, f, "end"))
        return sorted(items, key=lambda x: x[0])

    # -- the run ----------------------------------------------------------------------------

    def run(self) -> dict:
        """Start, run and stop the fleet (this host's part of it); returns the summary (also in
        out/summary.json), or on a host without the world its part (out/part.json)."""
        self.out.mkdir(parents=True, exist_ok=True)
        clear_outputs(self.out)  # a run cut short leaves only files of its own
        (self.out / "start_time").unlink(missing_ok=True)
        (self.out / "part.json").unlink(missing_ok=True)
        if (self.out / "logs").exists():
            shutil.rmtree(self.out / "logs")
        self.start_file = self.out / "start_time"
        self.kobuki_dir = self.out / "dev"
        bridges = len(self.local_ids) if self.drive == "kobuki" else 0
        if self.runs_world:
            world_port = self.part.world_port if self.part is not None else None
            ports = free_ports(len(self.groups) + bridges + (world_port is None),
                               self.address)
            if world_port is None:
                world_port = ports.pop(0)
            world_ep = endpoints([world_port], self.address)
        else:
            assert self.part is not None and self.part.join is not None
            ports = free_ports(len(self.groups) + bridges, self.address)
            world_ep = [self.part.join]
        bridge_ports = ports[len(self.groups):]
        ports = ports[:len(self.groups)]
        self._write_configs(world_ep, ports, bridge_ports)
        self.world_endpoint = world_ep[0]
        world_argv = ["simworld.cli", "serve", self.scenario_path,
                      "--fleet", self.fleet, "--listen", world_ep[0],
                      "--start-file", str(self.start_file), "--time-scale", str(self.time_scale),
                      "--duration", str(self.duration), "--out", str(self.out),
                      "--estimator", self.estimator, "--lease-ms", str(self.lease_ms)]
        if not self.mcap:
            world_argv.append("--no-mcap")
        if not self.figures:
            world_argv.append("--no-figures")
        if self.drive == "kobuki":
            world_argv += ["--drive", "kobuki", "--kobuki-dir", str(self.kobuki_dir)]
        warm = self.warm_s = warm_caches(self.sc, self.estimator)
        here = "the world and " if self.runs_world else ""
        self.say(f"numeric kernels ready in {warm:.1f} s; starting {here}"
                 f"{len(self.local_ids)} agents (logs in {self.out / 'logs'})")
        t_launch = time.monotonic()
        bus = None
        try:
            if self.runs_world:
                self._spawn("world", None, world_argv)
            if self.view_port is not None:
                self._spawn("viewer", None, self._viewer_argv())
                self.say(f"live view: Foxglove WebSocket on ws://127.0.0.1:{self.view_port} "
                         f"(fleet {self.fleet}, world at {self.world_endpoint})")
            for group in self.groups:
                if len(group) == 1 and self.per_process == 1:
                    self._spawn("agent", group[0], self._agent_argv(group[0]))
                else:
                    self._spawn("host", None, self._host_argv(group), robots=group)
            for f in self.sc.faults:
                if f.kind in INJECTOR_MODES and self._mine(f):
                    self._spawn("injector", f.robot, self._injector_argv(f))
            if self.drive == "kobuki":  # one host (see __init__): local_ids are all the ids
                self._await_ptys(t_launch)
                for rid in self.local_ids:
                    self._spawn("bridge", rid, self._bridge_argv(rid))
            bus = Bus.open(self._bus_settings(world_ep, ports))
            agents, drives = Liveliness(), Liveliness()
            states, launch = Inbox(), Inbox()
            bus.subscribe(keys.every(self.fleet, "state"), states)
            bus.watch(keys.every_alive(self.fleet, "agent"), agents)
            bus.watch(keys.every_alive(self.fleet, "drive"), drives)
            if not self.runs_world:
                bus.subscribe(LAUNCH_KEY.format(fleet=self.fleet), launch)
            want = set(self.ids)
            end_wall = None
            while True:
                self._check_alive()
                up_a, up_d = self._live_agents(agents), self._live_agents(drives)
                if self.runs_world and want <= up_a and want <= up_d:
                    break
                if not self.runs_world:
                    got = _launch_times(launch)
                    if got is not None:
                        self.start_wall, end_wall = got
                        break
                dead = [c for c in self.children if c.popen.poll() is not None]
                if dead:
                    c = dead[0]
                    raise FleetError(f"{c.role} {c.robot if c.robot is not None else ''} exited "
                                     f"with {c.popen.returncode} during start-up "
                                     f"(log: {c.log_path})")
                if time.monotonic() - t_launch > self.startup_timeout_s:
                    waiting = "" if self.runs_world else \
                        f"; no start from the world's host at {self.world_endpoint}"
                    raise FleetError(f"start-up timed out after {self.startup_timeout_s:g} s: "
                                     f"agents up {sorted(up_a)}, drives up {len(up_d)}{waiting} "
                                     f"(logs in {self.out / 'logs'})")
                time.sleep(0.05)
            startup_s = time.monotonic() - t_launch
            if self.runs_world:
                margin = START_MARGIN_S if self.part is None else SPREAD_START_MARGIN_S
                if self.per_process > 1:
                    margin = max(margin, HOSTED_MARGIN_PER_ROBOT_S * len(self.ids))
                self.start_wall = time.time() + margin
                end_wall = self.start_wall + self.duration / self.time_scale
            assert self.start_wall is not None and end_wall is not None
            self.say(f"{len(self.children)} processes up after {startup_s:.1f} s; running "
                     f"{self.duration:g} s of scenario time")
            write_text(self.start_file, repr(self.start_wall))
            launch_msg = json.dumps({"start_wall": self.start_wall, "end_wall": end_wall})
            next_launch = 0.0
            schedule = self._schedule()
            while time.time() < end_wall:
                self._check_alive()
                if self.runs_world and self.part is not None and time.time() >= next_launch:
                    bus.put(LAUNCH_KEY.format(fleet=self.fleet), launch_msg.encode())
                    next_launch = time.time() + LAUNCH_EVERY_S
                now_s = (time.time() - self.start_wall) * self.time_scale
                while schedule and schedule[0][0] <= now_s:
                    _, f, phase = schedule.pop(0)
                    self._do_fault(f, phase)
                    self.say(f"fault {f.kind} ({phase}) on robot {f.robot} at {now_s:.2f} s")
                if self.progress is not None:
                    self.progress(max(0.0, now_s), self.duration,
                                  self._live_view(states, agents))
                else:
                    self._drain(states)
                time.sleep(0.02)
            for _, f, phase in schedule:  # faults scheduled after the end: undo freezes
                if f.kind == "freeze" and phase == "end":
                    self._do_fault(f, phase)
        finally:
            try:
                if bus is not None:
                    bus.close()
            finally:  # the children are stopped whatever happened above
                self.say("stopping the agents, then the world (it writes the outputs)"
                         if self.runs_world else "stopping the agents")
                exits = self.stop_all()
        if not self.runs_world:
            return self._finish_part(exits, startup_s)
        return self._finish_summary(exits, startup_s)

    def _bus_settings(self, world_ep: list[str], agent_ports: list[int]) -> ZenohSettings:
        """This launcher's own session: connected to the world. Across hosts it also listens on
        this host's address and connects to its own agents, so that the launchers reach each
        other (Zenoh peers do not forward for others: the start on ``LAUNCH_KEY`` needs a link
        from the head's launcher to every other one, which gossip scouting makes)."""
        if self.part is None:
            return ZenohSettings(connect=tuple(world_ep), lease_ms=self.lease_ms)
        listen = endpoints(free_ports(1, self.address), self.address)
        return ZenohSettings(listen=tuple(listen), lease_ms=self.lease_ms,
                             connect=tuple(world_ep + endpoints(agent_ports, self.address)))

    def _finish_part(self, exits: list[dict], startup_s: float) -> dict:
        """What a host without the world keeps of its run: its robots, processes and their
        exits, the start it was given and what its robots heard (out/part.json)."""
        crashes = [e for e in exits if e["hung"] or (e["code"] != 0 and not e["faulted"])]
        part = {"fleet": self.fleet, "robots": self.local_ids, "address": self.address,
                "world": self.world_endpoint, "processes": len(self.children),
                "startup_s": round(startup_s, 3), "start_wall": self.start_wall,
                "exits": exits, "crashes": len(crashes), "unexpected_exits": crashes,
                "cell_neighbours": self.cell_neighbours(), "faults_done": self.fault_log}
        write_json(self.out / "part.json", part)
        return part

    def _await_ptys(self, t_launch: float) -> None:
        """Wait until the world has opened every robot's pty (its symlink exists)."""
        paths = [self.kobuki_dir / f"kobuki-{rid}" for rid in self.ids]
        while not all(p.exists() for p in paths):
            self._check_alive()
            if time.monotonic() - t_launch > PTY_WAIT_S:
                raise FleetError(f"the world opened no Kobuki ptys in {PTY_WAIT_S:g} s "
                                 f"(log: {self.out / 'logs' / 'world.log'})")
            time.sleep(0.05)

    def _finish_summary(self, exits: list[dict], startup_s: float) -> dict:
        """The world's summary with the launcher's statistics added, written back (atomically);
        ``complete`` when nothing else is missing. FleetError when the world wrote none."""
        world_log = self.out / "logs" / "world.log"
        try:
            summary = read_summary(self.out)
        except ValueError as exc:
            raise FleetError(f"the world wrote no usable summary: {exc} (log: {world_log})") \
                from None
        if not isinstance(summary.get("fleet"), dict):
            raise FleetError(f"the world's summary has no fleet section: "
                             f"{'; '.join(summary_gaps(summary)) or 'no fleet key'} "
                             f"(log: {world_log})")
        summary["fleet"].update(self._fleet_stats(summary, exits, startup_s))
        agents = summary["fleet"].get("agents", {}).values()
        summary["gossip"] = self.gossip
        summary["uncertified_steps"] = sum(int(a.get("uncertified_steps", 0)) for a in agents)
        summary["range_cut_steps"] = sum(int(a.get("range_cut_steps", 0)) for a in agents)
        summary["deliveries_per_agent_s"] = summary["fleet"]["deliveries_per_agent_s"]
        if isinstance(summary.get("safety"), dict):  # the agents' counts, from their status
            agents = summary["fleet"].get("agents", {}).values()
            summary["safety"]["filtered_steps"] = sum(int(a.get("filtered", 0)) for a in agents)
            summary["safety"]["braked_steps"] = sum(int(a.get("braked", 0)) for a in agents)
        summary["wall_time_s"] = summary["fleet"]["run_wall_s"]
        summary["compile_time_s"] = round(self.warm_s, 3)  # making both kernel caches, s
        missing = [m for m in summary.get("missing", []) if m != lifeline.LAUNCHER_SECTION]
        summary["missing"] = missing
        summary["complete"] = not missing and not summary.get("cut_short")
        write_json(self.out / "summary.json", summary)
        return summary

    def stop_all(self) -> list[dict]:
        """End every child by PID: agents first (they send stop commands and final status),
        then the bridges of a rehearsal (each writes a stop to its base), then the world
        (which writes the outputs). Returns one row per process: name, exit
        code, whether a fault killed it, whether it had to be SIGKILLed at the end."""
        exits: list[dict] = []
        first = [c for c in self.children if c.role not in ("world", "bridge")]
        bridges = [c for c in self.children if c.role == "bridge"]  # after their agents' stops
        last = [c for c in self.children if c.role == "world"]  # it writes the outputs
        for group in (first, bridges, last):
            for c in group:
                if c.popen.poll() is None:
                    try:
                        os.kill(c.popen.pid, signal.SIGCONT)
                        os.kill(c.popen.pid, signal.SIGTERM)
                    except ProcessLookupError:
                        pass
            deadline = time.monotonic() + (GRACE_S if group is not last else 120.0)
            for c in group:
                hung = False
                try:
                    c.popen.wait(max(0.1, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    hung = True
                    _dump_stacks(c.popen)
                    os.killpg(c.popen.pid, signal.SIGKILL)
                    c.popen.wait()
                exits.append({"name": c.log_path.stem,
                              "code": c.popen.returncode, "faulted": c.faulted, "hung": hung})
        return exits

    def _fleet_stats(self, summary: dict, exits: list[dict], startup_s: float) -> dict:
        agents = summary["fleet"].get("agents", {})
        p50 = [a["gossip_latency_p50_ms"] for a in agents.values() if "gossip_latency_p50_ms" in a]
        p99 = [a["gossip_latency_p99_ms"] for a in agents.values() if "gossip_latency_p99_ms" in a]
        world = summary["fleet"].get("world", {})
        dropped = sum(int(a.get("impaired_drop", 0)) for a in agents.values())
        dropped += int(world.get("impaired_cmd", {}).get("dropped", 0))
        rejected = sum(int(a.get("rejected", 0)) for a in agents.values())
        rejected += sum(int(v) for v in world.get("rejected", {}).values())
        crashes = [e for e in exits if e["hung"] or (e["code"] != 0 and not e["faulted"])]
        # Peer messages delivered to the agents (states, and beacons with local gossip), per
        # agent and second of scenario time.
        delivered = sum(int(a.get("gossip_received", 0)) + int(a.get("beacons_received", 0))
                        for a in agents.values())
        stats = {
            "processes": len(self.children),
            "agents_per_process": self.per_process,
            "drive": self.drive,
            "startup_s": round(startup_s, 3),
            "run_wall_s": round(self.duration / self.time_scale, 3),
            "time_scale": self.time_scale,
            "gossip_latency_ms": {"p50": float(np.median(p50)) if p50 else None,
                                  "p99": float(np.max(p99)) if p99 else None},
            "deadline_misses": int(sum(int(a.get("deadline_misses", 0)) for a in agents.values())),
            "agent_steps": int(sum(int(a.get("steps", 0)) for a in agents.values())),
            "deliveries_per_agent_s": round(delivered / max(1, len(agents)) / self.duration, 2),
            "beacons_per_agent_s": round(sum(int(a.get("beacons_received", 0))
                                             for a in agents.values())
                                         / max(1, len(agents)) / self.duration, 2),
            "tile_declares": int(sum(int(a.get("tile_declares", 0)) for a in agents.values())),
            "messages_dropped_by_impairment": dropped,
            "messages_rejected_by_validation": rejected,
            "exits": exits,
            "crashes": len(crashes),
            "unexpected_exits": crashes,
            "faults_done": self.fault_log,
            "cell_neighbours": self.cell_neighbours(),
        }
        cpu = self._host_cpu()
        if cpu is not None:
            stats["host_cpu"] = cpu
        if self.part is not None:
            stats["host_part"] = {"robots": self.local_ids, "address": self.address,
                                  "world": self.world_endpoint}
        return stats

    def _host_cpu(self) -> dict | None:
        """The hosts' CPU per agent-step by phase (``swarm.cpu``: each ``swarm host`` writes
        ``logs/host-A-B.cpu.json`` at its end), merged; None without hosts. A host that wrote
        none (killed) or an unreadable one is left out and counted in ``missing``."""
        groups = [g for g in self.groups if self.per_process > 1]
        if not groups:
            return None
        reports, missing = [], 0
        for g in groups:
            path = self.out / "logs" / f"host-{g[0]}-{g[-1]}.cpu.json"
            try:
                doc = json.loads(path.read_text())
                if not isinstance(doc, dict):
                    raise ValueError("not a map")
                reports.append(doc)
            except (OSError, ValueError):
                missing += 1
        merged = merge_reports(reports) or {"hosts": 0}
        merged["missing"] = missing
        return merged


def _per_process(k: int, sc: Scenario, drive: str, part: HostPart | None) -> int:
    """``agents_per_process``, checked: an int >= 1; above 1, only for a simulated fleet on
    one host without process faults on agents (a kill or freeze hits a process, so every agent
    of a host at once)."""
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise FleetError(f"agents per process: must be an integer >= 1, got {k!r}")
    if k == 1:
        return k
    if drive != "sim":
        raise FleetError("agents per process: a rehearsal (--drive kobuki) runs one agent per "
                         "process, as the robots do")
    if part is not None:
        raise FleetError("agents per process: a fleet across hosts runs one agent per process")
    faults = sorted({f.kind for f in sc.faults if f.kind in AGENT_FAULTS})
    if faults:
        raise FleetError(f"agents per process: scenario {sc.name} has process faults on agents "
                         f"({', '.join(faults)}), which act on one agent's process; run it with "
                         f"one agent per process")
    return k


def _launch_times(inbox: Inbox) -> tuple[float, float] | None:
    """(start, end) wall-clock seconds from the newest message on ``LAUNCH_KEY``, or None when
    none arrived yet; a message that does not parse is skipped."""
    got = None
    for _key, payload, _ in inbox.take():
        try:
            doc = json.loads(payload)
            start, end = float(doc["start_wall"]), float(doc["end_wall"])
        except (ValueError, KeyError, TypeError):
            log.warning("ignored a start message that does not parse: %r", payload[:80])
            continue
        if np.isfinite(start) and np.isfinite(end) and end > start:
            got = (start, end)
    return got
