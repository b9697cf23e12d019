"""One table per campaign: ``results.csv``, a row per run with its parameters as columns.

The rows of ``results.json`` (suite runs) or the executor's results (lockstep runs) are made
flat: the scalar top-level fields (run_id, case, fault, seed_index, seed, passed, error,
wall_s, ...), then the run's parameters (severity, at_s, window_s, robot, or scenario, seed,
estimator; a list or table as JSON text), then its metrics (``metrics``, else ``raw``: scalars
as they are, a table of scalars as ``name.key`` columns, lists left to results.json), then
``failed_checks``. Columns come in the order they first appear, so the same runs give the same
table. Empty cells are None; booleans are ``true``/``false`` (pandas and polars read them as
booleans). The file is written atomically (stdlib ``csv``; no dependency).
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any

from simworld.experiments.executor import clean_json, write_text_atomic

#: The table's file name in the campaign folder.
TABLE_FILE = "results.csv"
#: Top-level fields of a row that are not columns (a path, text for people, nested data).
_SKIP = {"dir", "traceback", "task_id", "parameters", "raw", "metrics", "checks", "previous"}

Scalar = str | int | float | bool | None


def _scalar(v: Any) -> bool:
    return v is None or isinstance(v, (str, int, float, bool))


def flat_row(row: dict) -> dict[str, Scalar]:
    """One row of the table from one run's result (see the module docstring)."""
    row = clean_json(row)
    flat: dict[str, Scalar] = {}
    for k, v in row.items():
        if k not in _SKIP and _scalar(v):
            flat[k] = v
    for k, v in (row.get("parameters") or {}).items():
        flat.setdefault(k, v if _scalar(v) else json.dumps(v, sort_keys=True))
    metrics = row.get("metrics") if "metrics" in row else row.get("raw")
    for k, v in (metrics or {}).items():
        if _scalar(v):
            flat.setdefault(k, v)
        elif isinstance(v, dict) and all(_scalar(x) for x in v.values()):
            for kk, x in v.items():
                flat.setdefault(f"{k}.{kk}", x)
    if "checks" in row:
        flat["failed_checks"] = "; ".join(c["check"] for c in row["checks"] if not c["ok"])
    return flat


def columns_of(flat: list[dict[str, Scalar]]) -> list[str]:
    """Every column, in the order of first appearance (``run_id`` first)."""
    cols: dict[str, None] = {"run_id": None}
    for r in flat:
        cols.update(dict.fromkeys(r))
    return list(cols)


def _cell(v: Scalar) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def table_text(rows: list[dict]) -> str:
    """The CSV text of the table of ``rows``."""
    flat = [flat_row(r) for r in rows]
    cols = columns_of(flat)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in flat:
        w.writerow([_cell(r.get(c)) for c in cols])
    return buf.getvalue()


def write_table(rows: list[dict], out: Path) -> Path:
    """Write ``OUT/results.csv`` (atomically) and return its path."""
    path = Path(out) / TABLE_FILE
    write_text_atomic(path, table_text(rows))
    return path


def _parse(s: str) -> Scalar:
    if s == "":
        return None
    if s in ("true", "false"):
        return s == "true"
    try:
        return int(s)
    except ValueError:
        pass
    try:
        x = float(s)
    except ValueError:
        return s
    return x if math.isfinite(x) or s.lower() in ("inf", "-inf", "nan") else s


def read_table(path: Path) -> list[dict[str, Scalar]]:
    """The rows of a results.csv, each a mapping column -> value (ints, floats, booleans,
    None for empty cells, text otherwise)."""
    with open(path, newline="") as f:
        return [{k: _parse(v) for k, v in r.items()} for r in csv.DictReader(f)]
