"""What limits the "wls" estimator's steady-state error under Kobuki sensing: an ablation.

Usage: python bench/wls_diagnosis.py [--scenario turtlebot-2] [--seeds N] [--duration S]
       [--case NAME ...] [--est KEY=VALUE ...] [--jobs J]

Runs the scenario in the lockstep world with the ``wls`` estimator over seeds 1..N for each
case, a ``kobuki`` model with one source of error switched off (``--case``): ``kobuki`` (all),
``no-slip`` (slip_std = 0), ``no-gyro`` (no gyro noise or bias), ``no-lag`` (motor_tau_s = 0),
``no-accel`` (acceleration limits 100x), ``quantisation`` (slip, gyro, lag off: only the
encoders and the packet timing). Per case it prints the final |K_hat - K| / K (median and 95th
percentile over robots, axes and seeds), the signed error's median and how many of the samples
are positive (a bias shows one sign), the same along x (turtlebot-2's direction of approach),
and the median |error| at 10, 20, 30, 45 and 60 s (a variance that a longer memory removes falls
with time; a bias does not). ``--est`` overrides the estimator's parameters (``WindowedParams``
fields) on top of what the scenario's ``[sensing]`` table sets.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a clone, no install

import simworld.lockstep as lockstep  # noqa: E402
from swarm.mission.build import agent_params_of  # noqa: E402
from swarm.mission.scenario import load_scenario  # noqa: E402
from swarm.mission.sensing import sensing_preset  # noqa: E402

CASES: dict[str, dict[str, Any]] = {
    "kobuki": {},
    "no-slip": {"slip_std": 0.0},
    "no-gyro": {"gyro_noise": 0.0, "gyro_bias_std": 0.0},
    "no-lag": {"motor_tau_s": 0.0},
    "no-accel": {"linear_accel": 50.0, "linear_decel": 60.0, "angular_accel": 350.0,
                 "angular_decel": 420.0},
    "quantisation": {"slip_std": 0.0, "gyro_noise": 0.0, "gyro_bias_std": 0.0,
                     "motor_tau_s": 0.0, "linear_accel": 50.0, "linear_decel": 60.0,
                     "angular_accel": 350.0, "angular_decel": 420.0},
}
TIMES_S = (10.0, 20.0, 30.0, 45.0, 60.0)


def one(job: tuple[str, str, int, float | None, dict, str]) -> tuple[np.ndarray, np.ndarray]:
    """Signed relative error (K_hat - K) / K of every robot and axis, (T, n, 2), of one run."""
    scenario, case, seed, duration, est, preset = job
    sc = load_scenario(scenario)
    sens = dataclasses.replace(sensing_preset(preset), **CASES[case])
    sc = dataclasses.replace(sc, seed=seed, sensing=sens)

    def params_of(s, estimator="hnn", weight_law="paper"):
        p = agent_params_of(s, estimator, weight_law)
        merged = {**(p.estimator_params or {}), **est}
        return dataclasses.replace(p, estimator_params=merged)

    lockstep.agent_params_of = params_of  # the estimator overrides, this process only
    rec = lockstep.run_lockstep(sc, "wls", duration_s=duration, frame_every_s=0)
    return np.asarray((rec.k_hat - rec.true_gain) / rec.true_gain), np.asarray(rec.t)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="turtlebot-2")
    ap.add_argument("--preset", default="kobuki")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--case", action="append", choices=sorted(CASES))
    ap.add_argument("--est", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--per-robot", action="store_true", help="print each seed's final errors")
    a = ap.parse_args()
    est = {k: float(v) for k, v in (s.split("=", 1) for s in a.est)}
    for case in a.case or ["kobuki"]:
        jobs = [(a.scenario, case, s, a.duration, est, a.preset) for s in range(1, a.seeds + 1)]
        with ProcessPoolExecutor(a.jobs) as pool:
            out = list(pool.map(one, jobs))
        t = out[0][1]
        err = np.stack([o[0] for o in out])  # (seeds, T, n, 2)
        final = err[:, -1].reshape(-1)
        at = []
        for ts in TIMES_S:
            k = int(np.searchsorted(t, ts - 1e-9))
            if k < len(t):
                at.append(f"{ts:g}s {100 * np.median(np.abs(err[:, k])):.3f}")
        print(f"{a.scenario} {a.preset} case={case} est={est or '-'}: final |err| median "
              f"{100 * np.median(np.abs(final)):.3f} %, p95 {100 * np.percentile(np.abs(final), 95):.3f} %;"
              f" signed median {100 * np.median(final):+.3f} %, positive {int(np.sum(final > 0))}/"
              f"{final.size}; x axis signed median {100 * np.median(err[:, -1, :, 0]):+.3f} %, "
              f"positive {int(np.sum(err[:, -1, :, 0] > 0))}/{err[:, -1, :, 0].size}; "
              f"median |err| at {', '.join(at)} %", flush=True)
        if a.per_robot:
            for s, o in enumerate(out, start=1):
                e = o[0][-1]
                print(f"  seed {s:2d}: " + "  ".join(f"r{i} {100 * e[i, 0]:+.3f} {100 * e[i, 1]:+.3f}"
                                                     for i in range(e.shape[0])))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
