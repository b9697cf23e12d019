"""The example of docs/api.md runs as written (from a temporary folder)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_the_documented_example_runs(tmp_path, monkeypatch, capsys):
    pytest.importorskip("pettingzoo")
    text = (ROOT / "docs" / "api.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert len(blocks) == 1
    monkeypatch.chdir(tmp_path)
    exec(compile(blocks[0], str(ROOT / "docs" / "api.md"), "exec"), {"__name__": "__main__"})
    out = capsys.readouterr().out
    assert "paper-15" in out and "return: paper's law" in out
    assert (tmp_path / "out" / "api-example" / "overview.png").stat().st_size > 10_000
    assert (tmp_path / "out" / "api-example" / "summary.json").is_file()
