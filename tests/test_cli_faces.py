"""What every console script shows a newcomer: ``--version``, a help text with examples and the
bundled scenarios, and a name that no system command has (``swarm-bridge``, not iproute2's
``bridge``)."""

from __future__ import annotations

import importlib
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from swarm.mission.scenario import bundled_scenarios

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]


def _main(target: str):
    module, func = target.split(":")
    return getattr(importlib.import_module(module), func)


@pytest.mark.parametrize("name", sorted(SCRIPTS))
def test_every_console_script_has_version_and_examples(name, capsys):
    main = _main(SCRIPTS[name])
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"{name} (swarm-gpvd) ") and "Python 3." in out
    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    assert f"usage: {name}" in text and "examples:" in text
    assert f"\n  {name} " in text  # an example of this very command


@pytest.mark.parametrize("name", ["swarm", "simworld"])
def test_scenario_commands_name_the_bundled_scenarios(name, capsys):
    with pytest.raises(SystemExit):
        _main(SCRIPTS[name])(["--help"])
    text = capsys.readouterr().out
    assert all(s in text for s in bundled_scenarios()) and "paper-15" in text


def test_no_console_script_is_named_like_a_system_command():
    assert "bridge" not in SCRIPTS  # /usr/sbin/bridge (iproute2) shadows or is shadowed by it
    assert SCRIPTS["swarm-bridge"] == "bridge.cli:main"


def test_python_dash_m_bridge_still_works():
    r = subprocess.run([sys.executable, "-m", "bridge", "--version"], cwd=str(ROOT),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.startswith("swarm-bridge (swarm-gpvd) "), r.stderr
