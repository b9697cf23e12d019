"""A rehearsal of a deployment (``simworld fleet --drive kobuki``) against its lockstep baseline.

Usage: python bench/rehearsal.py [--scenario paper-15] [--duration 30] [--scales 1,0.5,0.25]
                                 [--seeds 15] [--out DIR]

For every seed: the scenario with ``[sensing] preset = "kobuki"`` and that seed, run

1. in the lockstep world (the baseline, same seed and duration): its final coverage cost;
2. as a rehearsal at every ``--time-scale`` of ``--scales``: every robot's agent,
   its real ``swarm-bridge kobuki`` on a pty and the world. Figures: missed control deadlines (%
   of the agents' steps; target < 1 %), the world's late ticks (%), serial stalls the bridges
   saw (a base silent for > 100 ms of wall time, scaled), the load average over the run (the
   machine is shared), and the final cost against the lockstep one.

Prints one line per run, then per seed the largest time scale at which fewer than 1 % of the
deadlines were missed (or that none did). Exit code 0 when some scale held for every seed.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a clone, no install

import numpy as np  # noqa: E402
import tomli_w  # noqa: E402

from simworld.fleet.launcher import Fleet  # noqa: E402
from simworld.lockstep import run_lockstep  # noqa: E402
from swarm.mission.scenario import load_scenario, resolve_scenario  # noqa: E402
from swarm.validation import ScenarioError, read_toml  # noqa: E402

TARGET_MISSED = 0.01


def scenario_copy(ref: str, seed: int, folder: Path) -> Path:
    """The scenario file of ``ref`` with ``seed`` and ``[sensing] preset = "kobuki"``."""
    data = read_toml(resolve_scenario(ref), ScenarioError, "scenario")
    data["seed"] = seed
    data["sensing"] = {"preset": "kobuki"}
    path = folder / f"{data['name']}-seed{seed}.toml"
    path.write_text(tomli_w.dumps(data))
    return path


TICKS = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float | None:
    """CPU seconds (user + system) of process ``pid`` so far, or None when it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / TICKS


class Sampler:
    """Sampled by the fleet's progress callback during the scenario: the 1-minute load
    average, and the CPU seconds each child used over the run (first to last sample)."""

    def __init__(self) -> None:
        self.fleet: Fleet | None = None
        self.samples: list[float] = []
        self.first: dict[int, tuple[str, float, float]] = {}
        self.last: dict[int, tuple[float, float]] = {}
        self._at = 0.0

    def __call__(self, t: float, total: float, view: dict) -> None:
        now = time.monotonic()
        if now - self._at < 1.0 or self.fleet is None:
            return
        self._at = now
        self.samples.append(os.getloadavg()[0])
        for c in self.fleet.children:
            cpu = cpu_s(c.popen.pid)
            if cpu is None:
                continue
            self.first.setdefault(c.popen.pid, (c.role, now, cpu))
            self.last[c.popen.pid] = (now, cpu)

    def cpu_share(self) -> dict[str, float]:
        """Per role, the mean share of one core a process of that role used (%)."""
        shares: dict[str, list[float]] = {}
        for pid, (role, t0, c0) in self.first.items():
            t1, c1 = self.last[pid]
            if t1 > t0:
                shares.setdefault(role, []).append(100.0 * (c1 - c0) / (t1 - t0))
        return {r: sum(v) / len(v) for r, v in shares.items()}


def rehearse(path: Path, duration: float, scale: float, out: Path) -> dict:
    """One rehearsal; its figures."""
    sc = load_scenario(path)
    load = Sampler()
    fleet = Fleet(sc, str(path), out, duration_s=duration, time_scale=scale, mcap=False,
                  drive="kobuki", progress=load)
    load.fleet = fleet
    summary = fleet.run()
    f, w = summary["fleet"], summary["fleet"]["world"]
    bridges = f.get("bridges", {}).values()
    return {
        "missed": f["deadline_misses"] / max(1, f["agent_steps"]),
        "late": w["late_ticks"] / max(1, w["ticks"]),
        "max_lag_ms": w["max_lag_ms"],
        "stalls": sum(int(b.get("serial_stalls", 0)) for b in bridges),
        "load": sum(load.samples) / max(1, len(load.samples)),
        "cost": summary["final_cost"], "sim_time_s": summary["sim_time_s"],
        "crashes": f["crashes"], "processes": f["processes"], "cpu": load.cpu_share()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="paper-15")
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--scales", default="1,0.5,0.25")
    ap.add_argument("--seeds", default="15")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    scales = [float(s) for s in args.scales.split(",")]
    seeds = [int(s) for s in args.seeds.split(",")]
    out = args.out or Path(tempfile.mkdtemp(prefix="rehearsal-"))
    out.mkdir(parents=True, exist_ok=True)
    print(f"cores {os.cpu_count()}, load average at the start {os.getloadavg()[0]:.1f}; "
          f"outputs in {out}", flush=True)
    held_all = True
    for seed in seeds:
        path = scenario_copy(args.scenario, seed, out)
        t0 = time.monotonic()
        base = run_lockstep(load_scenario(path), duration_s=args.duration)
        lock_cost = float(base.cost[-1])
        t_lock = np.asarray(base.t, dtype=float)
        print(f"seed {seed}: lockstep --sensing kobuki, {args.duration:g} s: final cost "
              f"{lock_cost:.2f} ({time.monotonic() - t0:.1f} s)", flush=True)
        held = []
        for scale in scales:
            r = rehearse(path, args.duration, scale, out / f"seed{seed}-x{scale:g}")
            ok = r["missed"] < TARGET_MISSED and r["crashes"] == 0
            # A world that fell behind simulated less: its cost against lockstep's then.
            at = float(np.interp(r["sim_time_s"], t_lock, base.cost))
            if ok:
                held.append(scale)
            print(f"seed {seed} --time-scale {scale:g}: missed deadlines {100 * r['missed']:.2f} % "
                  f"(target < 1 %: {'PASS' if ok else 'FAIL'}), world late ticks "
                  f"{100 * r['late']:.1f} %, max lag {r['max_lag_ms']:.0f} ms, serial stalls "
                  f"{r['stalls']}, load average {r['load']:.1f}, {r['processes']} processes, "
                  f"crashes {r['crashes']}; final cost {r['cost']:.2f} vs lockstep "
                  f"{lock_cost:.2f} ({100 * (r['cost'] / lock_cost - 1):+.1f} %), simulated "
                  f"{r['sim_time_s']:.1f} s (lockstep's cost then {at:.2f}, "
                  f"{100 * (r['cost'] / at - 1):+.1f} %); CPU per process (% of a core): "
                  + ", ".join(f"{k} {v:.1f}" for k, v in sorted(r["cpu"].items())), flush=True)
        best = max(held) if held else None
        held_all &= best is not None
        print(f"seed {seed}: largest time scale with < 1 % missed: "
              f"{'none of ' + args.scales if best is None else f'{best:g}'}", flush=True)
    return 0 if held_all else 1


if __name__ == "__main__":
    sys.exit(main())
