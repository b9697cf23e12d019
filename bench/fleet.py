"""A fleet of processes in real time: loop, network and memory figures against the targets.

Usage: python bench/fleet.py [--duration S] [--kill-at S] [--stretch] [--skip-kill]
       python bench/fleet.py --hosted [--agents-per-process K] [--sizes A,B,C] [--duration S]
                             [--time-scale X] [--scales X1,X2] [--final]
       python bench/fleet.py --gossip-deliveries [--duration S] [--time-scale X] [--sizes A,B]

1. paper-15 (15 agent processes + the world, 20 Hz) for ``--duration`` s of real time. Figures:
   missed deadlines (target < 1% of the control periods), gossip latency p99 (<= 10 ms), RSS per
   agent process (<= 80 MB, the largest sampled during the run), CPU per agent (reported; % of
   one core over the run).
2. The same scenario and duration in the lockstep world, as the baseline: final positions
   within 5 cm, region ratios within 0.01.
3. paper-15 with robot 8 killed at ``--kill-at``: every other agent drops it within 1 s and the
   cost re-converges (every survivor within 0.1 m of its centroid again).
4. ``--stretch``: 50 agents at 10 Hz on a 21 x 21 m square, figures of step 1.

Prints one line per target with PASS or FAIL. Exit code 0 when every target is met.

``--hosted``: instead, each scenario of ``--sizes`` (e.g. paper-15,scale-50,scale-200, the same
robot density) as a fleet with local gossip and ``--agents-per-process`` agents per process
(``swarm host``), ``--duration`` s of scenario time at ``--time-scale``: deliveries per
agent-second (target: the largest N at most 1.5x the smallest) and per agent-step, missed
deadlines, uncertified steps (target 0), gossip p99, the states each agent dropped at its screen
as too far per agent-step (``dropped``: delivered, counted above, not used) and the agents whose
tiles the beacons bootstrapped (``boot``), the load average beside each row. With
``--scales A,B,..`` the largest size again at each time scale until one holds < 1 % missed
deadlines; with ``--final`` its whole scenario at that scale, final coverage cost H0 against the
lockstep world's (target within 1 %) and the sorted area shares.

``--gossip-deliveries``: instead, each scenario of ``--sizes`` (default paper-15 and scale-50,
the same robot density) as a fleet with ``--gossip all`` and with ``--gossip local``, for
``--duration`` s of scenario time at ``--time-scale``; prints the deliveries per agent-second
(peer states and beacons received, echoes not counted) and per agent-step, the uncertified
steps (target 0), local against all in the same run, and local's figure at the largest N over
the smallest's (per agent-step: the scenarios' control rates differ).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a clone, no install
sys.path.insert(0, str(Path(__file__).resolve().parent))  # procstat, beside this script

from procstat import cpu_s as _cpu_s  # noqa: E402

from simworld.experiments.runner import coverage_series, final_value  # noqa: E402
from simworld.fleet.launcher import Fleet  # noqa: E402
from simworld.lockstep import run_lockstep  # noqa: E402
from swarm.mission.faults import ProcessFault  # noqa: E402
from swarm.mission.scenario import RobotSpec, load_scenario, resolve_scenario  # noqa: E402

PAGE = os.sysconf("SC_PAGE_SIZE")


def _rss_mb(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/statm") as f:
            return int(f.read().split()[1]) * PAGE / 2**20
    except (OSError, ValueError, IndexError):
        return None


def _private_anon_mb(pid: int) -> float | None:
    """Private dirty memory (heap, compiled code) of a process, MB: what each agent costs
    beyond the shared library pages that every process maps from the same files."""
    try:
        with open(f"/proc/{pid}/smaps_rollup") as f:
            for line in f:
                if line.startswith("Private_Dirty:"):
                    return int(line.split()[1]) / 1024
    except (OSError, ValueError, IndexError):
        return None
    return None




class Sampler:
    """Progress callback of the fleet that samples its children's RSS and CPU time."""

    def __init__(self) -> None:
        self.fleet: Fleet | None = None
        self.rss: dict[str, float] = {}
        self.anon: dict[str, float] = {}
        self.cpu0: dict[str, float] = {}
        self.cpu1: dict[str, float] = {}
        self.t_first: float | None = None
        self.t_last = 0.0
        self._next = 0.0

    def __call__(self, t: float, total: float, view: dict) -> None:
        now = time.monotonic()
        if now < self._next or self.fleet is None:
            return
        self._next = now + 0.5
        for c in self.fleet.children:
            if c.popen.poll() is not None:
                continue
            name = c.log_path.stem
            rss, cpu = _rss_mb(c.popen.pid), _cpu_s(c.popen.pid)
            anon = _private_anon_mb(c.popen.pid)
            if rss is not None:
                self.rss[name] = max(self.rss.get(name, 0.0), rss)
            if anon is not None:
                self.anon[name] = max(self.anon.get(name, 0.0), anon)
            if cpu is not None:
                self.cpu0.setdefault(name, cpu)
                self.cpu1[name] = cpu
        if self.t_first is None:
            self.t_first = now
        self.t_last = now


def run_sampled_fleet(sc, ref: str, duration: float, out: Path) -> tuple[dict, Sampler]:
    sampler = Sampler()
    fleet = Fleet(sc, ref, out, duration_s=duration, mcap=False, progress=sampler,
                  say=lambda text: print(f"  fleet: {text}", flush=True))
    sampler.fleet = fleet
    return fleet.run(), sampler


def loop_figures(summary: dict, sampler: Sampler) -> dict:
    agents = summary["fleet"]["agents"]
    periods = sum(a.get("steps", 0) + a.get("no_pose", 0) + a.get("before_start", 0)
                  for a in agents.values())
    misses = summary["fleet"]["deadline_misses"]
    span = max(1e-9, sampler.t_last - (sampler.t_first or sampler.t_last))
    agent_rss = [v for k, v in sampler.rss.items() if k.startswith("agent-")]
    cpu = {k: 100.0 * (sampler.cpu1[k] - sampler.cpu0[k]) / span for k in sampler.cpu1}
    agent_cpu = [v for k, v in cpu.items() if k.startswith("agent-")]
    return {
        "miss_percent": 100.0 * misses / max(1, periods), "misses": misses, "periods": periods,
        "p50_ms": summary["fleet"]["gossip_latency_ms"]["p50"],
        "p99_ms": summary["fleet"]["gossip_latency_ms"]["p99"],
        "rss_max_mb": max(agent_rss) if agent_rss else float("nan"),
        "rss_median_mb": float(np.median(agent_rss)) if agent_rss else float("nan"),
        "private_dirty_mb": float(np.median([v for k, v in sampler.anon.items()
                                             if k.startswith("agent-")] or [float("nan")])),
        "world_rss_mb": sampler.rss.get("world", float("nan")),
        "cpu_agent_percent": float(np.mean(agent_cpu)) if agent_cpu else float("nan"),
        "cpu_world_percent": cpu.get("world", float("nan")),
        "world_late_ticks": summary["fleet"]["world"]["late_ticks"],
        "world_max_lag_ms": summary["fleet"]["world"]["max_lag_ms"],
        "crashes": summary["fleet"]["crashes"],
    }


def final_h0(ts) -> float:
    """Final coverage cost H0 (weights' constant term removed, docs/experiments.md) of a run's
    time series (a timeseries.npz or a lockstep Recording)."""
    get = ts.__getitem__ if hasattr(ts, "files") else lambda k: getattr(ts, k)
    t, _, h0 = coverage_series({k: get(k) for k in ("t", "cost", "weights", "masses")})
    return final_value(t, h0)


def nudged(sc, eps: float, seed: int):
    """``sc`` with every robot's start moved by a seeded Gaussian of ``eps`` m per axis."""
    rng = np.random.default_rng(seed)
    robots = tuple(replace(r, pose=(r.pose[0] + eps * rng.standard_normal(),
                                    r.pose[1] + eps * rng.standard_normal(), r.pose[2]))
                   for r in sc.robots)
    return replace(sc, robots=robots)


def check(name: str, value: float, target: float, unit: str, lower_is_better=True) -> bool:
    ok = value <= target if lower_is_better else value >= target
    print(f"  {'PASS' if ok else 'FAIL'}  {name}: {value:.3g} {unit} (target "
          f"{'<=' if lower_is_better else '>='} {target:g} {unit})")
    return ok


def stretch_scenario(n: int = 50, hz: float = 10.0):
    base = load_scenario("paper-15")
    side = 21.0
    cols = int(np.ceil(np.sqrt(n)))
    robots = []
    for k in range(n):
        x = 1.0 + (k % cols) * 0.7
        y = 1.0 + (k // cols) * 0.7
        robots.append(RobotSpec(k + 1, (x, y, (k * 2.399963) % 6.283 - 3.1416),
                                (0.5, 0.5) if k == 0 else (1.0, 1.0), 0.1))
    return replace(base, name="stretch-50", control_hz=hz, robots=tuple(robots),
                   polygon=((0.0, 0.0), (side, 0.0), (side, side), (0.0, side)))


def scenario_file(sc, tmp: Path, base_ref: str, extra: str = "", robots_toml: str = "") -> Path:
    """A TOML file for ``sc``: the base scenario's file with overrides (the processes read it)."""
    text = resolve_scenario(base_ref).read_text()
    if robots_toml:
        head, _, rest = text.partition("robots = [")
        rest = rest.split("]\n", 1)[1] if "]\n" in rest else rest
        text = head + robots_toml + rest
    text = text.replace("control_hz = 20.0", f"control_hz = {sc.control_hz!r}")
    text = text.replace("[[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]]",
                        "[" + ", ".join(f"[{x!r}, {y!r}]" for x, y in sc.polygon) + "]")
    path = tmp / f"{sc.name}.toml"
    path.write_text(text.replace('name = "paper-15"', f'name = "{sc.name}"') + extra)
    return path


def gossip_deliveries(sizes: list[str], duration: float, time_scale: float, tmp: Path) -> bool:
    """Local against all-to-all gossip in the process fleet (``--gossip-deliveries``)."""
    ok = True
    local_per_step: dict[str, float] = {}
    print("scenario   N  gossip  deliveries/agent-s  per agent-step  beacons/agent-s  "
          "uncertified  missed %  tile declares")
    for name in sizes:
        sc = load_scenario(name)
        rows = {}
        for gossip in ("all", "local"):
            fleet = Fleet(sc, name, tmp / f"{name}-{gossip}", duration_s=duration,
                          time_scale=time_scale, mcap=False, gossip=gossip)
            s = fleet.run()
            f = s["fleet"]
            periods = max(1, int(f.get("agent_steps", 0)) + int(f.get("deadline_misses", 0)))
            rows[gossip] = d = f["deliveries_per_agent_s"]
            per_step = d / sc.control_hz
            if gossip == "local":
                local_per_step[name] = per_step
                ok &= s["uncertified_steps"] == 0
            print(f"{name:10s} {len(sc.robots):3d} {gossip:6s} {d:19.1f} {per_step:15.2f} "
                  f"{f.get('beacons_per_agent_s', 0.0):16.2f} {s['uncertified_steps']:12d} "
                  f"{100.0 * f['deadline_misses'] / periods:9.2f} {f.get('tile_declares', 0):14d}")
        print(f"  {name}: local / all = {rows['local'] / rows['all']:.3f}")
        ok &= rows["local"] < rows["all"]
    if len(local_per_step) > 1:
        lo, hi = sizes[0], sizes[-1]
        print(f"local deliveries per agent-step, {hi} over {lo}: "
              f"{local_per_step[hi] / local_per_step[lo]:.2f}x (target <= 1.5x)")
    print(f"outputs in {tmp}")
    return ok


def _uptime() -> str:
    """The load averages (1, 5, 15 min): other engineers share the cores."""
    return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def _hosted_run(name: str, k: int, duration: float, scale: float, tmp: Path,
                gossip: str = "local") -> tuple[dict, dict]:
    """One fleet of scenario ``name`` with ``k`` agents per process; (summary, figures)."""
    sc = load_scenario(name)
    out = tmp / f"{name}-k{k}-x{scale:g}-{duration:g}s"
    fleet = Fleet(sc, name, out, duration_s=duration, time_scale=scale, mcap=False,
                  gossip=gossip, agents_per_process=k)
    t0 = time.monotonic()
    s = fleet.run()
    f = s["fleet"]
    periods = max(1, int(f.get("agent_steps", 0)) + int(f.get("deadline_misses", 0)))
    agents = f.get("agents", {}).values()
    dropped = sum(float(a.get("far_dropped", 0)) for a in agents)
    booted = sum(float(a.get("bootstrap_m", -1)) > 0 for a in agents)
    fig = {"n": len(sc.robots), "hz": sc.control_hz, "processes": f["processes"],
           "dropped": dropped / max(1, int(f.get("agent_steps", 0))), "booted": booted,
           "deliveries": f["deliveries_per_agent_s"],
           "per_step": f["deliveries_per_agent_s"] / sc.control_hz,
           "missed": 100.0 * f["deadline_misses"] / periods,
           "uncertified": s["uncertified_steps"], "p99": f["gossip_latency_ms"]["p99"],
           "crashes": f["crashes"], "wall": time.monotonic() - t0, "out": out}
    print(f"{name:10s} {fig['n']:4d} {k:3d} {fig['processes']:5d} {scale:6g} "
          f"{fig['deliveries']:12.1f} {fig['per_step']:9.2f} {fig['missed']:8.2f} "
          f"{fig['uncertified']:6d} {fig['p99'] if fig['p99'] is not None else float('nan'):8.1f} "
          f"{fig['crashes']:4d} {fig['wall']:7.0f} {fig['dropped']:8.2f} {booted:5d}   "
          f"({_uptime()})", flush=True)
    return s, fig


def hosted(sizes: list[str], k: int, duration: float, scale: float, scales: list[float],
           final: bool, tmp: Path) -> bool:
    """``--hosted``: fleets with ``k`` agents per process and local gossip (see the docstring
    of the module); True when every target printed is met."""
    ok = True
    print(f"{os.cpu_count()} cores; {_uptime()}")
    head = ("scenario      N   K procs  scale  deliv/ag-s  per-step  missed%  uncert  p99 ms "
            "crash  wall s  dropped  boot")
    print(head)
    figs = {name: _hosted_run(name, k, duration, scale, tmp)[1] for name in sizes}
    lo, hi = figs[sizes[0]], figs[sizes[-1]]
    r_s, r_step = hi["deliveries"] / lo["deliveries"], hi["per_step"] / lo["per_step"]
    print(f"deliveries per agent-second, {sizes[-1]} over {sizes[0]}: {r_s:.2f}x; per agent-step "
          f"(the control rates differ: {hi['hz']:g} and {lo['hz']:g} Hz): {r_step:.2f}x "
          f"(target <= 1.5x)")
    if max(lo["missed"], hi["missed"]) < 1.0:
        ok &= check("deliveries per agent-second, largest N over smallest", r_s, 1.5, "x")
    else:  # a starved fleet steps (and publishes) less: its deliveries say nothing of locality
        ok = False
        print(f"  FAIL  deliveries per agent-second, largest N over smallest: not measured "
              f"(missed deadlines {lo['missed']:.1f} % and {hi['missed']:.1f} %: the agents "
              f"did not keep up)")
    ok &= all(f["uncertified"] == 0 for f in figs.values())
    big = sizes[-1]
    held = None
    if scales:
        print(f"{big}: time scales {', '.join(f'{x:g}' for x in scales)}, {duration:g} s each")
        print(head)
        for x in scales:
            _, f = _hosted_run(big, k, duration, x, tmp)
            if f["missed"] < 1.0:
                held = x
                break
        print(f"{big}: the largest time scale tried with < 1 % missed deadlines: "
              f"{held if held is not None else 'none'}")
        ok &= held is not None
    if final:
        x = held if held is not None else (scales[-1] if scales else scale)
        sc = load_scenario(big)
        print(f"{big}: the whole scenario ({sc.duration_s:g} s) at time scale {x:g}, against "
              f"the lockstep world")
        print(head)
        s, f = _hosted_run(big, k, sc.duration_s, x, tmp)
        rec = run_lockstep(sc)
        h_fleet = final_h0(np.load(f["out"] / "timeseries.npz"))
        h_lock = final_h0(rec)
        share_fleet = np.sort([a["region_ratio"] for a in s["agents"]])
        share_lock = np.sort(rec.areas[-1] / rec.workspace.area)
        gap = float(np.abs(share_fleet - share_lock).max())
        print(f"  final cost H0 {h_fleet:.4f} fleet against {h_lock:.4f} lockstep "
              f"({100 * (h_fleet / h_lock - 1):+.2f} %); sorted area shares within {gap:.5f} "
              f"(mean share {1 / len(share_lock):.5f})")
        ok &= check("final cost against lockstep", 100 * abs(h_fleet / h_lock - 1), 1.0, "%")
    print(f"outputs in {tmp}")
    return ok


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0, help="real-time seconds (default 30)")
    ap.add_argument("--kill-at", type=float, default=10.0, help="kill time, s (default 10)")
    ap.add_argument("--skip-kill", action="store_true")
    ap.add_argument("--stretch", action="store_true", help="also 50 agents at 10 Hz")
    ap.add_argument("--gossip-deliveries", action="store_true",
                    help="only: local against all-to-all gossip, deliveries per agent-second")
    ap.add_argument("--time-scale", type=float, default=1.0,
                    help="with --gossip-deliveries: scenario seconds per wall second")
    ap.add_argument("--sizes", default="paper-15,scale-50",
                    help="with --gossip-deliveries: scenarios, comma separated")
    ap.add_argument("--hosted", action="store_true",
                    help="only: fleets of --sizes with --agents-per-process and local gossip")
    ap.add_argument("--agents-per-process", type=int, default=25,
                    help="with --hosted: agents per process (default 25)")
    ap.add_argument("--scales", default="",
                    help="with --hosted: time scales to try on the largest size, largest first "
                    "(e.g. 1,0.5,0.25), until one holds < 1 %% missed deadlines")
    ap.add_argument("--final", action="store_true",
                    help="with --hosted: the largest size's whole scenario against lockstep")
    args = ap.parse_args()
    ok = True
    tmp = Path(tempfile.mkdtemp(prefix="bench-fleet-"))
    if args.hosted:
        sizes = [x for x in args.sizes.split(",") if x]
        scales = [float(x) for x in args.scales.split(",") if x]
        return 0 if hosted(sizes, args.agents_per_process, args.duration, args.time_scale,
                           scales, args.final, tmp) else 1
    if args.gossip_deliveries:
        sizes = [x for x in args.sizes.split(",") if x]
        return 0 if gossip_deliveries(sizes, args.duration, args.time_scale, tmp) else 1
    sc = load_scenario("paper-15")
    print(f"1. paper-15, 15 agents + world, 20 Hz, {args.duration:g} s real time "
          f"(CPU: {os.cpu_count()} cores)")
    summary, sampler = run_sampled_fleet(sc, "paper-15", args.duration, tmp / "plain")
    f = loop_figures(summary, sampler)
    print(f"  periods {f['periods']}, misses {f['misses']}; gossip p50 {f['p50_ms']:.2f} ms; "
          f"RSS per agent median {f['rss_median_mb']:.0f} MB (private dirty "
          f"{f['private_dirty_mb']:.0f} MB), world {f['world_rss_mb']:.0f} MB; "
          f"CPU per agent {f['cpu_agent_percent']:.1f}% of a core, world "
          f"{f['cpu_world_percent']:.1f}%; world late ticks {f['world_late_ticks']}, max lag "
          f"{f['world_max_lag_ms']:.0f} ms")
    ok &= check("missed deadlines", f["miss_percent"], 1.0, "%")
    ok &= check("gossip latency p99", f["p99_ms"], 10.0, "ms")
    ok &= check("RSS per agent (max)", f["rss_max_mb"], 80.0, "MB")
    ok &= check("crashes", f["crashes"], 0, "")

    print(f"2. the same in the lockstep world ({args.duration:g} s simulated)")
    rec = run_lockstep(sc, duration_s=args.duration)
    fleet_pos = np.array([a["position"] for a in summary["agents"]])
    lock_pos = rec.points[-1]
    dpos = float(np.hypot(*(fleet_pos - lock_pos).T).max())
    fleet_ratio = np.array([a["region_ratio"] for a in summary["agents"]])
    lock_ratio = rec.areas[-1] / rec.workspace.area
    dratio = float(np.abs(fleet_ratio - lock_ratio).max())
    ok &= check("final positions, fleet vs lockstep (max)", dpos, 0.05, "m")
    ok &= check("region ratios, fleet vs lockstep (max)", dratio, 0.01, "")
    # The same comparison, invariant to which centroidal equilibrium was reached: robot 1's
    # share (the degraded one), the sorted shares of the others, and the coverage cost H0.
    sorted_gap = float(np.abs(np.sort(fleet_ratio[1:]) - np.sort(lock_ratio[1:])).max())
    h0_fleet = final_h0(np.load(tmp / "plain" / "timeseries.npz"))
    h0_lock = final_h0(rec)
    print(f"  (equilibrium-invariant: robot 1's ratio {fleet_ratio[0]:.4f} against "
          f"{lock_ratio[0]:.4f}; the others' sorted ratios within {sorted_gap:.4f}; final "
          f"cost H0 {h0_fleet:.4f} against {h0_lock:.4f}, {100 * (h0_fleet / h0_lock - 1):+.2f}%)")
    # Baseline: the lockstep world against itself with every start moved by about 1 cm, less
    # than the fleet's own timing moves the robots (a control period at 0.65 m/s is 3 cm).
    moved = nudged(sc, 0.01, seed=0)
    rec_m = run_lockstep(moved, duration_s=args.duration)
    print(f"  baseline, lockstep against lockstep with the starts moved 1 cm: positions "
          f"{float(np.hypot(*(rec_m.points[-1] - lock_pos).T).max()):.3g} m, ratios "
          f"{float(np.abs(rec_m.areas[-1] - rec.areas[-1]).max() / rec.workspace.area):.3g}")

    # paper-15 has many centroidal equilibria, and an asynchronous fleet may settle in another
    # one than the lockstep world; turtlebot-2's equilibrium is unique.
    tb = load_scenario("turtlebot-2")
    print(f"2b. turtlebot-2 (2 robots, one equilibrium): fleet and lockstep, {tb.duration_s:g} s")
    summary_t, _ = run_sampled_fleet(tb, "turtlebot-2", tb.duration_s, tmp / "turtlebot-2")
    rec_t = run_lockstep(tb)
    pos_t = np.array([a["position"] for a in summary_t["agents"]])
    ratio_t = np.array([a["region_ratio"] for a in summary_t["agents"]])
    ok &= check("turtlebot-2 final positions, fleet vs lockstep (max)",
                float(np.hypot(*(pos_t - rec_t.points[-1]).T).max()), 0.05, "m")
    ok &= check("turtlebot-2 region ratios, fleet vs lockstep (max)",
                float(np.abs(ratio_t - rec_t.areas[-1] / rec_t.workspace.area).max()), 0.01, "")

    if not args.skip_kill:
        at = args.kill_at
        print(f"3. paper-15 with robot 8 killed at {at:g} s")
        extra = f'\n[[faults]]\nkind = "kill"\nat_s = {at!r}\nrobot = 8\n'
        path = scenario_file(sc, tmp, "paper-15", extra)
        ksc = replace(sc, faults=(ProcessFault("kill", at, 8),))
        summary_k, _ = run_sampled_fleet(ksc, str(path), args.duration, tmp / "kill")
        (o,) = summary_k["fleet"]["fault_outcomes"]
        print(f"  outcome: {o}")
        ok &= check("every other agent drops the dead one", o["detect_s"] if o["detect_s"]
                    is not None else float("inf"), 1.0, "s")
        rc = o.get("reconverged_s")
        ok &= check("cost re-converges (all survivors within 0.1 m of their centroid)",
                    rc if rc is not None else float("inf"), args.duration - at, "s")

    if args.stretch:
        ssc = stretch_scenario()
        robots = "robots = [\n" + "".join(
            f"    {{ id = {r.id}, pose = [{r.pose[0]!r}, {r.pose[1]!r}, {r.pose[2]!r}], "
            f"gain = [{r.gain[0]!r}, {r.gain[1]!r}], radius = {r.radius!r} }},\n"
            for r in ssc.robots) + "]\n"
        path = scenario_file(ssc, tmp, "paper-15", robots_toml=robots)
        print(f"4. stretch: 50 agents at 10 Hz, {args.duration:g} s")
        summary_s, sampler_s = run_sampled_fleet(load_scenario(path), str(path), args.duration,
                                         tmp / "stretch")
        g = loop_figures(summary_s, sampler_s)
        print(f"  periods {g['periods']}, misses {g['misses']}; gossip p50 {g['p50_ms']:.2f} ms, "
              f"p99 {g['p99_ms']:.2f} ms; RSS per agent {g['rss_median_mb']:.0f} MB; CPU per "
              f"agent {g['cpu_agent_percent']:.1f}%, world {g['cpu_world_percent']:.1f}%; world "
              f"late ticks {g['world_late_ticks']}, max lag {g['world_max_lag_ms']:.0f} ms")
        check("stretch: missed deadlines", g["miss_percent"], 1.0, "%")
    print(f"outputs in {tmp}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
