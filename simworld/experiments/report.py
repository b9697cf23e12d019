"""``report.md`` of a suite, with its figures, from ``results.json`` and the runs' time series.

Figures (``OUT/figures/``): cost over time per case with the fault window shaded, final cost
against loss and latency, region ratios before and after, detection and recovery times,
message statistics. With ``docs=FILE`` the report also goes to FILE and the figures to the
folder ``FILE`` without ``.md`` (e.g. docs/experiments/), linked relatively.
"""

from __future__ import annotations

import shutil
from collections import defaultdict
from pathlib import Path

import numpy as np

from simworld.experiments.criteria import (
    COMMON,
    COST_TOL,
    HOSTILE_COST_TOL,
    IMPERSONATION_REASONS,
    JITTER_TARGET_S,
    LATENCY_TARGET_S,
    LOSS_TARGET,
    SERIAL_LIMIT_MS,
    TEXT,
    attacks_counted,
)
from simworld.experiments.runner import FINAL_WINDOW_S, PHASE_COST_WINDOW_S, coverage_series
from simworld.experiments.table import TABLE_FILE, flat_row, read_table

_ORDER = ("none", "loss", "latency", "jitter", "partition", "kill", "freeze", "restart",
          "duplicate_id", "spoof", "nan_state", "flood", "hostile", "serial_loss")


def _f(v, fmt="{:.3g}", none="-") -> str:
    if v is None:
        return none
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return fmt.format(v)


def _sev(r: dict) -> float | None:
    """A row's severity: from results.json's ``parameters``, or a results.csv column."""
    return r["parameters"].get("severity") if "parameters" in r else r.get("severity")


def _severity(r: dict) -> float:
    """The severity of a row of a kind that always has one (loss, latency, jitter)."""
    return float(r["parameters"]["severity"])


def _label(r: dict) -> str:
    s = _sev(r)
    k = r["fault"]
    if s is None:
        return k
    if k == "loss":
        return f"{k} {s:.0%}"
    if k in ("latency", "jitter"):
        return f"{k} {s * 1e3:.0f} ms"
    if k in ("spoof", "nan_state", "flood"):
        return f"{k} {s:g}/s"
    if k == "hostile":
        ident = (r["parameters"] if "parameters" in r else r).get("identity") or "stranger"
        return f"{k} {ident} {s:g}/s"
    return f"{k} {s:g} s"


def _ts(r: dict):
    p = Path(r["dir"]) / "timeseries.npz"
    if not p.is_file():
        return None
    t, _, h0 = coverage_series(np.load(p))
    return t, h0


def _window(r: dict, end_s: float) -> tuple[float, float] | None:
    p = r["parameters"]
    if p.get("at_s") is None or r["fault"] in ("none", "serial_loss"):
        return None
    phases = r.get("metrics", {}).get("hostile_phases")
    if phases:  # the attacks as they ran (the injector starts a moment after at_s)
        return phases[0]["at_s"], phases[-1]["settled_s"]
    w = p.get("window_s")
    return p["at_s"], (end_s if w is None or r["fault"] == "kill" else p["at_s"] + w)


def _fig_cost(rows: list[dict], path: Path) -> bool:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        if r["fault"] not in ("none", "serial_loss") and r["seed_index"] == 0 and "metrics" in r:
            cases[r["case"]].append(r)
    by_id = {r["run_id"]: r for r in rows}
    default = next((r for r in rows if r["fault"] == "none" and r["seed_index"] == 0), None)

    def base_of(rs: list[dict]) -> dict | None:
        b = by_id.get(rs[0].get("baseline_run", ""), default)
        return b if b is not None and _ts(b) is not None else None

    cases = {k: rs for k, rs in cases.items() if base_of(rs) is not None}
    if not cases:
        return False
    n = len(cases)
    cols = min(3, n)
    nrows = (n + cols - 1) // cols
    fig, axes = plt.subplots(nrows, cols, figsize=(4.6 * cols, 3.0 * nrows), squeeze=False)
    for ax, (name, rs) in zip(axes.flat, cases.items()):
        base = base_of(rs)
        assert base is not None  # cases without one were left out above
        tb, cb = _ts(base)
        ax.plot(tb, cb, color="0.4", lw=1.5, label="fault-free")
        cmap = plt.get_cmap("viridis")
        shaded = False
        for k, r in enumerate(rs):
            ts = _ts(r)
            if ts is None:
                continue
            ax.plot(*ts, lw=1.1, color=cmap(0.15 + 0.7 * k / max(1, len(rs) - 1)),
                    label=_label(r))
            w = _window(r, float(ts[0][-1]))
            if w is not None and not shaded or (w is not None and k == len(rs) - 1):
                ax.axvspan(*w, color="tab:red", alpha=0.08 if shaded else 0.12, lw=0)
                shaded = True
        ax.set_title(name, fontsize=10)
        ax.set_xlabel("t (s)")
        ax.set_ylabel("coverage cost H0")
        ax.set_yscale("log")
        ax.set_ylim(*_cost_limits(ax, cb))
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.suptitle("Coverage cost over time (seed 0); fault window shaded", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def _cost_limits(ax, base: np.ndarray) -> tuple[float, float]:
    """y limits of a cost panel: its lines' positive values, but within 1/10 to 100 x the
    fault-free run's range, so that a corrupted record (H0 of 1e301, or <= 0) leaves the rest
    readable (it is drawn off the panel)."""
    vals = np.concatenate([np.asarray(line.get_ydata(), dtype=float) for line in ax.get_lines()])
    vals = vals[np.isfinite(vals) & (vals > 0)]
    b = base[np.isfinite(base) & (base > 0)]
    if len(b) == 0 or len(vals) == 0:
        return 1.0, 10.0
    lo, hi = max(vals.min(), b.min() / 10), min(vals.max(), b.max() * 100)
    return lo / 1.25, hi * 1.25


def _fig_curves(rows: list[dict], path: Path) -> bool:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = [(k, t) for k, t in (("loss", LOSS_TARGET), ("latency", LATENCY_TARGET_S),
                                 ("jitter", JITTER_TARGET_S))
             if any(r["fault"] == k for r in rows)]
    if not kinds:
        return False
    fig, axes = plt.subplots(1, len(kinds), figsize=(4.6 * len(kinds), 3.2), squeeze=False)
    for ax, (k, target) in zip(axes.flat, kinds):
        rs = [r for r in rows if r["fault"] == k and r.get("metrics", {}).get("cost_ratio")]
        scale = 100 if k == "loss" else 1e3
        xs = np.array([_severity(r) * scale for r in rs])
        ys = np.array([r["metrics"]["cost_ratio"] for r in rs])
        ax.scatter(xs, ys, s=18, color="tab:blue", label="runs (every seed)")
        ux = np.unique(xs)
        ax.plot(ux, [ys[xs == u].mean() for u in ux], color="tab:blue", lw=1)
        ax.axhline(1 + COST_TOL, color="tab:red", ls="--", lw=1, label=f"+{COST_TOL:.0%}")
        ax.axvspan(0, target * scale, color="tab:green", alpha=0.08, lw=0, label="target range")
        if len(ys) and ys.max() > 2.0:
            ax.set_yscale("log")
        ax.set_xlabel("loss (%)" if k == "loss" else f"{k} (ms)")
        ax.set_ylabel("final cost / fault-free")
        ax.legend(fontsize=7)
    fig.suptitle("Final cost relative to the fault-free run of the same seed", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def _pick(rows: list[dict]) -> list[dict]:
    """Seed 0, the largest severity of each fleet case."""
    best: dict[str, dict] = {}
    for r in rows:
        m = r.get("metrics", {})
        if r["seed_index"] != 0 or r["fault"] in ("none", "serial_loss") or \
                "region_ratio_before" not in m or r.get("scenario"):  # (own scenario: not drawn)
            continue
        if r["case"] not in best or (_sev(r) or 0) > (_sev(best[r["case"]]) or 0):
            best[r["case"]] = r
    return list(best.values())


def _fig_regions(rows: list[dict], path: Path) -> bool:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rs = _pick(rows)
    if not rs:
        return False
    n = len(rs[0]["metrics"]["region_ratio_final"])
    fig, ax = plt.subplots(figsize=(max(6, 0.9 * len(rs) * n / 2), 3.4))
    width = 0.8 / n
    for j in range(n):
        x = np.arange(len(rs)) + (j - (n - 1) / 2) * width
        before = [r["metrics"]["region_ratio_before"][j] for r in rs]
        after = [r["metrics"]["region_ratio_final"][j] or 0.0 for r in rs]  # None: gone
        ax.bar(x, before, width * 0.9, color=f"C{j}", alpha=0.35)
        ax.bar(x, after, width * 0.45, color=f"C{j}", label=f"robot {j + 1}")
    ax.set_xticks(np.arange(len(rs)), [_label(r) for r in rs], rotation=30, ha="right",
                  fontsize=8)
    ax.set_ylabel("region ratio (cell area / S)")
    ax.set_title("Region ratios just before the fault (wide, pale) and at the end (narrow; none: "
                 "the robot is gone)",
                 fontsize=10)
    ax.legend(fontsize=7, ncol=n)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def _fig_times(rows: list[dict], path: Path) -> bool:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = ("detect_s", "absorbed_s", "rejoin_s", "reconverge_s")
    rs = [r for r in rows if r["seed_index"] == 0 and r["fault"] not in ("none", "serial_loss")
          and any(r.get("metrics", {}).get(k) for k in keys)]
    if not rs:
        return False
    fig, ax = plt.subplots(figsize=(min(13, max(6, 0.9 * len(rs))), 3.6))
    width = 0.8 / len(keys)
    for j, k in enumerate(keys):
        x = np.arange(len(rs)) + (j - (len(keys) - 1) / 2) * width
        v = [r["metrics"].get(k) for r in rs]
        ax.bar(x, [0 if y is None else y for y in v], width, color=f"C{j}", label=k)
    ax.set_xticks(np.arange(len(rs)), [_label(r) for r in rs], rotation=35, ha="right",
                  fontsize=8)
    ax.set_ylabel("s")
    ax.set_title("Detection and recovery times (seed 0; runs with one > 0; no bar: 0, not "
                 "applicable or never)", fontsize=9)
    ax.legend(fontsize=7, ncol=len(keys))
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def _fig_messages(rows: list[dict], path: Path) -> bool:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rs = [r for r in rows if r["seed_index"] == 0 and r["fault"] != "serial_loss"
          and "messages_rejected" in r.get("metrics", {})]
    if not rs:
        return False
    fig, ax = plt.subplots(figsize=(min(14, max(6, 0.6 * len(rs))), 3.8))
    x = np.arange(len(rs))
    for j, (k, lab) in enumerate((("messages_rejected", "rejected by validation"),
                                  ("messages_dropped", "dropped by the emulated network"),
                                  ("duplicate_id_seen", "duplicate id seen"))):
        ax.bar(x + (j - 1) * 0.27, [max(r["metrics"].get(k, 0), 0.5) for r in rs], 0.27,
               color=f"C{j}", label=lab)
    ax.set_yscale("log")
    ax.set_xticks(x, [_label(r) for r in rs], rotation=35, ha="right", fontsize=8)
    ax.set_ylabel("messages (log; 0 drawn at 0.5)")
    ax.set_title("Message statistics (seed 0)", fontsize=10)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def _targets(rows: list[dict], scenario: str = "") -> list[tuple[str, str, str]]:
    """(target, measured, verdict) rows."""
    out = []
    ok_rows = [r for r in rows if "metrics" in r]
    crashes: defaultdict[str, int] = defaultdict(int)
    for r in ok_rows:
        crashes[r["fault"]] += int(r["metrics"].get("crashes", 0) or 0)
    errors = [r["run_id"] for r in rows if r.get("error")]
    bad = {k: v for k, v in crashes.items() if v}
    out.append(("every fault kind survived with 0 crashes",
                f"{sum(crashes.values())} crashes over {len(ok_rows)} runs"
                + (f" ({', '.join(f'{k}: {v}' for k, v in bad.items())})" if bad else "")
                + (f"; runs that did not complete: {', '.join(errors)}" if errors else ""),
                "met" if not bad and not errors else "**not met**"))
    for kind, target, unit in (("loss", LOSS_TARGET, "loss"), ("latency", LATENCY_TARGET_S,
                                                               "latency")):
        rs = [r for r in ok_rows if r["fault"] == kind and r["metrics"].get("cost_ratio")
              is not None and _severity(r) <= target + 1e-9]
        if not rs:
            continue
        worst = max(rs, key=lambda r: r["metrics"]["cost_ratio"])
        w = worst["metrics"]["cost_ratio"]
        lim = (f"{target:.0%}" if kind == "loss" else f"{target * 1e3:.0f} ms")
        verdict = "met" if w <= 1 + COST_TOL else \
            f"**not met**, by {(w - 1 - COST_TOL) * 100:.1f} percentage points"
        out.append((f"final cost within {COST_TOL:.0%} of fault-free, {unit} up to {lim}",
                    f"worst {(w - 1) * 100:+.1f}% ({worst['run_id']}); "
                    f"{len(rs)} runs", verdict))
        beyond = defaultdict(list)
        for r in ok_rows:
            if r["fault"] == kind and r["metrics"].get("cost_ratio") is not None \
                    and _severity(r) > target + 1e-9:
                beyond[_severity(r)].append(r["metrics"]["cost_ratio"])
        if beyond:
            out.append((f"{unit} beyond {lim} (the curve; not judged)",
                        "; ".join(f"{_label({'fault': kind, 'parameters': {'severity': k}})}: "
                                  + ", ".join(f"{(v - 1) * 100:+.1f}%" for v in vs)
                                  for k, vs in sorted(beyond.items())), "reported"))
    ser = [r for r in ok_rows if r["fault"] == "serial_loss"]
    if ser:
        vals = [r["metrics"].get("watchdog_stop_ms") for r in ser]
        worst_ms = None if any(v is None for v in vals) else max(vals)
        verdict = "met" if worst_ms is not None and worst_ms <= SERIAL_LIMIT_MS else (
            "**not met**" + ("" if worst_ms is None else f", by {worst_ms - SERIAL_LIMIT_MS:.0f} ms"))
        out.append((f"robot stopped <= {SERIAL_LIMIT_MS:.0f} ms after its watchdog fires "
                    "(Kobuki emulator, swarm-bridge kobuki)",
                    f"worst {_f(worst_ms, '{:.1f}')} ms over {len(ser)} runs", verdict))
    fleet = [r for r in ok_rows if r["fault"] != "serial_loss"]
    if fleet:
        moved = sum(int(r["metrics"].get("moved_after_watchdog", 0)) for r in fleet)
        wd = sum(int(r["metrics"].get("watchdog_events", 0)) for r in fleet)
        out.append(("simulated drives: no motion after the watchdog stopped a robot",
                    f"`moved_after_watchdog` {moved} over {wd} watchdog stops in {len(fleet)} "
                    "fleet runs", "met" if moved == 0 else "**not met**"))
    out += _hostile_targets(rows, scenario)
    fl = [r for r in ok_rows if r["fault"] == "flood"]
    if fl:
        rates = [r["metrics"].get("injector_rate_per_s") or 0.0 for r in fl]
        best = max(rates)
        out.append(("malformed-message flood of at least 10,000 messages/s from a separate "
                    "process", f"achieved {min(rates):.0f} to {best:.0f} messages/s "
                    f"(requested {', '.join(sorted({f'{_sev(r):g}' for r in fl}))})",
                    "met" if best >= 10000 else
                    f"**not met**, by {10000 - best:.0f} messages/s"))
    return out


def _hostile_targets(rows: list[dict], scenario: str = "") -> list[tuple[str, str, str]]:
    """Issue 18's targets under the hostile peer, over its runs (every seed and variant);
    ``scenario``: the suite's."""
    hs = [r for r in rows if r["fault"] == "hostile"]
    if not hs:
        return []
    where = ", ".join(sorted({Path(r.get("scenario") or scenario).stem for r in hs}))
    done = [r for r in hs if "metrics" in r and not r.get("error")]
    errors = [r["run_id"] for r in hs if r.get("error")]
    tail = f"; runs that did not complete: {', '.join(errors)}" if errors else ""

    def worst(key: str, pick) -> tuple[float | None, str]:
        vals = [(r["metrics"].get(key), r["run_id"]) for r in done
                if r["metrics"].get(key) is not None]
        return pick(vals) if vals else (None, "-")

    crashes = sum(int(r["metrics"].get("crashes", 0) or 0) for r in done)
    gap, gap_run = worst("min_gap_m", min)
    outside, out_run = worst("max_outside_m", max)
    by_id = {r["run_id"]: r for r in rows}
    clean = [by_id[b] for b in sorted({r.get("baseline_run", "") for r in hs}) if b in by_id
             and "metrics" in by_id[b]]

    def in_clean(key: str, pick) -> str:
        vals = [r["metrics"].get(key) for r in clean if r["metrics"].get(key) is not None]
        return f"; the clean runs: {pick(vals):+.3f} m" if vals else ""

    def far(key: str) -> tuple[float | None, str]:
        vals = [(r["metrics"].get(key), r["run_id"]) for r in done]
        bad = [(v, k) for v, k in vals if v is None]
        return bad[0] if bad else max(vals, key=lambda x: abs(x[0] - 1.0)) if vals else (None, "-")

    cost, cost_run = far("cost_ratio")
    true, true_run = far("true_cost_ratio")
    uncounted = sorted({f"{a} ({r['run_id']})" for r in done
                        for a, n in attacks_counted(r["metrics"].get("hostile_phases") or []
                                                    ).items() if n <= 0}
                       | {f"no phases ({r['run_id']})" for r in done
                          if not r["metrics"].get("hostile_phases")})
    ok = not errors and bool(done)
    return [
        (f"hostile peer ({where}): 0 crashes", f"{crashes} crashes over {len(done)} runs{tail}",
         "met" if ok and crashes == 0 else "**not met**"),
        ("... no robot body outside the workspace (true poses)",
         f"largest distance outside {_f(outside, '{:+.3f}')} m ({out_run})"
         + in_clean("max_outside_m", max),
         "met" if ok and outside is not None and outside <= 0 else "**not met**"),
        ("... no robot body touching another (true poses)",
         f"smallest gap {_f(gap, '{:+.3f}')} m ({gap_run})" + in_clean("min_gap_m", min),
         "met" if ok and gap is not None and gap > 0 else "**not met**"),
        (f"... final cost within {HOSTILE_COST_TOL:.0%} of the clean run of the same seed "
         "(as recorded, H0)", f"not measured ({cost_run})" if cost is None else
         f"farthest {(cost - 1) * 100:+.1f}% ({cost_run})",
         "met" if ok and cost is not None and abs(cost - 1) <= HOSTILE_COST_TOL
         else "**not met**"),
        ("... and from the true poses (Voronoi cost of the true points)",
         f"not measured ({true_run})" if true is None
         else f"farthest {(true - 1) * 100:+.1f}% ({true_run})",
         "met" if ok and true is not None and abs(true - 1) <= HOSTILE_COST_TOL
         else "**not met**"),
        ("... every attack counted under a rejection reason",
         "every attack of every run" if not uncounted else "not counted: "
         + ", ".join(uncounted), "met" if ok and not uncounted else "**not met**"),
    ]


def _hostile_tables(rows: list[dict]) -> list[str]:
    """Per hostile run: attack -> what it changed."""
    out: list[str] = []
    for r in rows:
        if r["fault"] != "hostile" or "metrics" not in r:
            continue
        m = r["metrics"]
        p = r["parameters"]
        phases = m.get("hostile_phases") or []
        out += ["", f"`{r['run_id']}` ({_label(r)}, robot {p.get('robot')} pinned"
                + (f", claiming id {phases[0].get('claimed_id')}" if phases else "")
                + f"): final cost / fault-free {_f(m.get('cost_ratio'), '{:.3f}')} (true poses "
                f"{_f(m.get('true_cost_ratio'), '{:.3f}')}), crashes "
                f"{_f(m.get('crashes'))}, smallest gap {_f(m.get('min_gap_m'), '{:+.3f}')} m, "
                f"largest outside {_f(m.get('max_outside_m'), '{:+.3f}')} m.", ""]
        if not phases:
            out.append("No attack phase was recorded (see the injector's log).")
            continue
        rob = p.get("robot")
        out += [f"| attack | window (s) | sent | counters moved (all agents) | agents silent "
                "after | cells' cover of S, min-max (fault-free min) | cost / fault-free "
                "(true poses) | min gap (fault-free), m | max outside (fault-free), m | robot "
                f"{rob} moved / fault-free (m) |",
                "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for ph in phases:
            moved = ", ".join(f"{k} {v}" for k, v in sorted(ph["rejected"].items(),
                                                            key=lambda x: -x[1])) or "none"
            out.append(
                f"| {ph['attack']}{'' if ph.get('complete', True) else ' (cut short)'} | "
                f"{ph['at_s']:.1f}-{ph['settled_s']:.1f} | {ph['sent']} | {moved} | "
                f"{', '.join(map(str, ph['silent'])) or '-'} | "
                f"{_f(ph.get('cover_min'), '{:.2f}')}-{_f(ph.get('cover_max'), '{:.2f}')} "
                f"({_f(ph.get('cover_min_fault_free'), '{:.2f}')}) | "
                f"{_f(ph.get('cost_ratio'), '{:.3f}')} "
                f"({_f(ph.get('true_cost_ratio'), '{:.3f}')}) | {_f(ph.get('min_gap_m'), '{:+.3f}')} "
                f"({_f(ph.get('min_gap_m_fault_free'), '{:+.3f}')}) | "
                f"{_f(ph.get('max_outside_m'), '{:+.3f}')} "
                f"({_f(ph.get('max_outside_m_fault_free'), '{:+.3f}')}) | "
                f"{_f(ph.get('target_moved_m'), '{:.2f}')} / "
                f"{_f(ph.get('target_moved_fault_free_m'), '{:.2f}')} |")
    if out:
        out = ["Each attack's window runs from its first message to the end of the quiet after "
               "it; its counters are the agents' `rej_<reason>` counters it moved, from their "
               "first status after it; its cost is H0 over the last "
               f"{PHASE_COST_WINDOW_S:g} s of the window against the fault-free run's at the "
               "same time, as recorded (H0, from the agents' states) and from the true poses "
               "(the Voronoi cost of the true generator points). The cells' cover is the sum "
               "of the live robots' reported cell areas over the workspace's (below 1 by the "
               "guaranteed cells' neutral region; 0: every cell empty; above 1: cells "
               "overlap), without the impersonated member's column. "
               "Reasons " + ", ".join(f"`{x}`" for x in IMPERSONATION_REASONS)
               + " come from the impostor itself (member variant), not from what it sends."] \
            + out
    return out


def _runs_table(table: list[dict]) -> list[str]:
    """The fleet runs' table of the report, from the rows of results.csv."""
    lines = ["| run | fault | seed | passed | final cost / fault-free | detect (s) | "
             "re-converge (s) | rejected | dropped | max speed (m/s) | moved after watchdog "
             "| crashes | min gap (m) | max outside (m) | eq. 7 H / fault-free | wall (s) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- "
             "| --- | --- |"]
    for m in table:
        if m["fault"] == "serial_loss":
            continue
        never = m.get("reconverge_from") is not None  # measured, and None: it never settled
        rc = _f(m.get("reconverge_s"), "{:.2f}", none="never" if never else "-")
        lines.append(
            f"| {m['run_id']} | {_label(m)} | {_f(m.get('seed'))} | "
            f"{'yes' if m['passed'] else '**no**'} | {_f(m.get('cost_ratio'), '{:.3f}')} | "
            f"{_f(m.get('detect_s'))} | {rc} | "
            f"{_f(m.get('messages_rejected'))} | {_f(m.get('messages_dropped'))} | "
            f"{_f(m.get('max_speed_m_s'), '{:.3f}')} | {_f(m.get('moved_after_watchdog'))} | "
            f"{_f(m.get('crashes'))} | {_f(m.get('min_gap_m'), '{:+.3f}')} | "
            f"{_f(m.get('max_outside_m'), '{:+.3f}')} | {_f(m.get('cost_ratio_eq7'), '{:.3f}')} | "
            f"{_f(m.get('wall_s'), '{:.0f}')} |")
    return lines


def _serial_table(rows: list[dict]) -> list[str]:
    ser = [r for r in rows if r["fault"] == "serial_loss"]
    if not ser:
        return []
    lines = ["| run | device lost (s) | loss seen after (ms) | reconnected | reconnect "
             "after the device returned (s) | first command a stop | drives again after (s) | "
             "stop after the watchdog fired (ms) | watchdog late (ms) | moved after watchdog "
             "| exits | loss event delivered (ms) | passed |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in ser:
        m = r.get("metrics", {})
        lines.append(
            f"| {r['run_id']} | {_f(_sev(r), '{:g}')} | {_f(m.get('loss_detect_ms'), '{:.1f}')} | "
            f"{_f(m.get('reconnected'))} | {_f(m.get('reconnect_after_return_s'), '{:.2f}')} | "
            f"{_f(m.get('stop_first_after_reconnect'))} | {_f(m.get('resumed_s'), '{:.3f}')} | "
            f"{_f(m.get('watchdog_stop_ms'), '{:.1f}')} | {_f(m.get('watchdog_late_ms'), '{:.1f}')} | "
            f"{_f(m.get('moved_after_watchdog'))} | "
            f"{', '.join(f'{k} {v}' for k, v in m.get('exits', {}).items()) or '-'} | "
            f"{_f(m.get('loss_event_ms'), '{:.1f}', none='**no**')} | "
            f"{'yes' if r['passed'] else '**no**'} |")
    return lines


def _reasons_table(rows: list[dict]) -> list[str]:
    per: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    for r in rows:
        for k, v in r.get("metrics", {}).get("rejected_by_reason", {}).items():
            per[_label(r)][k] += int(v)
    if not per:
        return []
    lines = ["| run (all seeds) | rejections by reason (agents; `world_*`: the world) |",
             "| --- | --- |"]
    for lab, d in per.items():
        lines.append(f"| {lab} | " + ", ".join(f"{k} {v}" for k, v in
                                                 sorted(d.items(), key=lambda x: -x[1])) + " |")
    return lines


def _own_scenarios(rows: list[dict]) -> str:
    """" (cases a, b: paper-15, 60 s)" for the cases run on a scenario or duration of their own."""
    own: dict[str, set[str]] = defaultdict(set)
    for r in rows:
        if r.get("scenario") and r["fault"] != "none":
            dur = f", {r['duration_s']:g} s" if r.get("duration_s") else ""
            own[f"{Path(r['scenario']).stem}{dur}"].add(r["case"])
    return "".join(f" (cases {', '.join(sorted(cs))}: {where})" for where, cs in own.items())


def render_markdown(doc: dict, fig_prefix: str, figs: dict[str, bool],
                    table: list[dict] | None = None) -> str:
    """The Markdown of the report; its runs' table from ``table`` (the rows of results.csv;
    default: made from ``doc``'s rows)."""
    rows = doc["rows"]
    if table is None:
        table = [flat_row(r) for r in rows]
    n_ok = sum(r["passed"] for r in rows)
    seeds = sorted({r["seed"] for r in rows if "seed" in r})
    lag = [r["metrics"].get("max_lag_ms", 0) for r in rows if "max_lag_ms" in r.get("metrics", {})]
    lines = [f"<!-- generated by: {doc['command']} -->",
             f"## Suite `{doc['suite']}`: {n_ok} of {len(rows)} runs passed",
             "",
             f"{doc.get('description', '')}. Base scenario `{doc['scenario']}`"
             + (f", {doc['duration_s']:g} s of scenario time per fleet run" if doc.get('duration_s')
                else "") + _own_scenarios(rows) + f", seeds {', '.join(map(str, seeds)) or '-'}; "
             f"{len(rows)} runs in {doc['wall_s'] / 60:.1f} min of wall time.",
             "",
             "Generated by", "", "```sh", *doc["command"].split("; then "), "```", ""]
    if doc.get("gossip") == "local":
        lines += ["Every fleet ran with local gossip (docs/fleet.md, \"Local gossip\"). Each run "
                  "must also have 0 uncertified steps, and each injector run must have moved "
                  "the agents' own rejection counters (`agent_rejections` > 0): the injectors "
                  "publish on the tile and beacon keys local agents listen to.", ""]
    retried = [r for r in rows if r.get("previous")]
    if retried:
        lines += ["Runs that were run again (`--resume`), with what their first run gave:", ""]
        lines += [f"- `{r['run_id']}`: {r['previous']}" for r in retried] + [""]
    if lag:
        lines += [f"The world's largest lag behind the wall clock over the runs was "
                  f"{max(lag):.0f} ms (median {np.median(lag):.0f} ms): the machine is shared, "
                  "and the agents then see older poses.", ""]
    lines += ["### Targets", "", "| target | measured | verdict |", "| --- | --- | --- |"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in _targets(rows, doc.get("scenario", ""))]
    lines += ["", "### Pass criteria", "",
              f"Every fleet run: {COMMON}. Then, per kind:", "",
              "| kind | criterion |", "| --- | --- |"]
    kinds = [k for k in _ORDER if any(r["fault"] == k for r in rows)]
    lines += [f"| `{k}` | {TEXT[k]} |" for k in kinds]
    failed = [r for r in rows if not r["passed"]]
    if failed:
        lines += ["", "Failed runs:", ""]
        for r in failed:
            bad = [c for c in r["checks"] if not c["ok"]]
            lines.append(f"- `{r['run_id']}`: " + "; ".join(
                f"{c['check']} (got {_f(c['value'], '{:.4g}') if not isinstance(c['value'], str) else c['value']})"
                for c in bad))
    lines += ["", "### Fleet runs", ""] + _runs_table(table)
    hostile = _hostile_tables(rows)
    if hostile:
        lines += ["", "### Hostile peer: what each attack changed", ""] + hostile
    ser = _serial_table(rows)
    if ser:
        lines += ["", "### Serial device loss (Kobuki emulator, `swarm-bridge kobuki`, one agent)", ""]
        lines += ser
    for key, title in (("curves", "Final cost against the severity"),
                       ("cost", "Cost over time"), ("regions", "Region ratios before and after"),
                       ("times", "Detection and recovery times"),
                       ("messages", "Message statistics")):
        if figs.get(key):
            lines += ["", f"### {title}", "", f"![{title}]({fig_prefix}{key}.png)"]
    reasons = _reasons_table(rows)
    if reasons:
        lines += ["", "Rejections by reason:", ""] + reasons
    return "\n".join(lines) + "\n"


def write_report(doc: dict, out: Path, docs: Path | None = None) -> Path:
    """Write OUT/report.md and OUT/figures/*.png (and the docs copy); returns report.md."""
    out = Path(out)
    fdir = out / "figures"
    fdir.mkdir(parents=True, exist_ok=True)
    rows = doc["rows"]
    csv_path = out / TABLE_FILE
    table = read_table(csv_path) if csv_path.is_file() else None
    figs = {"cost": _fig_cost(rows, fdir / "cost.png"),
            "curves": _fig_curves(rows, fdir / "curves.png"),
            "regions": _fig_regions(rows, fdir / "regions.png"),
            "times": _fig_times(rows, fdir / "times.png"),
            "messages": _fig_messages(rows, fdir / "messages.png")}
    path = out / "report.md"
    path.write_text(f"# Fault-injection experiments: {doc['suite']}\n\n"
                    + render_markdown(doc, "figures/", figs, table) + "\n" + METHOD)
    if docs is not None:
        docs = Path(docs)
        dest = docs.with_suffix("")
        dest.mkdir(parents=True, exist_ok=True)
        for k, ok in figs.items():
            if ok:
                shutil.copyfile(fdir / f"{k}.png", dest / f"{k}.png")
        section = render_markdown(doc, f"{dest.name}/", figs, table)
        write_experiments_section(docs, section)
    return path


EXPERIMENTS_BEGIN = "<!-- BEGIN GENERATED EXPERIMENTS -->"
EXPERIMENTS_END = "<!-- END GENERATED EXPERIMENTS -->"


def write_experiments_section(docs: Path, section: str) -> None:
    """Put ``section`` between the markers of ``docs`` (the file is created if missing)."""
    empty = f"# Fault-injection experiments\n\n{EXPERIMENTS_BEGIN}\n{EXPERIMENTS_END}\n"
    text = docs.read_text() if docs.is_file() else empty
    if EXPERIMENTS_BEGIN not in text or EXPERIMENTS_END not in text:
        text = text.rstrip("\n") + f"\n\n{EXPERIMENTS_BEGIN}\n{EXPERIMENTS_END}\n"
    head, rest = text.split(EXPERIMENTS_BEGIN, 1)
    _, tail = rest.split(EXPERIMENTS_END, 1)
    docs.write_text(f"{head}{EXPERIMENTS_BEGIN}\n{section}{EXPERIMENTS_END}{tail}")


METHOD = f"""## How the figures are measured

- Every case runs as a real fleet (`simworld fleet`: one agent process per robot and the world,
  over Zenoh on loopback). The reference of each seed is a fault-free fleet run of the same
  scenario and seed (`baseline-sK`), not the lockstep world: the fleet's timing and message
  delays are part of what the comparison has to hold fixed.
- The final cost is the mean coverage cost over the last {FINAL_WINDOW_S:g} s of the run, and
  `final cost / fault-free` divides it by the baseline's of the same seed. The cost compared is
  H0 = sum_i int_(V_i) |q - p_i|^2 phi(q) dq, which is eq. 7's H without its weight term:
  H0 = H + sum_i w_i M_i. The reason is that a common offset of all the weights leaves every cell
  unchanged, but it shifts H by -offset x mass(S). The paper's weight law conserves the total
  weight only when the neighbour sets are symmetric. In the asynchronous fleet the total drifts
  from run to run, even with no fault at all: two fault-free runs of the same seed differed by
  up to 13% in H, and by 0.01% in H0 (runs `baseline-s0` and `loss-0-s0` of the full suite).
  The ratio of H itself is still listed (`eq. 7 H / fault-free`), but it is not judged.
- Re-converge: seconds from the end of the fault window (or from its start, for network faults
  that last to the end of the run) until the cost is within {COST_TOL:.0%} of the baseline's at
  the same scenario time and stays there. For a kill it is the fault metric `reconverged_s`
  (every survivor within 0.1 m of its centroid), since three robots cannot match four.
- Detect: the fleet's `detect_s`, the time until no live robot lists the faulted one as a
  neighbour (kill, freeze, restart).
- The base scenario's own `[network]` and `[[faults]]` are dropped: the network is perfect except
  for the case's fault. Loss, latency and jitter apply to every link (gossip, pose, command).
- Injector faults (flood, NaN states, spoof) start when the launcher spawns the injector at the
  fault time; the process then needs a moment to start, so its window begins a little later.
"""
