"""Markdown tables from run summaries (pure: dicts in, strings out)."""

from __future__ import annotations

from typing import Any

from simworld.outputs.report.paper import paper_table


def _f(x: float | None, fmt: str = ".4f") -> str:
    return "-" if x is None else format(x, fmt)


def _pair(v: list[float | None]) -> str:
    return ", ".join(_f(x, ".3f") for x in v)


def region_ratio_table(summary: dict[str, Any]) -> str:
    """Per-agent final region ratios beside the paper's (where it has them), as Markdown rows."""
    table = paper_table(summary["scenario"])
    extra = list(table.columns) if table else []
    head = ["agent", "true K", "K_hat", "w (m^2)", "region ratio", *extra]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for a in summary["agents"]:
        paper = table.values.get(a["id"]) if table else None
        cells = [str(a["id"]), _pair(a["true_gain"]), _pair(a["k_hat"]), _f(a["weight"]),
                 _f(a["region_ratio"])]
        cells += [_f(v) for v in paper] if paper else ["-"] * len(extra)
        lines.append("| " + " | ".join(cells) + " |")
    neutral = ["neutral region", "", "", "", _f(summary["neutral_region_ratio"])]
    if table:
        neutral += [_f(max(0.0, 1.0 - sum(v[c] for v in table.values.values())))
                    for c in range(len(extra))]
    lines.append("| " + " | ".join(neutral) + " |")
    return "\n".join(lines)


def robot1_line(summary: dict[str, Any]) -> str:
    """One sentence: agent 1's region ratio over the mean of the others, and the paper's."""
    r = summary["robot1_ratio_over_others"]
    paper = "" if r["paper"] is None else f" (paper: {r['paper']:.2f})"
    return (f"Region ratio of agent {r['agent_id']} over the mean of the others: "
            f"{_f(r['value'], '.2f')}{paper}.")


def region_ratio_document(summary: dict[str, Any]) -> str:
    """The ``region_ratios.md`` file: heading, table, the agent-1 comparison."""
    table = paper_table(summary["scenario"])
    source = f" Paper values: {table.label}." if table else " The paper has no values for it."
    return (f"# Region ratios: {summary['scenario']} ({summary['estimator']}, "
            f"t = {summary['sim_time_s']:g} s, seed {summary['seed']})\n\n"
            f"Final cell area over the workspace area.{source}\n\n"
            f"{region_ratio_table(summary)}\n\n{robot1_line(summary)}\n")


def settling_table(summaries: dict[str, dict[str, Any]]) -> str:
    """Settling times (s) side by side, one column per labelled summary (e.g. hnn, base)."""
    labels = list(summaries)
    lines = ["| settling time (s) | " + " | ".join(labels) + " |",
             "|---|" + "---|" * len(labels)]
    for key in ("position", "estimate", "weights"):
        vals = [summaries[k]["settling_time_s"][key] for k in labels]
        lines.append(f"| {key} | " + " | ".join(
            "not settled" if v is None else f"{v:.2f}" for v in vals) + " |")
    for key, fmt in (("final_cost", ".4g"), ("neutral_region_ratio", ".4f")):
        lines.append(f"| {key.replace('_', ' ')} | "
                     + " | ".join(_f(summaries[k][key], fmt) for k in labels) + " |")
    lines.append("| agent 1 / mean of others | " + " | ".join(
        _f(summaries[k]["robot1_ratio_over_others"]["value"], ".3f") for k in labels) + " |")
    return "\n".join(lines)
