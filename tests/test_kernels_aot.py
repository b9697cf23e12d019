"""The ahead-of-time kernel build (``swarm.kernels``) against the numba JIT: the same numbers bit
for bit (random agent steps, the public API, lockstep runs), an agent process without numba or
llvmlite, exports that cover every kernel Python calls, and the fallbacks."""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import aot_cases
import numpy as np
import pytest

from swarm import kernels

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def aot_build():
    """The build of the current sources (made here if missing). Without a C compiler it cannot
    be made: the tests that need it are skipped (agents then run under the JIT)."""
    path = kernels.ensure_built()
    if path is None:
        if shutil.which("cc") or shutil.which("gcc"):
            pytest.fail("the ahead-of-time kernel build failed with a C compiler present")
        pytest.skip("no C compiler: no ahead-of-time build")
    return path


def _run_aot(tmp_path, part):
    out = tmp_path / f"{part}.npz"
    env = dict(os.environ, SWARM_KERNELS="aot")
    p = subprocess.run([sys.executable, str(ROOT / "tests" / "aot_cases.py"), str(out), part],
                       env=env, capture_output=True, text=True, timeout=600, cwd=str(ROOT))
    assert p.returncode == 0, p.stdout + p.stderr
    data = dict(np.load(out))
    meta = eval(str(data.pop("__meta__")))  # written by aot_cases.main: a dict literal
    return data, meta, p.stderr


def _compare(aot, jit):
    assert set(aot) == set(jit), sorted(set(aot) ^ set(jit))[:10]
    differ = [k for k in jit if not np.array_equal(aot[k], jit[k], equal_nan=True)]
    assert not differ, (len(differ), differ[:10])


def test_agent_steps_are_identical_bit_for_bit(aot_build, tmp_path):
    aot, meta, _ = _run_aot(tmp_path, "agent")
    assert meta["mode"] == "aot"
    assert set(meta["bindings"].values()) == {"aot"}, meta["bindings"]
    # A process that only steps agents imports neither numba nor llvmlite.
    assert not meta["numba"] and not meta["llvmlite"]
    jit = aot_cases.agent_cases()
    jit.update(aot_cases.api_cases())
    assert kernels.mode() == "jit"  # this process: the JIT, the reference
    assert len(jit) > 1000
    _compare(aot, jit)


def test_lockstep_runs_are_identical_bit_for_bit(aot_build, tmp_path):
    aot, meta, err = _run_aot(tmp_path, "lockstep")
    assert meta["bindings"]["swarm.agent._cell_and_command"] == "aot"
    # the world's kernels are not in the build: numba compiles them on their first call
    assert "simworld.world.dynamics._step_kernel is not in the ahead-of-time build" in err
    _compare(aot, aot_cases.lockstep_cases())


def _writable(t):
    """A numba type with its arrays, also those in tuples, writable, and without a literal value:
    a jitted caller that passes a constant (``True``) makes numba compile a specialisation for
    ``Literal[bool](True)``, which the build's ``bool`` signature covers (order-dependent: seen
    on a cold cache only)."""
    from numba import types

    t = types.unliteral(t)
    if isinstance(t, types.Array):
        return t.copy(readonly=False)
    if isinstance(t, types.BaseTuple):
        return types.BaseTuple.from_types([_writable(item) for item in t])
    return t


def test_declared_signatures_are_what_the_jit_compiles():
    """Every type the JIT compiled an exported kernel for (after the workloads above, in this
    process) is the declared one, up to read-only flags: the build covers the same calls."""
    import importlib

    aot_cases.agent_cases(n_cases=12, steps=2)
    aot_cases.api_cases()
    aot_cases.lockstep_cases(duration_s=0.5)
    seen = set()
    for full, export in kernels.exports().items():
        mod, _, fn = full.rpartition(".")
        disp = getattr(importlib.import_module(mod), fn)
        want = tuple(kernels.numba_type(t) for t in export.args)
        for got in disp.signatures:
            assert tuple(_writable(t) for t in got) == want, (full, got)
            seen.add(full)
    # grouped arguments among them: the neighbour columns, the control constants, pairs
    assert {"swarm.agent._cell_and_command", "swarm.agent._table_command",
            "swarm.control._command_core", "swarm.estimation.neuron._flow_pair",
            "swarm.geometry.density._gauss_moments", "swarm.control._offset_points"} <= seen
    assert len(seen) >= 12


def test_exports_are_declared_where_the_kernels_are_defined():
    """The build's list comes from ``@njit(export=True)`` and the kernels' annotations: a kernel
    without annotations, or with one the build cannot express, is refused when it is defined."""
    ex = kernels.exports()
    assert ex["swarm.estimation.neuron._flow"].args == ("f8",) * 6
    assert ex["swarm.control._command_core"].args == (
        ("f8",) * 3, ("f8",) * 2, ("f8",) * 8, kernels.ArrayType("f8", 2),
        kernels.ArrayType("f8", 1), (kernels.ArrayType("f8", 2), kernels.ArrayType("f8", 2)),
        ("b1",) + ("f8",) * 6)  # SafetyConstants, with the step's own delays
    assert "swarm.geometry.tracing.build" not in ex  # a callee, compiled into its callers

    def untyped(x):
        return x

    def listed(x: list[float]) -> float:
        return x[0]

    for f in (untyped, listed):
        f.__module__ = "swarm.control"
        with pytest.raises(TypeError, match="exported kernel"):
            kernels.argument_types(f)
        with pytest.raises(TypeError, match="swarm.control"):
            kernels.njit(cache=True, export=True)(f)
    def elsewhere(x: float) -> float:
        return x

    elsewhere.__module__ = "simworld.world.dynamics"  # not in the build's sources
    with pytest.raises(ValueError, match="build's sources"):
        kernels.njit(cache=True, export=True)(elsewhere)


def _kernels_of(tree):
    return {n.name for n in tree.body if isinstance(n, ast.FunctionDef)
            and any("njit" in ast.unparse(d) for d in n.decorator_list)}


def test_exports_cover_every_kernel_that_python_code_calls():
    """In swarm/, every kernel called from plain Python is in the build: an agent process never
    needs numba for its own code."""
    files = [f for f in sorted((ROOT / "swarm").rglob("*.py")) if f.name != "kernels.py"]
    trees = {f: ast.parse(f.read_text()) for f in files}
    names = {}
    for f, t in trees.items():
        mod = ".".join(f.relative_to(ROOT).with_suffix("").parts)
        for k in _kernels_of(t):
            names.setdefault(k, []).append(f"{mod}.{k}")
    called = set()
    for t in trees.values():
        for fn in ast.walk(t):
            if not isinstance(fn, ast.FunctionDef) or \
                    any("njit" in ast.unparse(d) for d in fn.decorator_list):
                continue
            for c in ast.walk(fn):
                if isinstance(c, ast.Call):
                    nm = c.func.attr if isinstance(c.func, ast.Attribute) else \
                        getattr(c.func, "id", None)
                    called.update(names.get(nm, ()))
    assert called, "no kernel calls found"
    assert called <= set(kernels.exports()), sorted(called - set(kernels.exports()))


def test_the_key_follows_the_sources(tmp_path, monkeypatch):
    src = tmp_path / "callee.py"
    src.write_text("x = 1\n")
    files = [*kernels.source_files(), src]
    monkeypatch.setattr(kernels, "source_files", lambda: files)
    k1 = kernels.build_key()
    src.write_text("x = 2\n")
    assert kernels.build_key() != k1
    assert kernels.build_path().name.startswith(f"swarm_kernels_{kernels.build_key()}")
    rel = {str(p.relative_to(ROOT / "swarm")) for p in kernels.source_files()[:-1]}
    for name in ("agent.py", "control.py", "weights.py", "kernels.py", "geometry/tracing.py",
                 "geometry/constraints.py", "geometry/cell.py", "estimation/neuron.py"):
        assert name in rel


def _python(code, env):
    return subprocess.run([sys.executable, "-c", code], env=dict(os.environ, **env),
                          capture_output=True, text=True, timeout=600, cwd=str(ROOT))


STEP = """
import logging, sys
logging.basicConfig(level="INFO")
from swarm import kernels
print("prepared", kernels.prepare_aot(build={build}))
from swarm.agent import Agent, AgentParams, Neighbour
from swarm.geometry import Workspace
a = Agent(1, AgentParams(), Workspace.rectangle(0, 0, 10, 10))
r = a.step(a.initial_state(), (2.0, 2.0, 0.0), (0.0, 0.0), 0.1,
           [Neighbour(2, (8.0, 8.0), 0.1, 0.0, 0.0, 0.0)], 0.0)
print("mode", kernels.mode(), "numba", "numba" in sys.modules, "v", repr(r.v))
"""


def _fallback_env(tmp_path):
    """An empty kernel cache for the ahead-of-time build, but numba's usual (warm) cache for the
    JIT fallback: what is tested is that the fallback happens and steps alike, not numba's cold
    compile of every kernel (a minute each time on 2 cores)."""
    from swarm.kernel_cache import numba_cache_dir

    return {"SWARM_KERNEL_CACHE": str(tmp_path), "SWARM_KERNELS": "",
            "NUMBA_CACHE_DIR": os.environ.get("NUMBA_CACHE_DIR", str(numba_cache_dir()))}


def test_a_broken_build_falls_back_to_the_jit(tmp_path):
    env = _fallback_env(tmp_path)
    key = _python("from swarm import kernels; print(kernels.build_path())", env).stdout.strip()
    Path(key).write_bytes(b"not an extension module")
    p = _python(STEP.format(build=True), env)
    assert p.returncode == 0, p.stderr
    assert "prepared False" in p.stdout and "mode jit numba True" in p.stdout
    assert "cannot load the ahead-of-time kernels" in p.stderr


def test_a_failed_build_leaves_the_kernels_to_the_jit(tmp_path):
    """No build on disk and a build that fails (here: a Python that cannot run it): the first
    kernel call waits for it, logs why, and numba compiles the kernels; same step result."""
    env = _fallback_env(tmp_path)
    code = STEP.format(build=True).replace(
        "from swarm import kernels\n",
        "from swarm import kernels\nimport subprocess\n"
        "kernels.start_build = lambda: subprocess.Popen([sys.executable, '-c', "
        "'import sys; print(\"no compiler\"); sys.exit(3)'])\n")
    p = _python(code, env)
    assert p.returncode == 0, p.stderr
    assert "prepared True" in p.stdout and "mode fallback numba True" in p.stdout
    assert "ahead-of-time kernel build failed (exit 3" in p.stderr
    ref = _python(STEP.format(build=False), {"SWARM_KERNELS": "jit"})
    assert ref.stdout.split(" v ")[1] == p.stdout.split(" v ")[1]


def test_agent_process_runs_without_numba(aot_build, tmp_path):
    """A real ``swarm agent`` process: the build is loaded, numba and llvmlite are not mapped,
    and its RSS is reported (the target, 80 MB, is checked by bench/fleet.py)."""
    from simworld.fleet.launcher import agent_config_text
    from swarm.mission.scenario import resolve_scenario
    from swarm.transport import endpoints, free_ports

    start = tmp_path / "start"
    cfg = tmp_path / "agent.toml"
    cfg.write_text(agent_config_text("aotrss", 1, str(resolve_scenario("paper-15").resolve()),
                                     "hnn", str(start), 1.0, endpoints(free_ports(1)), [],
                                     1000, 1.0, 0.5, 0.0))
    log = tmp_path / "agent.log"
    with open(log, "w") as f:
        proc = subprocess.Popen([sys.executable, "-m", "swarm.cli", "agent", "--config",
                                 str(cfg)], stdout=f, stderr=subprocess.STDOUT, cwd=str(ROOT))
    try:
        start.write_text(str(time.time() + 0.2))
        deadline = time.monotonic() + 120
        while "up: " not in log.read_text():
            assert proc.poll() is None and time.monotonic() < deadline, log.read_text()
            time.sleep(0.1)
        time.sleep(1.0)
        maps = Path(f"/proc/{proc.pid}/maps").read_text()
        rss = int(Path(f"/proc/{proc.pid}/statm").read_text().split()[1]) \
            * os.sysconf("SC_PAGE_SIZE") / 2**20
    finally:
        proc.terminate()
        proc.wait(30)
    assert proc.returncode == 0, log.read_text()
    text = log.read_text()
    assert "ahead-of-time build" in text, text
    assert "llvmlite" not in maps and "/numba/" not in maps
    print(f"agent RSS {rss:.0f} MB")
    assert rss < 120, rss
