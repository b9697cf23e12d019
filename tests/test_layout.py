"""The layout's rules: the robot side (swarm, bridge, deploy) runs without the simulator, and
nothing of ours is written into an installed package at run time."""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: The ``swarm`` commands that launch a simulation (``swarm demo``) or watch one (``swarm view``)
#: may import simworld, lazily; no other module of the robot side may.
SIMULATOR_ENTRY_POINTS = {"swarm/cli.py"}


def _simworld_imports(path: Path) -> list[int]:
    lines = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            names = [node.module or ""]
        else:
            continue
        if any(n == "simworld" or n.startswith("simworld.") for n in names):
            lines.append(node.lineno)
    return lines


def test_the_robot_side_imports_nothing_from_the_simulator():
    found = {}
    for package in ("swarm", "bridge", "deploy"):
        for path in sorted((ROOT / package).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            if rel not in SIMULATOR_ENTRY_POINTS and (lines := _simworld_imports(path)):
                found[rel] = lines
    assert found == {}


_NO_SIMWORLD = textwrap.dedent("""
    import importlib.abc, sys

    class NoSimulator(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name == "simworld" or name.startswith("simworld."):
                raise ImportError("the simulator is not installed on this robot")
            return None

    sys.meta_path.insert(0, NoSimulator())
""")


def test_an_agent_bridge_and_deploy_work_with_the_simulator_unimportable(tmp_path):
    """In a fresh interpreter where ``import simworld`` fails: build a robot's agent from a
    scenario and step it, read a bridge config, render a deploy bundle."""
    script = _NO_SIMWORLD + textwrap.dedent(f"""
        from swarm.config import parse_agent_config
        from swarm.runtime import build_agent, warm_up
        import bridge.cli, bridge.core, bridge.kobuki.backend, bridge.fleet, deploy.cli
        from deploy.inventory import load_inventory
        from deploy.render import render

        cfg = parse_agent_config({{"robot": 3, "fleet": "lab", "scenario": "paper-15"}})
        agent, scenario = build_agent(cfg)
        warm_up(agent)
        inv = load_inventory({str(ROOT / "deploy/examples/inventory.toml")!r})
        render(inv, {str(tmp_path / "bundles")!r}, {str(tmp_path / "certs")!r})
        assert "simworld" not in sys.modules
        print("robot side ok", len(scenario.robots))
    """)
    env = dict(os.environ, SWARM_KERNELS="jit")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=300, cwd=tmp_path, env=env)
    assert out.returncode == 0, out.stderr[-4000:]
    assert "robot side ok 15" in out.stdout


def _site_packages_of(venv: Path) -> Path:
    out = subprocess.run([str(venv / "bin" / "python"), "-c",
                          "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                         capture_output=True, text=True, check=True)
    return Path(out.stdout.strip())


def test_a_regular_install_then_an_editable_one_imports_the_project(tmp_path):
    """Install (regular), run the JIT kernels, reinstall editable, import from elsewhere: no
    file of ours is written into site-packages, and the editable project is what imports."""
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)],
                   check=True)
    py = str(venv / "bin" / "python")
    pip = [py, "-m", "pip", "install", "-q", "--no-deps"]
    env = dict(os.environ, SWARM_KERNEL_CACHE=str(tmp_path / "cache"), SWARM_KERNELS="jit")
    env.pop("NUMBA_CACHE_DIR", None)
    env.pop("PYTHONPATH", None)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    # The regular install builds from a copy of the tracked files: a build in the clone would
    # leave build/ behind in it.
    source = tmp_path / "source"
    tracked = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True,
                             check=True).stdout.decode().split("\0")
    for rel in filter(None, tracked):
        if (ROOT / rel).is_file():
            (source / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, source / rel)
    subprocess.run(pip + [str(source)], check=True, env=env, cwd=elsewhere, timeout=600)
    site = _site_packages_of(venv)
    # One small kernel of ours under the JIT (numba's cache files are what must not land in
    # site-packages; a cell would compile the tracer's kernels, a minute cold on 2 cores).
    run = [py, "-c", "from swarm.control import _offset_point_core;"
           "print(_offset_point_core(1.0, 2.0, 0.0, 0.1))"]
    first = subprocess.run(run, capture_output=True, text=True, env=env, cwd=elsewhere,
                           timeout=600)
    assert first.returncode == 0, first.stderr[-4000:]
    assert first.stdout.strip() == "(1.1, 2.0)"
    assert str(site) in subprocess.run(
        [py, "-c", "import swarm; print(swarm.__file__)"], capture_output=True, text=True,
        env=env, cwd=elsewhere).stdout
    written = [p for p in (site / "swarm").rglob("*") if p.suffix in (".nbi", ".nbc")]
    assert written == []
    assert list((tmp_path / "cache" / "numba").rglob("*.nbi"))
    subprocess.run(pip + ["-e", str(ROOT)], check=True, env=env, cwd=elsewhere, timeout=600)
    again = subprocess.run(
        [py, "-c", "import swarm.estimation.model, swarm; print(swarm.__file__)"],
        capture_output=True, text=True, env=env, cwd=elsewhere, timeout=300)
    assert again.returncode == 0, again.stderr[-4000:]
    assert again.stdout.strip() == str(ROOT / "swarm" / "__init__.py")
