"""A first run that explains itself: a cold start (empty kernel cache) against a warm one.

Usage: python bench/cold_start.py [--scenario turtlebot-2] [--duration 1] [--demo]

Runs ``simworld run SCENARIO --duration D --no-mcap`` (with ``--demo``: ``swarm demo --scenario
SCENARIO --duration D``, the README's first command, a fleet of agent processes) twice in
subprocesses on one fresh, empty ``SWARM_KERNEL_CACHE``: first cold (numba compiles every
kernel), then warm (the baseline, same run, kernels cached). For the cold run it prints the
seconds from the process's start to its first line of output (target <= 2 s), the longest
silence between two lines while it compiles (target <= 10 s), and summary.json's
``compile_time_s`` and ``wall_time_s``, beside the warm run's. Exit code 0 when both targets
are met. On a shared machine the figures move with its load (the load average is printed).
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

ROOT = Path(__file__).resolve().parents[1]
TARGET_FIRST_S = 2.0
TARGET_GAP_S = 10.0


def timed_run(cache: Path, out: Path, scenario: str, duration: float, demo: bool = False
              ) -> tuple[list[tuple[float, str]], float, dict]:
    """(output lines with their seconds since the start, total seconds, summary): stderr of
    ``simworld run``, or stdout and stderr of ``swarm demo`` (it prints on both)."""
    env = dict(os.environ, SWARM_KERNEL_CACHE=str(cache), PYTHONUNBUFFERED="1",
               PYTHONPATH=str(ROOT))
    env.pop("NUMBA_CACHE_DIR", None)
    t0 = time.monotonic()
    argv = (["swarm.cli", "demo", "--scenario", scenario, "--duration", str(duration), "--out",
             str(out)] if demo else
            ["simworld.cli", "run", scenario, "--duration", str(duration), "--no-mcap", "--out",
             str(out)])
    p = subprocess.Popen([sys.executable, "-m", *argv], cwd=str(ROOT), env=env,
                         stdout=subprocess.PIPE if demo else subprocess.DEVNULL,
                         stderr=subprocess.STDOUT if demo else subprocess.PIPE, text=True)
    stream = p.stdout if demo else p.stderr
    lines = []
    assert stream is not None
    for raw in stream:  # the progress line of the steps ends in \r: split on it too
        for text in raw.replace("\r", "\n").splitlines():
            if text.strip():
                lines.append((time.monotonic() - t0, text.strip()))
    p.wait()
    total = time.monotonic() - t0
    if p.returncode != 0:
        raise SystemExit(f"run failed ({p.returncode}):\n" + "\n".join(t for _, t in lines[-20:]))
    found = sorted(out.rglob("summary.json"))
    return lines, total, json.loads(found[0].read_text()) if found else {}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="turtlebot-2")
    ap.add_argument("--duration", type=float, default=1.0)
    ap.add_argument("--demo", action="store_true", help="time `swarm demo` instead")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    with tempfile.TemporaryDirectory(prefix="swarm-cold-") as tmp:
        cache = Path(tmp) / "cache"
        cold, cold_total, cold_s = timed_run(cache, Path(tmp) / "cold", args.scenario,
                                             args.duration, args.demo)
        warm, warm_total, warm_s = timed_run(cache, Path(tmp) / "warm", args.scenario,
                                             args.duration, args.demo)
    print("cold run's output (seconds since its start):")
    for t, text in cold:
        print(f"  {t:6.1f}  {text[:160]}")
    compiling = [t for t, text in cold if "compil" in text]
    first = cold[0][0] if cold else float("inf")
    marks = [0.0] + compiling
    gap = max((b - a for a, b in zip(marks, marks[1:])), default=float("inf"))
    print(f"cold: first line after {first:.2f} s (target <= {TARGET_FIRST_S:g} s): "
          f"{cold[0][1][:100] if cold else '-'}")
    print(f"cold: {len(compiling)} lines while compiling, longest silence {gap:.1f} s "
          f"(target <= {TARGET_GAP_S:g} s)")
    for name, s, total in (("cold", cold_s, cold_total), ("warm (baseline)", warm_s, warm_total)):
        print(f"{name}: {total:.1f} s in all; summary compile_time_s "
              f"{s.get('compile_time_s', float('nan')):.1f}, wall_time_s "
              f"{s.get('wall_time_s', float('nan')):.2f}")
    met = first <= TARGET_FIRST_S and gap <= TARGET_GAP_S
    print("targets " + ("met" if met else "NOT met"))
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())
