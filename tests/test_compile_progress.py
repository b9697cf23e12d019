"""The progress line while the numeric kernels compile (swarm/compile_progress.py), and the
compilation time kept apart from the run's wall time."""

from __future__ import annotations

import io
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from swarm import compile_progress as cp

ROOT = Path(__file__).resolve().parents[1]


def _wait_for(pred, timeout_s: float = 5.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return False


def test_progress_line_at_start_every_period_and_at_the_end():
    out = io.StringIO()
    line = cp.ProgressLine("prog", out, every_s=0.3, poll_s=0.02, settle_s=0.2).start()
    try:
        t0 = time.monotonic()
        cp._WATCH.started("swarm.geometry.fake_kernel")
        assert _wait_for(lambda: "compiling" in out.getvalue(), 1.0)
        assert time.monotonic() - t0 < 1.0
        assert "swarm.geometry.fake_kernel" in out.getvalue().splitlines()[0]
        cp._WATCH.started("numba.helper")  # a nested numba helper: the project's name is shown
        assert _wait_for(lambda: out.getvalue().count("\n") >= 3, 2.0)
        assert "numba.helper" not in out.getvalue()
        cp._WATCH.ended()
        cp._WATCH.ended()
        assert _wait_for(lambda: "compiled: 2 in" in out.getvalue(), 2.0)
        lines = out.getvalue().splitlines()
        assert all(x.startswith("prog: ") for x in lines)
        assert "(0 done," in lines[1] or "done," in lines[1]
    finally:
        line.stop()


def test_activity_is_reported_and_compile_seconds_count_outermost_compilations():
    out = io.StringIO()
    line = cp.ProgressLine("prog", out, every_s=10.0, poll_s=0.02, settle_s=0.05).start()
    try:
        with cp.activity("building the ahead-of-time kernels"):
            assert _wait_for(lambda: "building the ahead-of-time kernels" in out.getvalue())
        assert _wait_for(lambda: "compiled" in out.getvalue())
    finally:
        line.stop()
    s0 = cp.compile_seconds()
    cp._WATCH.started("swarm.a")
    cp._WATCH.started("swarm.b")
    time.sleep(0.1)
    cp._WATCH.ended()
    cp._WATCH.ended()
    assert 0.09 < cp.compile_seconds() - s0 < 1.0


def test_a_real_numba_compilation_is_seen():
    from swarm import kernels

    kernels._jit()  # imports numba and installs the watch
    assert cp._WATCH.installed
    import numba

    def fresh_kernel_for_the_watch(x):
        return x * 2.0 + 1.0

    f = numba.njit(cache=False)(fresh_kernel_for_the_watch)
    s0 = cp.compile_seconds()
    snap0 = cp._WATCH.snapshot()
    assert f(1.0) == 3.0
    assert cp._WATCH.snapshot().done > snap0.done
    assert cp.compile_seconds() > s0


def test_cold_cache(tmp_path):
    assert cp.cold_cache(tmp_path / "missing")
    assert cp.cold_cache(tmp_path)
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "k.nbi").write_bytes(b"")
    assert not cp.cold_cache(tmp_path)


def test_a_cold_cache_is_announced_once_per_process(tmp_path, monkeypatch):
    monkeypatch.setattr(cp, "_announced", False)
    out = io.StringIO()
    (tmp_path / "warm").mkdir()
    (tmp_path / "warm" / "k.nbi").write_bytes(b"")
    assert not cp.announce_if_cold("prog", tmp_path / "warm", out) and out.getvalue() == ""
    assert cp.announce_if_cold("prog", tmp_path / "cold", out)
    assert cp.announce_if_cold("prog", tmp_path / "cold", out)  # swarm demo, then simworld fleet
    assert out.getvalue().count("first run") == 1


def test_a_first_run_reports_its_imports_and_one_line_serves_the_process(tmp_path, monkeypatch):
    monkeypatch.setattr(cp, "_announced", False)
    monkeypatch.setattr(cp, "_running", None)
    out = io.StringIO()
    line = cp.start_progress("prog", tmp_path / "empty", out, every_s=0.2)
    try:
        assert cp.start_progress("other", tmp_path / "empty", out) is line
        assert _wait_for(lambda: "loading numba and the kernel modules" in out.getvalue())
        line.loaded()
        time.sleep(0.4)  # nothing compiled yet: no "compiled" line, the burst goes on
        assert "compiled:" not in out.getvalue()
        cp._WATCH.started("swarm.first_kernel")
        cp._WATCH.ended()
        assert _wait_for(lambda: "compiled: 1 in" in out.getvalue(), 5.0)
    finally:
        line.stop()
    assert out.getvalue().splitlines()[0].startswith("prog: first run with the kernel cache")


def test_lockstep_keeps_compilation_apart_from_wall_time(monkeypatch):
    import simworld.lockstep as lockstep
    from simworld.outputs.report.summary import build_summary
    from swarm.mission.scenario import load_scenario

    ticks = iter([0.0, 7.5])
    monkeypatch.setattr(lockstep, "compile_seconds", lambda: next(ticks))
    t0 = time.perf_counter()
    rec = lockstep.run_lockstep(load_scenario("paper-15"), duration_s=0.2, frame_every_s=0)
    total = time.perf_counter() - t0
    assert rec.compile_time_s == 7.5
    assert rec.wall_time_s == 0.0 or rec.wall_time_s < total  # 7.5 s taken off, floored at 0
    s = build_summary(rec)
    assert s["compile_time_s"] == 7.5 and s["summary_version"] == 2


def _cold_run(cache: Path, out: Path, argv: list[str]) -> subprocess.Popen:
    env = dict(os.environ, SWARM_KERNEL_CACHE=str(cache), PYTHONUNBUFFERED="1")
    env.pop("NUMBA_CACHE_DIR", None)
    return subprocess.Popen([sys.executable, "-m", *argv], cwd=str(ROOT), env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def test_cold_start_prints_at_once_and_while_compiling(tmp_path):
    """A fresh kernel cache: the first line comes at once (target 2 s; 5 s allowed here for a
    loaded machine), then progress lines while numba compiles; stopped after two of them."""
    t0 = time.monotonic()
    p = _cold_run(tmp_path / "cache", tmp_path / "out",
                  ["simworld.cli", "run", "paper-15", "--duration", "1", "--no-mcap",
                   "--out", str(tmp_path / "out")])
    seen: list[tuple[float, str]] = []
    try:
        assert p.stderr is not None
        for text in p.stderr:
            seen.append((time.monotonic() - t0, text.strip()))
            if sum("compiling the numeric kernels" in s for _, s in seen) >= 2:
                break
    finally:
        p.kill()
        p.wait()
    assert seen, "nothing printed"
    assert "first run with the kernel cache" in seen[0][1] and seen[0][0] < 5.0, seen
    progress = [(t, s) for t, s in seen if "compiling the numeric kernels" in s]
    assert len(progress) == 2, seen
    assert progress[1][0] - progress[0][0] < 15.0, seen  # every 5 s, starved on a loaded host


@pytest.mark.slow
def test_cold_run_reports_its_compilation_apart(tmp_path):
    import json

    p = _cold_run(tmp_path / "cache", tmp_path / "out",
                  ["simworld.cli", "run", "paper-15", "--duration", "1", "--no-mcap",
                   "--out", str(tmp_path / "out")])
    _, err = p.communicate(timeout=900)
    assert p.returncode == 0, err
    assert "numeric kernels compiled:" in err
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["compile_time_s"] > 1.0 and s["wall_time_s"] < s["compile_time_s"]
