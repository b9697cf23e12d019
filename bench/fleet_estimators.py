"""wls against hnn in process fleets, over seeds, against the lockstep world's same seed.

Usage: nice -n -10 python bench/fleet_estimators.py [--scenario paper-15] [--seeds 1,2,3]
       [--duration 20] [--time-scale 1.0] [--estimators wls,hnn] [--out DIR]

For every seed and estimator: the scenario (its ``seed`` replaced) as a loopback fleet (one agent
process per robot and ``simworld serve``'s world, ``simworld.fleet.launcher.Fleet``) for
``--duration`` s of scenario time at ``--time-scale``, and the same scenario, seed and estimator
in the lockstep world. Per run it prints robot 1's estimate settling time (the last time its
|K_hat - K| / K left 2 % on either axis, s; inf: not settled at the end), robot 1's final error
and the median over the robots of the final error (%), the sorted area shares' max abs
difference from lockstep's, and the load average (other work shares the machine: the fleet runs
in real time, so load shows in it). The summary row per estimator gives the medians over the
seeds and the spread (min-max), with the issue's target beside it: robot-1 settling at most 2 s
median (docs/estimation-and-control.md, 3b; issue 13), and lockstep's settling in the same run.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a clone, no install

from simworld.fleet.launcher import Fleet  # noqa: E402
from simworld.lockstep import run_lockstep  # noqa: E402
from swarm.mission.scenario import load_scenario, resolve_scenario  # noqa: E402

TARGET_SETTLING_S = 2.0
TOL = 0.02


def settling(t: np.ndarray, k_hat: np.ndarray, true: np.ndarray) -> float:
    """Last time (s) the relative error of k_hat (T, 2) left TOL on either axis; inf if at the
    end; 0 if never."""
    err = (np.abs(k_hat - true) / true).max(axis=1)
    bad = np.nonzero(err > TOL)[0]
    if len(bad) == 0:
        return 0.0
    return math.inf if bad[-1] == len(t) - 1 else float(t[bad[-1] + 1])


def metrics(t, k_hat, true, areas, ids, ws_area) -> dict[str, Any]:
    """Robot 1's settling and final error, median final error, sorted shares of one run."""
    i = list(ids).index(1)
    fin = (np.abs(k_hat[-1] - true) / true).max(axis=1)
    return {"settle": settling(t, k_hat[:, i], true[i]), "r1_final": float(fin[i]),
            "median_final": float(np.median(fin)), "shares": np.sort(areas[-1] / ws_area)}


def seeded(src: Path, seed: int, folder: Path) -> Path:
    """A copy of the scenario file with ``seed = N``."""
    text = src.read_text()
    text, n = re.subn(r"(?m)^seed\s*=\s*\d+", f"seed = {seed}", text)
    if n != 1:
        raise SystemExit(f"{src}: expected one 'seed = N' line, found {n}")
    out = folder / f"{src.stem}-s{seed}.toml"
    out.write_text(text)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper-15")
    ap.add_argument("--seeds", default="1,2,3,4,5")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--time-scale", type=float, default=1.0)
    ap.add_argument("--estimators", default="wls,hnn")
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    seeds = [int(s) for s in a.seeds.split(",")]
    ests = a.estimators.split(",")
    root = Path(a.out or tempfile.mkdtemp(prefix="fleet-est-"))
    root.mkdir(parents=True, exist_ok=True)
    src = resolve_scenario(a.scenario)
    rows: dict[str, list[dict]] = {e: [] for e in ests}
    print(f"{a.scenario}, {a.duration:g} s at time scale {a.time_scale:g}, seeds {seeds}; "
          f"outputs in {root}")
    print(f"{'est':4} {'seed':>4} {'r1 settle s':>11} {'(lockstep)':>10} {'r1 final %':>10} "
          f"{'median %':>8} {'shares diff':>11}  load")
    for seed in seeds:
        path = seeded(src, seed, root)
        sc = load_scenario(str(path))
        for est in ests:
            rec = run_lockstep(sc, est, duration_s=a.duration)
            lock = metrics(rec.t, rec.k_hat, rec.true_gain, rec.areas, rec.ids, rec.workspace.area)
            out = root / f"{est}-s{seed}"
            fleet = Fleet(sc, str(path), out, estimator=est, duration_s=a.duration,
                          time_scale=a.time_scale, mcap=False)
            s = fleet.run()
            crashes = s["fleet"]["crashes"]
            ts = np.load(out / "timeseries.npz")
            m = metrics(ts["t"], ts["k_hat"], sc.gains() * np.asarray(sc.params.kp, float),
                        ts["areas"], ts["ids"], float(ts["workspace_area"]))
            n = min(len(m["shares"]), len(lock["shares"]))
            m["shares_diff"] = float(np.abs(m["shares"][:n] - lock["shares"][:n]).max())
            m["lock_settle"] = lock["settle"]
            m["crashes"] = crashes
            rows[est].append(m)
            load = os.getloadavg()
            print(f"{est:4} {seed:4d} {m['settle']:11.2f} {lock['settle']:10.2f} "
                  f"{100 * m['r1_final']:10.2f} {100 * m['median_final']:8.2f} "
                  f"{m['shares_diff']:11.4f}  {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}"
                  + (f"  CRASHES {crashes}" if crashes else ""), flush=True)
    print(f"\nsummary (median over seeds [min-max]); target: robot-1 settling <= "
          f"{TARGET_SETTLING_S:g} s median (lockstep: same seeds)")
    for est in ests:
        r = rows[est]
        if not r:
            continue

        def col(k: str, r: list[dict] = r) -> str:
            v = np.array([x[k] for x in r], dtype=float)
            return f"{np.median(v):.3g} [{v.min():.3g}-{v.max():.3g}]"

        med = float(np.median([x["settle"] for x in r]))
        verdict = "met" if med <= TARGET_SETTLING_S else "NOT met"
        print(f"{est:4} r1 settle s {col('settle')} ({verdict}); lockstep {col('lock_settle')}; "
              f"r1 final {col('r1_final')}; median final {col('median_final')}; "
              f"shares diff {col('shares_diff')}")
    print("load average:", " ".join(f"{v:.1f}" for v in os.getloadavg()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
