"""CPU seconds per agent-step of a host of many agents (``swarm host``), this tree against another.

Usage: python bench/hostcpu.py [--sizes paper-15,scale-200] [--agents-per-process 25]
                               [--duration S] [--time-scale X] [--baseline-tree DIR] [--profile]

For each scenario of ``--sizes``, a fleet with local gossip and ``--agents-per-process`` agents
per process runs ``--duration`` s of scenario time at ``--time-scale``, first with the sources
of ``--baseline-tree`` (e.g. ``git archive BASE | tar -x -C /tmp/base``: the children then run
that tree), then with this tree, one after the other in the same run. Figures, per row:

- ``proc ms``: the host processes' CPU time (user + system, every thread, read from
  /proc/PID/stat) over the run's scenario time t >= 0, per agent-step made in it: CPU time, not
  wall time, so what the load takes does not count (only what the work is). Both trees.
- ``thread ms`` and its phases: the host thread's CPU per agent-step by phase (``swarm.cpu``,
  from the hosts' ``--cpu-report``; this tree only: the baseline has no report).
- missed deadlines, states and beacons heard per agent-step (``deliveries_per_agent_s`` over
  the control rate: a starved fleet hears more, so compare the CPU where these agree; of
  these, ``dropped`` per agent-step were dropped at the screen as too far, this tree only),
  uncertified steps, and the load average at the end of the row.

``--profile``: each host also dumps a cProfile of its periods (``logs/host-A-B.prof``; this tree
only); the top functions of the first host are printed. Exit code 0 (this script reports; the
figures are read against the baseline's).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))  # procstat, beside this script

from procstat import cpu_s as _cpu_s  # noqa: E402


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def one(tree: Path, name: str, k: int, duration: float, scale: float, out: Path,
        profile: bool) -> dict:
    """One hosted fleet with the sources of ``tree`` (imported from there); its figures."""
    sys.path.insert(0, str(tree))
    from simworld.fleet.launcher import Fleet
    from swarm.mission.scenario import load_scenario

    sc = load_scenario(name)
    kw = {"host_profile": True} if profile else {}
    fleet = Fleet(sc, name, out, duration_s=duration, time_scale=scale, mcap=False,
                  gossip="local", agents_per_process=k, **kw)
    first: dict[int, float] = {}
    last: dict[int, float] = {}
    span = [None, 0.0]  # scenario time of the first and the last sample with t > 0

    def progress(t: float, total: float, view: dict) -> None:
        if t <= 0.0:
            return
        for c in fleet.children:
            if c.role != "host" or c.popen.poll() is not None:
                continue
            cpu = _cpu_s(c.popen.pid)
            if cpu is not None:
                first.setdefault(c.popen.pid, cpu)
                last[c.popen.pid] = cpu
        if span[0] is None:
            span[0] = t
        span[1] = t

    fleet.progress = progress
    t0 = time.monotonic()
    s = fleet.run()
    f = s["fleet"]
    steps = int(f.get("agent_steps", 0))
    periods = max(1, steps + int(f.get("deadline_misses", 0)))
    sampled = (span[1] - span[0]) if span[0] is not None else 0.0
    steps_sampled = steps * sampled / duration if duration > 0 else 0.0
    proc = sum(last[p] - first[p] for p in last)
    dropped = sum(float(a.get("far_dropped", 0)) for a in f.get("agents", {}).values())
    return {"tree": str(tree), "scenario": name, "n": len(sc.robots), "k": k, "scale": scale,
            "steps": steps, "sampled_s": sampled,
            "proc_ms": 1e3 * proc / steps_sampled if steps_sampled > 0 else None,
            "host_cpu": f.get("host_cpu"),
            "missed": 100.0 * f["deadline_misses"] / periods,
            "per_step": f["deliveries_per_agent_s"] / sc.control_hz,
            "dropped": dropped / max(1, steps),
            "uncertified": s["uncertified_steps"], "crashes": f["crashes"],
            "wall": time.monotonic() - t0, "out": str(out), "load": _load()}


def phases(tree: Path, name: str, k: int, rounds: int) -> dict:
    """Without a fleet: ``k`` agents of scenario ``name`` as one host holds them (the decode
    memo on, and the shared bounds where ``tree`` has them), fed the states of every other
    robot of the scenario, fresh each round, as the wildcard of the start delivers them:
    thread CPU (ms) per agent-step of the screen (every state into every agent), the ingest
    and the tick (rows, ``Agent.step``). Deterministic inputs (an agent's own state comes back
    as its echo, as under the wildcard); imported from ``tree``."""
    sys.path.insert(0, str(tree))
    import math

    from swarm import kernels

    kernels.prepare_aot()  # as ``swarm host`` does: the ahead-of-time build, not the JIT
    from swarm import keys, wire
    from swarm.agent import Agent
    from swarm.mission.build import agent_params_of, density_of, workspace_of
    from swarm.mission.scenario import load_scenario
    from swarm.node import AgentNode
    from swarm.plausibility import PeerBounds

    sc = load_scenario(name)
    params = agent_params_of(sc)
    ws, dens = workspace_of(sc), density_of(sc)
    robots = list(sc.robots)
    mine = robots[len(robots) // 2:len(robots) // 2 + k]
    wall0 = time.time()
    nodes = []
    for r in mine:
        a = Agent(int(r.id), params, ws, dens)
        nodes.append((r, AgentNode("f", a, neighbour_timeout_s=1.0, pose_timeout_s=1.0,
                                   epoch_ns=7, wall_clock=time.time,
                                   wall_of=lambda t: wall0 + t,
                                   bounds=PeerBounds.for_scenario(sc, a))))
    wire.enable_decode_memo()
    shared = False
    try:
        from swarm.plausibility import StaticMemo

        memo = StaticMemo()
        for _, n in nodes:
            n.share_screen(memo)
        shared = True
    except ImportError:
        pass
    k0 = math.hypot(1 / 0.3, 1 / 0.3)
    dt = 1.0 / sc.control_hz
    acc = {"screen": 0.0, "ingest": 0.0, "tick": 0.0}
    steps = 0
    for rnd in range(rounds):
        t = rnd * dt
        samples = []
        for r in robots:
            x, y = float(r.pose[0]), float(r.pose[1])
            st = wire.State(wire.Header(int(r.id), 7, rnd, wall0 + t), (x, y), float(r.radius),
                            0.0, -k0, (), (x, y), (1 / 0.3, 1 / 0.3), 0.0, 0.0, 0.0)
            samples.append((keys.topic("f", int(r.id), "state"), wire.encode(st)))
        for r, n in nodes:
            pose = wire.Pose(wire.Header(int(r.id), 1, rnd, wall0 + t), float(r.pose[0]),
                             float(r.pose[1]), float(r.pose[2]), 0.0, 0.0, float(r.radius), t)
            c0 = time.thread_time()
            items = [(key, n.screen_state(key, data), t) for key, data in samples]
            c1 = time.thread_time()
            n.ingest_gossip([x for x in items if x[1] is not None])
            c2 = time.thread_time()
            res = n.tick(t, (), [(keys.topic("f", int(r.id), "pose"), wire.encode(pose), t)])
            c3 = time.thread_time()
            if rnd >= 2:  # the first rounds load the kernels and fill the tables
                acc["screen"] += c1 - c0
                acc["ingest"] += c2 - c1
                acc["tick"] += c3 - c2
                steps += res.stepped
    per = {key: 1e3 * v / max(1, steps) for key, v in acc.items()}
    return {"tree": str(tree), "scenario": name, "agents": k, "heard": len(robots) - 1,
            "steps": steps, "shared": shared, "ms": per, "total": sum(per.values()),
            "load": _load()}


def run_tree(tree: Path, name: str, args, out: Path) -> dict:
    """``one`` in a child with ``tree`` first on PYTHONPATH (its fleet's children inherit it)."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    cmd = [sys.executable, str(Path(__file__).resolve()), "--one", name, "--tree", str(tree),
           "--agents-per-process", str(args.agents_per_process), "--duration",
           str(args.duration), "--time-scale", str(args.time_scale), "--out", str(out)]
    if args.profile and tree == args.this_tree.resolve():
        cmd.append("--profile")
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=str(tree))
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
    if res.returncode != 0 or not lines:
        raise SystemExit(f"the fleet of {name} with {tree} failed (rc {res.returncode}):\n"
                         f"{res.stderr[-3000:]}")
    return json.loads(lines[-1])


def _row(label: str, r: dict) -> str:
    cpu = r.get("host_cpu") or {}
    per = cpu.get("ms_per_agent_step", {})
    phases = " ".join(f"{per.get(p, float('nan')):6.2f}" for p in
                      ("receive", "liveliness", "ingest", "step", "gossip", "publish", "status"))
    proc = r["proc_ms"] if r["proc_ms"] is not None else float("nan")
    return (f"{label:8s} {r['scenario']:10s} {r['n']:4d} {r['scale']:6g} {proc:8.2f} "
            f"{per.get('total', float('nan')):8.2f} {per.get('process', float('nan')):8.2f}  "
            f"{phases}  {r['missed']:7.2f} {r['per_step']:7.2f} {r['uncertified']:5d} "
            f"{r['wall']:6.0f} {r.get('dropped', 0.0):7.2f}  (load {r['load']})")


def phase_table(args) -> int:
    """``--phases``: both trees in turn, ``--repeat`` times; the medians per tree."""
    import statistics

    trees = ([("baseline", args.baseline_tree.resolve())] if args.baseline_tree else []) + \
        [("this", args.this_tree.resolve())]
    print(f"{os.cpu_count()} cores; load average {_load()}; {args.agents_per_process} agents of "
          f"one host, {args.rounds} periods, every other robot heard (thread CPU, ms per "
          f"agent-step)")
    for name in [x for x in args.sizes.split(",") if x]:
        got: dict[str, list[dict]] = {label: [] for label, _ in trees}
        for _ in range(args.repeat):
            for label, tree in trees:
                cmd = [sys.executable, str(Path(__file__).resolve()), "--phases", "--one", name,
                       "--tree", str(tree), "--agents-per-process",
                       str(args.agents_per_process), "--rounds", str(args.rounds)]
                res = subprocess.run(cmd, env=dict(os.environ, PYTHONPATH=str(tree)),
                                     capture_output=True, text=True, cwd=str(tree))
                lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
                if res.returncode != 0 or not lines:
                    raise SystemExit(f"{name} with {tree} failed:\n{res.stderr[-3000:]}")
                got[label].append(json.loads(lines[-1]))
        for label, runs in got.items():
            med = {key: statistics.median(r["ms"][key] for r in runs)
                   for key in ("screen", "ingest", "tick")}
            tot = [r["total"] for r in runs]
            print(f"{label:8s} {name:10s} heard {runs[0]['heard']:4d}  screen {med['screen']:6.3f}"
                  f"  ingest {med['ingest']:6.3f}  tick {med['tick']:6.3f}  total median "
                  f"{statistics.median(tot):6.3f} (runs {', '.join(f'{x:.3f}' for x in tot)}; "
                  f"load {runs[-1]['load']})", flush=True)
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="paper-15,scale-200")
    ap.add_argument("--agents-per-process", type=int, default=25)
    ap.add_argument("--duration", type=float, default=5.0, help="scenario s (default 5)")
    ap.add_argument("--time-scale", type=float, default=0.05)
    ap.add_argument("--baseline-tree", type=Path, default=None,
                    help="a checkout of the baseline sources (run first, same settings)")
    ap.add_argument("--this-tree", type=Path, default=HERE,
                    help="the sources to measure as 'this' (default this checkout; a snapshot, "
                    "e.g. git archive HEAD, lets the checkout change meanwhile)")
    ap.add_argument("--profile", action="store_true", help="cProfile the hosts (this tree)")
    ap.add_argument("--phases", action="store_true",
                    help="only: the screen, ingest and tick of one host's agents without a "
                    "fleet (deterministic inputs), each tree --repeat times in turn")
    ap.add_argument("--rounds", type=int, default=8, help="with --phases: periods (default 8)")
    ap.add_argument("--repeat", type=int, default=3, help="with --phases: runs per tree")
    ap.add_argument("--one", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--tree", type=Path, default=HERE, help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one is not None and args.phases:
        print(json.dumps(phases(args.tree.resolve(), args.one, args.agents_per_process,
                                args.rounds)))
        return 0
    if args.one is not None:
        print(json.dumps(one(args.tree.resolve(), args.one, args.agents_per_process,
                             args.duration, args.time_scale, args.out, args.profile)))
        return 0
    if args.phases:
        return phase_table(args)
    tmp = Path(tempfile.mkdtemp(prefix="bench-hostcpu-"))
    print(f"{os.cpu_count()} cores; load average {_load()}; {args.agents_per_process} agents per "
          f"process, {args.duration:g} s of scenario time at time scale {args.time_scale:g}")
    print("tree     scenario      N  scale  proc ms thread ms proc(rep)  receive  liveln ingest "
          "  step gossip publsh status  missed% heard/s uncrt  wall s dropped")
    trees = ([("baseline", args.baseline_tree.resolve())] if args.baseline_tree else []) + \
        [("this", args.this_tree.resolve())]
    for name in [x for x in args.sizes.split(",") if x]:
        for label, tree in trees:
            r = run_tree(tree, name, args, tmp / f"{label}-{name}")
            print(_row(label, r), flush=True)
            if args.profile and tree == args.this_tree.resolve():
                profs = sorted((tmp / f"{label}-{name}" / "logs").glob("host-*.prof"))
                if profs:
                    import pstats

                    pstats.Stats(str(profs[0])).sort_stats("tottime").print_stats(25)
    print("proc ms: host processes' CPU (every thread) per agent-step, from /proc; thread ms: "
          "the host thread's, by phase (ms per agent-step), from the hosts' reports")
    print(f"outputs in {tmp}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
