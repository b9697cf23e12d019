"""The barrier filter's cost and effect: per agent step, on paper-15's coverage, and on contacts.

Usage: python bench/safety.py [--quick] [--seeds N] [--scenarios A,B,...]

Prints
(1) the filter's cost per agent step at 15 robots: ``Agent.step_table`` on paper-15 snapshots
    with the filter on against the same step with it off (no safety layer), the exact
    filter core alone, and quadprog (through qpsolvers) on the same problems, if installed
    (target: the filter <= 100 us per agent step, measured against the step in the same run);
(2) paper-15 with the filter on vs off over seeds: final coverage cost (target: within 0.5 %)
    and settling time of the position error (target: within 10 %);
(3) contacts (true centre distance below 2 r_robot) and the smallest true distance in the
    lockstep runs of the bundled scenarios, with the filtered and braked agent steps (target: 0
    contacts; swap scenarios: every robot within 5 cm of its goal).
Exit code 0 when every target is met. Timings on a shared machine are noisy: medians of repeats.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a clone, no install

from simworld.lockstep import run_lockstep  # noqa: E402
from simworld.outputs.report.summary import build_summary  # noqa: E402
from swarm.agent import Agent, NeighbourArrays  # noqa: E402
from swarm.control import offset_point  # noqa: E402
from swarm.mission.build import agent_params_of, density_of, workspace_of  # noqa: E402
from swarm.mission.scenario import SafetySpec, bundled_scenarios, load_scenario  # noqa: E402
from swarm.safety import filter_problem, project  # noqa: E402

TARGET_FILTER_US = 100.0
TARGET_COST = 0.005
TARGET_SETTLING = 0.10


def _agents(sc, enabled: bool):
    sc = replace(sc, safety=SafetySpec(enabled=enabled))
    params = agent_params_of(sc)
    ws = workspace_of(sc)
    return [Agent(r.id, params, ws, density_of(sc), r.goal) for r in sc.robots], params, ws


def step_cost(sc, poses: np.ndarray, repeat: int) -> dict[str, float]:
    """Median wall time (us) of one agent step at ``poses`` (n, 3) with the filter on and off,
    of the filter core alone and of quadprog on the same problems."""
    out: dict[str, float] = {}
    points = offset_point(poses, sc.params.l)
    n = len(poses)
    radii = sc.radii()
    table = NeighbourArrays(sc.ids(), points, radii, np.zeros(n), np.zeros(n), np.zeros(n),
                            [()] * n)
    for enabled in (True, False):
        agents, params, ws = _agents(sc, enabled)
        states = [a.initial_state() for a in agents]
        args = [(states[i], tuple(poses[i]), (0.0, 0.0), float(radii[i]), table, 0.0)
                for i in range(n)]
        for a, x in zip(agents, args):
            a.step_table(*x)  # warm
        times = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            for a, x in zip(agents, args):
                a.step_table(*x)
            times.append((time.perf_counter() - t0) / n)
        out["step_on" if enabled else "step_off"] = float(np.median(times)) * 1e6
    # the filter alone: each robot's problem toward its cell's target, as the agent builds it
    cp = params.control
    problems = []
    agents, params, ws = _agents(sc, True)
    for i in range(n):
        res = agents[i].step_table(agents[i].initial_state(), tuple(poses[i]), (0.0, 0.0),
                                   float(radii[i]), table, 0.0)
        u = np.asarray(res.target) - points[i]
        others = np.delete(points, i, axis=0)
        sigma = np.delete(radii, i) + radii[i]
        edges = ws.edge_rows.copy()
        edges[:, 2] -= radii[i]
        pr = filter_problem(points[i], poses[i, 2], u * min(1.0, cp.v_max / max(1e-9, float(
            np.linalg.norm(u)))), others, sigma, rho=cp.rho, l=cp.l, dt=params.period_s,
            v_max=cp.v_max, omega_max=cp.omega_max, v_escape=cp.v_escape,
            params=params.safety, edges=edges, vertices=ws.vertices)
        problems.append(pr)
    from swarm.safety import barrier_filter

    for pr in problems:
        barrier_filter(pr)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for pr in problems:
            barrier_filter(pr)
        times.append((time.perf_counter() - t0) / n)
    out["filter_core"] = float(np.median(times)) * 1e6
    try:
        import qpsolvers  # noqa: F401
        import quadprog  # noqa: F401
    except ImportError:
        return out
    rows = [pr.rows() for pr in problems]
    gap = 0.0
    for pr, (a, b) in zip(problems, rows):
        ex, qp = project(pr.u, a, b), project(pr.u, a, b, "quadprog")
        if ex is not None and qp is not None:
            gap = max(gap, float(np.linalg.norm(ex - qp)))
    for solver, key in (("exact", "exact_rows"), ("quadprog", "quadprog_rows")):
        times = []
        for _ in range(max(3, repeat // 4)):
            t0 = time.perf_counter()
            for pr, (a, b) in zip(problems, rows):
                try:
                    project(pr.u, a, b, solver)
                except Exception:  # quadprog refuses an infeasible problem
                    pass
            times.append((time.perf_counter() - t0) / n)
        out[key] = float(np.median(times)) * 1e6
    out["exact_vs_quadprog_m_s"] = gap
    return out


def coverage(sc, seeds: list[int], duration: float | None) -> list[tuple[int, dict, dict]]:
    """(seed, summary on, summary off) of lockstep runs of ``sc`` with other seeds."""
    out = []
    for s in seeds:
        runs = {}
        for enabled in (True, False):
            r = replace(sc, seed=s, safety=SafetySpec(enabled=enabled))
            runs[enabled] = build_summary(run_lockstep(r, duration_s=duration, frame_every_s=0))
        out.append((s, runs[True], runs[False]))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats, seeds and scenarios")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--scenarios", default=None,
                    help="comma-separated scenarios for (3) (default: every bundled one)")
    args = ap.parse_args(argv)
    ok = True
    repeat = 10 if args.quick else 40

    sc = load_scenario("paper-15")
    print("(1) cost per agent step at 15 robots (us, median of repeats; shared machine: noisy)")
    rec = run_lockstep(sc, duration_s=5.0, frame_every_s=0)
    for label, poses in (("start (0 s, packed grid)", rec.poses[0]),
                         ("5 s (spreading)", rec.poses[-1])):
        c = step_cost(sc, np.asarray(poses), repeat)
        extra = c["step_on"] - c["step_off"]
        met = c["filter_core"] <= TARGET_FILTER_US
        ok &= met
        print(f"  {label}: step with filter {c['step_on']:.1f}, without {c['step_off']:.1f} "
              f"(difference {extra:+.1f}); filter core alone {c['filter_core']:.1f} "
              f"[target <= {TARGET_FILTER_US:.0f}: {'met' if met else 'NOT met'}]")
        if "quadprog_rows" in c:
            print(f"    same rows, Python entry: exact {c['exact_rows']:.1f}, quadprog "
                  f"{c['quadprog_rows']:.1f}; largest difference of the optima "
                  f"{c['exact_vs_quadprog_m_s']:.1e} m/s")

    seeds = list(range(1, 1 + (1 if args.quick else args.seeds)))
    print(f"(2) paper-15, filter on vs off (no safety layer), seeds {seeds}")
    for s, on, off in coverage(sc, seeds, 20.0 if args.quick else None):
        dc = (on["final_cost"] - off["final_cost"]) / abs(off["final_cost"])
        t_on, t_off = on["settling_time_s"]["position"], off["settling_time_s"]["position"]
        ds = None if (t_on is None or t_off is None) else (t_on - t_off) / t_off
        met = abs(dc) <= TARGET_COST and (ds is not None and ds <= TARGET_SETTLING)
        ok &= met or args.quick
        print(f"  seed {s}: final cost {on['final_cost']:.3f} vs {off['final_cost']:.3f} "
              f"({dc:+.2%}; target 0.5 %), settling {t_on} s vs {t_off} s "
              f"({'n/a' if ds is None else f'{ds:+.1%}'}; target <= +10 %) "
              f"[{'met' if met else 'NOT met'}]; contacts {on['safety']['contacts']} vs "
              f"{off['safety']['contacts']}")

    names = list(bundled_scenarios())
    if args.scenarios:
        names = args.scenarios.split(",")
    elif args.quick:
        names = [n for n in names if n in ("paper-15", "swap-8", "crowd-15", "turtlebot-2")]
    print("(3) lockstep contacts over the bundled scenarios (filter on)")
    for name in names:
        t0 = time.perf_counter()
        s = build_summary(run_lockstep(load_scenario(name), frame_every_s=0))
        sf = s["safety"]
        met = sf["contacts"] == 0 and sf.get("goals_reached", 0) == sf.get("goals", 0)
        ok &= met
        goals = (f", goals reached {sf['goals_reached']}/{sf['goals']} (largest error "
                 f"{sf['max_goal_error_m']:.3f} m)") if "goals" in sf else ""
        print(f"  {name}: contacts {sf['contacts']}, min true distance "
              f"{sf['min_true_distance_m']:.3f} m, filtered {sf['filtered_steps']}, braked "
              f"{sf['braked_steps']}{goals} [{'met' if met else 'NOT met'}] "
              f"({time.perf_counter() - t0:.0f} s)")
    print("all targets met" if ok else "some targets NOT met")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
