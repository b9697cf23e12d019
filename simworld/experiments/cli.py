"""``simworld experiments SUITE``: run a suite, write results.json and report.md."""

from __future__ import annotations

import json
import sys
import time
from dataclasses import replace
from pathlib import Path

from simworld.experiments.suite import SuiteError, load_suite


def command_line(args) -> str:
    """The command as a user would type it (for the report)."""
    parts = ["simworld experiments", str(args.suite)]
    if args.out is not None:
        parts += ["--out", str(args.out)]
    if args.seeds is not None:
        parts += ["--seeds", str(args.seeds)]
    if getattr(args, "gossip", None):
        parts += ["--gossip", args.gossip]
    if args.jobs != 1:
        parts += ["--jobs", str(args.jobs)]
    if getattr(args, "cluster", None):
        parts += ["--cluster", args.cluster]
    if args.docs is not None:
        parts += ["--docs", str(args.docs)]
    if getattr(args, "resume", False):
        parts.append("--resume")
    for g in getattr(args, "rerun", None) or ():
        parts += ["--rerun", repr(g) if any(c in g for c in "*?[") else g]
    if getattr(args, "report_only", False):
        parts.append("--report-only")
    if getattr(args, "no_figures", False):
        parts.append("--no-figures")
    return " ".join(parts)


def experiments(args) -> int:
    """The subcommand: exit 0 when every run passed, 1 when one failed, 2 on bad input."""
    from simworld.experiments.executor import ClusterError, write_json_atomic
    from simworld.experiments.report import write_report
    from simworld.experiments.runner import refinish, resume, run_suite, write_results
    from simworld.experiments.table import write_table
    from simworld.run import DEFAULT_OUT, RunError

    try:
        suite = load_suite(args.suite)
    except SuiteError as exc:
        raise RunError(str(exc)) from None
    if getattr(args, "gossip", None):  # the command line's over the suite file's
        suite = replace(suite, gossip=args.gossip)
    if getattr(args, "no_figures", False):
        suite = replace(suite, figures=False)
    if args.seeds is not None and args.seeds < 1:
        raise RunError(f"--seeds must be >= 1, got {args.seeds}")
    if args.jobs < 1:
        raise RunError(f"--jobs must be >= 1, got {args.jobs}")
    out = Path(args.out or DEFAULT_OUT / f"experiments-{suite.name}").resolve()
    results = out / "results.json"
    cluster = getattr(args, "cluster", None)
    # A campaign whose driver died before results.json: --resume takes its runs' result files.
    from_runs = args.resume and not args.rerun and not results.is_file() \
        and (out / "runs").is_dir()
    try:
        if (args.report_only or args.resume or args.rerun) and not from_runs:
            flag = "--report-only" if args.report_only else "--resume"
            if not results.is_file():
                raise RunError(f"{flag}: no {results}")
            doc = json.loads(results.read_text())
            if not args.report_only:
                t0 = time.monotonic()
                done = resume(doc, suite, out, args.seeds, args.jobs, tuple(args.rerun),
                              cluster=cluster)
                doc["wall_s"] = doc.get("wall_s", 0.0) + round(time.monotonic() - t0, 1)
                if done:
                    doc["command"] += f"; then {command_line(args)}"
            try:
                refinish(doc, suite)
            except (ValueError, KeyError, OSError) as exc:
                raise RunError(f"--report-only: {exc}") from None
            write_json_atomic(results, doc)
            write_table(doc["rows"], out)
        else:
            t0 = time.monotonic()
            rows = run_suite(suite, out, args.seeds, args.jobs, cluster=cluster,
                             reuse=from_runs)
            write_results(rows, suite, out, command_line(args), time.monotonic() - t0)
            doc = json.loads(results.read_text())
    except ClusterError as exc:
        raise RunError(str(exc)) from None
    report = write_report(doc, out, docs=args.docs)
    n_ok = sum(r["passed"] for r in doc["rows"])
    print(f"{suite.name}: {n_ok}/{len(doc['rows'])} runs passed in {doc['wall_s']:.0f} s; "
          f"{results}, {report}" + (f", {args.docs}" if args.docs else ""))
    for r in doc["rows"]:
        if not r["passed"]:
            bad = [c for c in r["checks"] if not c["ok"]]
            print(f"FAILED {r['run_id']}: " + "; ".join(f"{c['check']} (got {c['value']})"
                                                      for c in bad), file=sys.stderr)
    return 0 if doc["passed"] else 1
