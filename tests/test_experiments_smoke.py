"""The smoke suite end to end (CI): `simworld experiments smoke --jobs 2 --no-figures` runs real
fleets (and the serial rig) on loopback; every run must pass and no process may be left behind.
The runs' own figures are left out (seconds of CPU each, beside the next fleet); the suite's
report and its figures are checked."""

import json
import os
import subprocess
import sys
from pathlib import Path

from simworld.experiments.suite import expand, load_suite


def _ours(marker: str) -> list[int]:
    """PIDs of live processes whose command line mentions ``marker`` (our tmp folder)."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (d / "stat").read_text().split(")")[-1].split()[0]
        except OSError:
            continue
        if marker in cmd and state != "Z":
            pids.append(int(d.name))
    return pids


def test_smoke_suite_passes_every_case(tmp_path):
    out = tmp_path / "smoke"
    p = subprocess.run([sys.executable, "-m", "simworld.cli", "experiments", "smoke",
                        "--jobs", "2", "--out", str(out), "--no-figures"],
                       capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stdout + p.stderr
    doc = json.loads((out / "results.json").read_text())
    want = {r.run_id for r in expand(load_suite("smoke"))}
    assert {r["run_id"] for r in doc["rows"]} == want
    failed = [(r["run_id"], [c for c in r["checks"] if not c["ok"]]) for r in doc["rows"]
              if not r["passed"]]
    assert not failed, failed
    rows = {r["fault"]: r for r in doc["rows"]}
    assert rows["loss"]["metrics"]["messages_dropped"] > 0
    assert rows["nan_state"]["metrics"]["messages_rejected"] > 0
    assert rows["serial_loss"]["metrics"]["watchdog_stop_ms"] <= 100.0
    assert all(r["metrics"]["crashes"] == 0 for r in doc["rows"])
    report = (out / "report.md").read_text()
    assert "### Targets" in report and "(figures/cost.png)" in report
    assert (out / "figures" / "cost.png").is_file()
    runs_drawn = sorted(p.name for p in out.rglob("fig4_position_error.png"))
    assert runs_drawn == [], "--no-figures: a run drew its figures"
    assert any(out.rglob("timeseries.npz"))
    assert "[1/" in p.stderr  # progress lines
    assert _ours(str(tmp_path)) == [], "a process of the suite was left behind"
