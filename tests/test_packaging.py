"""The distribution's metadata: the LICENSE file pyproject names, and dependencies pinned to the
versions the project is tested with (the installed ones must lie inside the pins)."""

from __future__ import annotations

import importlib.metadata
import tomllib
from pathlib import Path

from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parents[1]


def _project() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def test_license_file_is_mit_as_pyproject_says():
    assert _project()["license"] == {"text": "MIT"}
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License")
    assert "Copyright (c) 2026 The swarm developers" in text
    assert 'THE SOFTWARE IS PROVIDED "AS IS"' in text


def _requirement(name: str) -> Requirement:
    reqs = [Requirement(r) for r in _project()["dependencies"]]
    return next(r for r in reqs if r.name == name)


def test_numba_pinned_from_above_and_installed_within():
    req = _requirement("numba")
    assert any(s.operator == "<" for s in req.specifier), "numba needs an upper bound"
    assert req.specifier.contains(importlib.metadata.version("numba"))


def test_toml_writer_is_tomli_w():
    req = _requirement("tomli-w")
    assert req.specifier.contains(importlib.metadata.version("tomli-w"))
    assert not (ROOT / "swarm" / "tomlw.py").exists()
