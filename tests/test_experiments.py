"""The experiment runner's pure parts: suite files, case expansion, scenario tables, metrics,
verdicts and the report (no processes)."""

import json
import tomllib

import numpy as np
import pytest
from tomli_w import dumps

from simworld.cli import main
from simworld.experiments.criteria import judge
from simworld.experiments.report import render_markdown, write_experiments_section, write_report
from simworld.experiments.runner import finish, reconverge_time, scenario_table
from simworld.experiments.suite import (
    KINDS,
    Run,
    SuiteError,
    baseline_of,
    expand,
    fault_tables,
    hostile_window_s,
    load_suite,
    parse_suite,
)
from swarm.mission.faults import HostileOptions
from swarm.mission.scenario import parse_scenario


def _suite(**over):
    data = {"name": "t", "scenario": "faults-4", "duration_s": 10.0,
            "cases": [{"name": "loss", "kind": "loss", "severity": [0.1, 0.3]}]}
    data.update(over)
    return parse_suite(data)


@pytest.mark.parametrize("data, key", [
    ({"cases": []}, "name"),
    ({"name": "x"}, "cases"),
    ({"name": "x", "cases": [], "bogus": 1}, "bogus"),
    ({"name": "x", "cases": []}, "cases"),
    ({"name": "x", "cases": [{"name": "a", "kind": "meteor", "severity": 1}]}, "cases[0].kind"),
    ({"name": "x", "cases": [{"name": "a", "kind": "loss"}]}, "cases[0].severity"),
    ({"name": "x", "cases": [{"name": "a", "kind": "loss", "severity": [0.1, 1.5]}]},
     "cases[0].severity[1]"),
    ({"name": "x", "cases": [{"name": "a", "kind": "freeze", "severity": 0}]},
     "cases[0].severity"),
    ({"name": "x", "cases": [{"name": "a", "kind": "kill", "groups": [[1]]}]}, "cases[0].groups"),
    ({"name": "x", "cases": [{"name": "a", "kind": "kill", "colour": 1}]}, "cases[0].colour"),
    ({"name": "x", "cases": [{"name": "a", "kind": "kill"}, {"name": "a", "kind": "kill"}]},
     "cases[1].name"),
    ({"name": "x", "seeds": 0, "cases": [{"name": "a", "kind": "kill"}]}, "seeds"),
    ({"name": "x", "duration_s": -1, "cases": [{"name": "a", "kind": "kill"}]}, "duration_s"),
    ({"name": "x", "cases": [{"name": "a", "kind": "loss", "severity": 0.1, "links": ["x"]}]},
     "cases[0].links"),
    # the hostile peer
    ({"name": "x", "cases": [{"name": "a", "kind": "hostile"}]}, "cases[0].severity"),
    ({"name": "x", "cases": [{"name": "a", "kind": "hostile", "severity": 0}]},
     "cases[0].severity"),
    ({"name": "x", "cases": [{"name": "a", "kind": "hostile", "severity": [50, 0.2]}]},
     "cases[0].severity[1]"),  # under one message per 2 s attack
    ({"name": "x", "cases": [{"name": "a", "kind": "hostile", "severity": 50, "window_s": 9}]},
     "cases[0].window_s"),
    ({"name": "x", "cases": [{"name": "a", "kind": "hostile", "severity": 50,
                              "identity": "ghost"}]}, "cases[0].identity"),
    ({"name": "x", "cases": [{"name": "a", "kind": "hostile", "severity": 50, "member": 3}]},
     "cases[0].member"),
    ({"name": "x", "cases": [{"name": "a", "kind": "hostile", "severity": 50, "robot": 3,
                              "identity": "member", "member": 3}]}, "cases[0].member"),
    ({"name": "x", "cases": [{"name": "a", "kind": "hostile", "severity": 50,
                              "attack_s": -1}]}, "cases[0].attack_s"),
    ({"name": "x", "cases": [{"name": "a", "kind": "hostile", "severity": 50,
                              "attacks": ["pin", "meteor"]}]}, "cases[0].attacks[1]"),
    ({"name": "x", "cases": [{"name": "a", "kind": "hostile", "severity": 50, "attacks": []}]},
     "cases[0].attacks"),
    ({"name": "x", "cases": [{"name": "a", "kind": "spoof", "severity": 50,
                              "identity": "member"}]}, "cases[0].identity"),
    ({"name": "x", "duration_s": 20.0, "cases": [{"name": "a", "kind": "hostile",
                                                  "severity": 50}]}, "cases[0].attacks"),
    ({"name": "x", "cases": [{"name": "a", "kind": "hostile", "severity": 50,
                              "duration_s": 20.0}]}, "cases[0].duration_s"),
    ({"name": "x", "cases": [{"name": "a", "kind": "kill", "scenario": 3}]},
     "cases[0].scenario"),
])
def test_suite_errors_name_the_key(data, key):
    with pytest.raises(SuiteError) as exc:
        parse_suite(data)
    assert str(exc.value).startswith(key + ":"), str(exc.value)


def test_hostile_errors_say_why():
    with pytest.raises(SuiteError, match="window ends at 37 s .* after the run \\(20 s\\)"):
        parse_suite({"name": "x", "duration_s": 20.0, "cases": [
            {"name": "a", "kind": "hostile", "severity": 50}]})
    with pytest.raises(SuiteError, match="its window follows from attack_s and attacks"):
        parse_suite({"name": "x", "cases": [
            {"name": "a", "kind": "hostile", "severity": 50, "window_s": 9}]})
    with pytest.raises(SuiteError, match="less than one message per attack"):
        parse_suite({"name": "x", "cases": [
            {"name": "a", "kind": "hostile", "severity": 0.1}]})


def test_cases_with_a_scenario_of_their_own_get_their_own_baseline():
    suite = _suite(seeds=1, cases=[
        {"name": "loss", "kind": "loss", "severity": 0.1},
        {"name": "hs", "kind": "hostile", "severity": 50.0, "robot": 7, "scenario": "paper-15",
         "duration_s": 60.0},
        {"name": "hm", "kind": "hostile", "severity": 50.0, "robot": 7, "scenario": "paper-15",
         "duration_s": 60.0, "identity": "member", "member": 8, "attacks": ["pin"]},
        {"name": "same", "kind": "kill", "scenario": "faults-4", "duration_s": 10.0}])
    runs = expand(suite)
    assert [r.run_id for r in runs] == ["baseline-s0", "baseline-paper-15-s0", "loss-0.1-s0",
                                        "hs-50-s0", "hm-50-s0", "same-s0"]
    by = {r.run_id: r for r in runs}
    assert by["same-s0"].scenario is None  # the suite's own scenario and duration
    assert baseline_of(by["hm-50-s0"], runs).run_id == "baseline-paper-15-s0"
    assert baseline_of(by["loss-0.1-s0"], runs).run_id == "baseline-s0"
    sc = parse_scenario(tomllib.loads(dumps(scenario_table(suite, by["hm-50-s0"]))))
    assert len(sc.ids()) == 15 and sc.duration_s == 60.0
    (f,) = sc.faults
    assert f.kind == "hostile" and f.robot == 7 and f.rate == 50.0
    assert f.hostile == HostileOptions("member", 8, 2.0, ("pin",))
    assert f.duration_s == by["hm-50-s0"].window_s == hostile_window_s(f.hostile)
    base = parse_scenario(tomllib.loads(dumps(scenario_table(suite, by["baseline-paper-15-s0"]))))
    assert base.faults == () and base.duration_s == 60.0 and len(base.ids()) == 15


def test_bundled_suites_parse_and_cover_every_kind():
    full = load_suite("full")
    assert {c.kind for c in full.cases} == set(KINDS)
    smoke = load_suite("smoke")
    assert smoke.cases and expand(smoke)[0].kind == "none"
    with pytest.raises(SuiteError, match="bundled: .*full.*smoke"):
        load_suite("no-such-suite")


def test_expansion_is_baseline_per_seed_then_case_by_severity_by_seed():
    runs = expand(_suite(seeds=2))
    assert [r.run_id for r in runs] == ["baseline-s0", "baseline-s1", "loss-0.1-s0",
                                        "loss-0.1-s1", "loss-0.3-s0", "loss-0.3-s1"]
    assert len(expand(_suite(), seeds=3)) == 3 + 6
    with pytest.raises(SuiteError):
        expand(_suite(), seeds=0)


@pytest.mark.parametrize("case, want", [
    ({"kind": "loss", "severity": 0.3}, {"kind": "network", "loss": 0.3, "at_s": 6.0}),
    ({"kind": "latency", "severity": 0.2, "links": ["gossip"]},
     {"kind": "network", "latency_s": 0.2, "links": ["gossip"]}),
    ({"kind": "jitter", "severity": 0.1, "reorder": 0.5},
     {"kind": "network", "jitter_s": 0.1, "reorder": 0.5, "reorder_s": 0.1}),
    ({"kind": "partition", "severity": 3.0},
     {"kind": "partition", "duration_s": 3.0, "groups": [[1, 2], [3, 4]]}),
    ({"kind": "kill"}, {"kind": "kill", "robot": 4}),
    ({"kind": "freeze", "severity": 2.0, "robot": 1},
     {"kind": "freeze", "robot": 1, "duration_s": 2.0}),
    ({"kind": "flood", "severity": 10000.0}, {"kind": "flood", "rate": 10000.0,
                                              "duration_s": 5.0}),
    ({"kind": "nan_state", "severity": 50.0, "window_s": 2.0},
     {"kind": "nan_state", "rate": 50.0, "duration_s": 2.0, "robot": 2}),
])
def test_fault_tables_are_valid_scenario_faults(case, want):
    suite = _suite(cases=[{"name": "c", **case}])
    run = expand(suite)[1]
    faults, _ = fault_tables(run)
    assert len(faults) == 1
    for k, v in want.items():
        assert faults[0][k] == v
    data = scenario_table(suite, run)
    text = dumps(data)
    sc = parse_scenario(tomllib.loads(text))  # the written scenario loads
    assert sc.duration_s == 10.0 and sc.seed == 4  # faults-4's seed, seed index 0
    assert sc.name.endswith(run.run_id)
    # the base scenario's own faults and network impairment are gone
    assert len(sc.faults) == (1 if case["kind"] in ("kill", "freeze", "flood", "nan_state")
                              else 0)


def test_seed_index_offsets_the_scenario_seed():
    suite = _suite(seeds=3)
    run = [r for r in expand(suite) if r.seed_index == 2][0]
    assert scenario_table(suite, run)["seed"] == 4 + 2


def test_reconverge_time():
    t = np.arange(0, 10, 0.5)
    base = np.full_like(t, 10.0)
    cost = np.where(t < 6, 20.0, 10.2)
    cost[t == 7] = 11.0  # one excursion after: settled only after it
    assert reconverge_time(t, cost, t, base, 4.0) == pytest.approx(3.5)
    assert reconverge_time(t, np.full_like(t, 12.0), t, base, 4.0) is None
    assert reconverge_time(t, base, t, base, 4.0) == 0.0


def _metrics(**over):
    m = {"crashes": 0, "moved_after_watchdog": 0, "max_speed_m_s": 0.65, "v_max_m_s": 0.65,
         "cost_ratio": 1.01, "messages_rejected": 0, "duplicate_id_seen": 0}
    m.update(over)
    return m


def test_verdicts_per_kind():
    ok = lambda run, m: all(c["ok"] for c in judge(run, m, None))  # noqa: E731
    loss = lambda s: Run("l", "loss", s, 0, 6.0)  # noqa: E731
    assert ok(loss(0.3), _metrics(cost_ratio=1.049))
    assert not ok(loss(0.3), _metrics(cost_ratio=1.06))
    assert ok(loss(0.5), _metrics(cost_ratio=1.6))  # beyond the target: reported only
    assert not ok(loss(0.5), _metrics(crashes=1))
    assert not ok(loss(0.1), _metrics(max_speed_m_s=0.7))
    assert not ok(loss(0.1), _metrics(moved_after_watchdog=2))
    kill = Run("k", "kill", None, 0, 6.0, robot=4)
    assert ok(kill, _metrics(detect_s=0.2, absorbed_s=0.3, reconverge_s=2.0, cost_ratio=1.4))
    assert not ok(kill, _metrics(detect_s=0.2, absorbed_s=None, reconverge_s=2.0))
    assert not ok(kill, _metrics(detect_s=0.2, absorbed_s=0.3, reconverge_s=None))
    flood = Run("f", "flood", 10000.0, 0, 6.0, 4.0)
    assert ok(flood, _metrics(messages_rejected=5, injector_rate_per_s=9800.0))
    assert not ok(flood, _metrics(messages_rejected=5, injector_rate_per_s=5000.0))
    big = Run("f", "flood", 20000.0, 0, 6.0, 4.0)  # judged against 10,000/s, the floor
    assert ok(big, _metrics(messages_rejected=5, injector_rate_per_s=17000.0))
    short = Run("z", "freeze", 0.5, 0, 6.0, 0.5)  # shorter than the 1 s lease: no detection due
    assert ok(short, _metrics(detect_s=None, rejoin_s=0.0))
    assert not ok(Run("z", "freeze", 3.0, 0, 6.0, 3.0), _metrics(detect_s=None, rejoin_s=0.0))
    assert ok(Run("z", "freeze", 3.0, 0, 6.0, 3.0), _metrics(detect_s=1.1, rejoin_s=0.2))
    assert not ok(flood, _metrics(messages_rejected=0, injector_rate_per_s=10000.0))
    ser = Run("s", "serial_loss", 0.5, 0)
    good = {"loss_detect_ms": 20.0, "reconnected": True, "stop_first_after_reconnect": True,
            "resumed_s": 0.1, "watchdog_stop_ms": 3.0, "moved_after_watchdog": 0, "crashes": 0,
            "driving_at_freeze": True}
    assert ok(ser, good)
    assert not ok(ser, {**good, "watchdog_stop_ms": 120.0})
    assert not ok(ser, {**good, "reconnected": False})
    assert not ok(ser, {**good, "driving_at_freeze": False})
    assert judge(loss(0.1), {}, "RuntimeError: boom")[0]["ok"] is False
    # contacts are judged on every fleet run; goal mode (the swaps) on the goals, not the cost
    assert not ok(loss(0.1), _metrics(cost_ratio=1.0, contacts=1))
    assert ok(loss(0.1), _metrics(cost_ratio=1.0, contacts=0))
    swap = Run("swap-latency", "latency", 0.2, 0, 3.0)
    assert ok(swap, _metrics(cost_ratio=1.3, contacts=0, goals=8, goals_reached=8))
    assert not ok(swap, _metrics(cost_ratio=1.0, contacts=0, goals=8, goals_reached=7))
    assert not ok(swap, _metrics(cost_ratio=1.0, contacts=2, goals=8, goals_reached=8))


def _phase(attack, **over):
    p = {"attack": attack, "at_s": 8.0, "end_s": 10.0, "settled_s": 11.5, "sent": 100,
         "complete": True, "rejected": {"radius": 40}, "agents_reporting": 15, "silent": []}
    p.update(over)
    return p


def test_hostile_verdicts():
    run = Run("h", "hostile", 50.0, 0, 6.0, 31.0, 7, {"identity": "member",
                                                      "attacks": ["radius", "pin"]})
    good = _metrics(cost_ratio=1.08, true_cost_ratio=0.95, min_gap_m=0.05, max_outside_m=-0.2,
                    hostile_phases=[_phase("radius"), _phase("pin", rejected={"plausible": 3,
                                                                              "replay": 9})])
    checks = judge(run, good, None)
    assert all(c["ok"] for c in checks), checks
    names = {c["check"] for c in checks}
    assert {"max_outside_m <= 0", "min_gap_m > 0", "0.90 <= cost_ratio <= 1.10",
            "0.90 <= true_cost_ratio <= 1.10", "every attack counted under a rejection reason",
            "every attack ran", "every agent reported after each attack"} <= names

    def failed(**over):
        return {c["check"]: c["value"] for c in judge(run, {**good, **over}, None) if not c["ok"]}

    assert failed(cost_ratio=1.11) == {"0.90 <= cost_ratio <= 1.10": 1.11}
    assert failed(cost_ratio=0.0) == {"0.90 <= cost_ratio <= 1.10": 0.0}  # weights of 1e300
    assert failed(true_cost_ratio=1.2) == {"0.90 <= true_cost_ratio <= 1.10": 1.2}
    assert failed(true_cost_ratio=None) == {"0.90 <= true_cost_ratio <= 1.10": None}
    assert failed(crashes=15) == {"crashes = 0": 15}
    assert failed(min_gap_m=0.0) == {"min_gap_m > 0": 0.0}  # touching
    assert failed(max_outside_m=0.01) == {"max_outside_m <= 0": 0.01}
    assert failed(max_outside_m=None) == {"max_outside_m <= 0": None}
    # an impostor's own traces (duplicate_id, replay) are not the attack being caught
    only_impostor = [_phase("radius"), _phase("pin", rejected={"duplicate_id": 20, "replay": 9})]
    assert failed(hostile_phases=only_impostor) == {
        "every attack counted under a rejection reason": "not counted: pin"}
    cut = [_phase("radius"), _phase("pin", complete=False)]
    assert failed(hostile_phases=cut) == {"every attack ran": "missing pin"}
    silent = [_phase("radius", silent=[3, 4]), _phase("pin")]
    assert failed(hostile_phases=silent) == {"every agent reported after each attack":
                                             "silent [3, 4]"}
    none = failed(hostile_phases=[])
    assert none["every attack ran"] == "none recorded"
    assert none["every attack counted under a rejection reason"] == "not counted: radius, pin"


def _fake_rows(tmp_path):
    """A baseline and one loss run with time series on disk."""
    rows, runs = [], {}
    t = np.arange(0, 12, 0.1)
    for run, final in ((Run("baseline", "none", None, 0), 10.0),  # weights 0: H0 = H
                       (Run("loss", "loss", 0.3, 0, 6.0), 10.3),
                       (Run("kill", "kill", None, 0, 6.0, robot=4), 14.0)):
        d = tmp_path / run.run_id
        d.mkdir()
        cost = np.where(t < 3, 30.0, final)
        err = np.where(t[:, None] < 8.0, 0.5, 0.05) * np.ones((1, 4))
        np.savez(d / "timeseries.npz", t=t, cost=cost, weights=np.zeros((len(t), 4)),
                 masses=np.full((len(t), 4), 4.0), ids=np.arange(1, 5), position_error=err)
        raw = {**_metrics(), "final_cost": final, "messages_dropped": 12,
               "region_ratio_final": [0.25] * 4, "region_ratio_before": [0.2, 0.3, 0.25, 0.25],
               "rejected_by_reason": {"msgpack": 3}, "max_lag_ms": 5.0}
        raw.pop("cost_ratio")
        if run.kind == "kill":
            raw.update(detect_s=0.2, absorbed_s=0.2, reconverged_s=0.1)
        runs[run.run_id] = run
        rows.append({"run_id": run.run_id, "case": run.case, "fault": run.kind,
                     "parameters": {"severity": run.severity, "at_s": run.at_s,
                                    "window_s": run.window_s, "robot": run.robot},
                     "seed_index": 0, "seed": 4, "dir": str(d), "raw": raw, "wall_s": 30.0})
    return finish(rows, runs)


def test_finish_compares_with_the_baseline_of_the_same_seed(tmp_path):
    rows = _fake_rows(tmp_path)
    by = {r["run_id"]: r for r in rows}
    assert by["loss-0.3-s0"]["metrics"]["cost_ratio"] == pytest.approx(1.03)
    assert by["loss-0.3-s0"]["metrics"]["reconverge_s"] == 0.0
    assert by["loss-0.3-s0"]["passed"] and by["kill-s0"]["passed"]
    assert by["kill-s0"]["metrics"]["reconverge_s"] == pytest.approx(2.0)  # t = 8 s, killed at 6


def test_report_states_targets_criteria_and_figures(tmp_path):
    rows = _fake_rows(tmp_path)
    doc = {"suite": "t", "description": "d", "scenario": "faults-4", "duration_s": 12.0,
           "command": "simworld experiments t", "wall_s": 60.0, "passed": True, "rows": rows}
    out = tmp_path / "out"
    docs = tmp_path / "docs" / "experiments.md"
    docs.parent.mkdir()
    docs.write_text("# Experiments\n\nintro\n\n<!-- BEGIN GENERATED EXPERIMENTS -->\nold\n"
                    "<!-- END GENERATED EXPERIMENTS -->\n\nafter\n")
    path = write_report(json.loads(json.dumps(doc)), out, docs=docs)
    text = path.read_text()
    assert "final cost within 5% of fault-free, loss up to 30%" in text
    assert "| met |" in text and "simworld experiments t" in text
    for name in ("cost", "curves", "regions", "times", "messages"):
        assert (out / "figures" / f"{name}.png").is_file()
        assert (docs.parent / "experiments" / f"{name}.png").is_file()
    d = docs.read_text()
    assert d.startswith("# Experiments\n\nintro") and d.rstrip().endswith("after")
    assert "\nold\n" not in d and "](experiments/cost.png)" in d
    # a failed target is said, with by how much
    rows[1]["metrics"]["cost_ratio"] = 1.08
    assert "**not met**, by 3.0 percentage points" in render_markdown(doc, "", {})


def test_report_runs_table_is_the_same_from_results_csv(tmp_path):
    from simworld.experiments.table import read_table, write_table

    rows = _fake_rows(tmp_path)
    doc = {"suite": "t", "description": "d", "scenario": "faults-4", "duration_s": 12.0,
           "command": "simworld experiments t", "wall_s": 60.0, "passed": True, "rows": rows}
    doc = json.loads(json.dumps(doc))
    table = read_table(write_table(doc["rows"], tmp_path))
    text = render_markdown(doc, "", {}, table)
    assert text == render_markdown(doc, "", {})
    table[0]["cost_ratio"] = 9.876  # the runs' table is read from the table given
    assert "| 9.876 |" in render_markdown(doc, "", {}, table)


def test_write_experiments_section_creates_the_file(tmp_path):
    p = tmp_path / "x.md"
    write_experiments_section(p, "body\n")
    assert "body" in p.read_text()


def test_cli_errors_exit_2_with_the_key(tmp_path, capsys):
    bad = tmp_path / "s.toml"
    bad.write_text('name = "x"\n[[cases]]\nname = "a"\nkind = "loss"\nseverity = 2.0\n')
    assert main(["experiments", str(bad)]) == 2
    assert "cases[0].severity: a loss probability must be <= 1" in capsys.readouterr().err
    assert main(["experiments", "smoke", "--jobs", "0"]) == 2
    assert "--jobs must be >= 1" in capsys.readouterr().err
    assert main(["experiments", "smoke", "--out", str(tmp_path / "none"),
                 "--report-only"]) == 2


def test_coverage_cost_removes_the_weight_offset():
    from simworld.experiments.runner import coverage_series

    t = np.arange(3.0)
    w = np.array([[0.1, 0.2]] * 3)
    m = np.array([[2.0, 3.0]] * 3)
    h = np.array([5.0, 5.0, 5.0])
    _, _, h0 = coverage_series({"t": t, "cost": h, "weights": w, "masses": m})
    # the same cells with every weight raised by 0.5: H drops by 0.5 x 5, H0 stays
    _, h2, h02 = coverage_series({"t": t, "cost": h - 0.5 * 5.0, "weights": w + 0.5,
                                  "masses": m})
    assert np.allclose(h0, 5.0 + 0.2 + 0.6) and np.allclose(h02, h0)


def test_resume_runs_missing_errored_and_matching_runs_only(tmp_path, monkeypatch):
    from simworld.experiments import runner

    suite = _suite(cases=[{"name": "loss", "kind": "loss", "severity": [0.1, 0.3]},
                          {"name": "kill", "kind": "kill"}])
    doc = {"rows": [{"run_id": "baseline-s0", "seed_index": 0, "checks": []},
                    {"run_id": "loss-0.1-s0", "seed_index": 0, "error": "FleetError: timeout"},
                    {"run_id": "kill-s0", "seed_index": 0,
                     "checks": [{"check": "crashes = 0", "ok": False, "value": 1}]},
                    {"run_id": "gone-s0", "seed_index": 0, "checks": []}]}
    ran = []

    def fake(suite_, runs, out, jobs=1, say=None, **kw):
        ran.extend(r.run_id for r in runs)
        return [{"run_id": r.run_id, "seed_index": r.seed_index, "new": True} for r in runs]

    monkeypatch.setattr(runner, "run_runs", fake)
    done = runner.resume(doc, suite, tmp_path, rerun=("kill-*",))
    assert done == ran == ["loss-0.1-s0", "loss-0.3-s0", "kill-s0"]
    by = {r["run_id"]: r for r in doc["rows"]}
    assert list(by) == ["baseline-s0", "loss-0.1-s0", "loss-0.3-s0", "kill-s0"]
    assert by["loss-0.1-s0"]["previous"] == "FleetError: timeout"
    assert by["kill-s0"]["previous"] == "crashes = 0 (got 1)"
    runner.resume(doc, suite, tmp_path, rerun=("kill-*",))  # the history is kept
    assert [r for r in doc["rows"] if r["run_id"] == "kill-s0"][0]["previous"] == \
        "crashes = 0 (got 1); then passed"
    assert "previous" not in by["loss-0.3-s0"] and "new" not in by["baseline-s0"]


def test_bridge_log_times_are_read(tmp_path):
    from datetime import datetime

    from simworld.experiments.serial import _logged

    log = tmp_path / "bridge.log"
    log.write_text("2026-12-14 21:42:13,952 INFO bridge.kobuki: event stop awaiting_command\n"
                   "2026-12-14 21:42:14,971 INFO bridge.kobuki: event serial_error read failed\n")
    t = datetime(2026, 12, 14, 21, 42, 14, 971000).timestamp()
    assert _logged(log, ("serial_error",), t - 1) == pytest.approx(t)
    assert _logged(log, ("serial_error",), t + 0.01) is None


def test_hostile_rows_are_compared_and_reported(tmp_path):
    t = np.arange(0, 40, 0.5)
    n = 3
    rows, runs = [], {}
    hostile = Run("hm", "hostile", 50.0, 0, 6.0, 9.0, 2,
                  {"identity": "member", "member": 3, "attacks": ["radius", "odd_keys"]})
    from swarm.mission.scenario import resolve_scenario

    sc = tomllib.loads(resolve_scenario("paper-15").read_text())
    sc["robots"] = [{"id": k, "pose": [x, 5.0, 0.0], "gain": [1.0, 1.0], "radius": 0.1}
                    for k, x in ((1, 2.0), (2, 5.0), (3, 8.0))]
    for run, final in ((Run("baseline", "none", None, 0), 10.0), (hostile, 10.5)):
        d = tmp_path / run.run_id
        d.mkdir()
        (d / "scenario.toml").write_text(dumps(sc))
        poses = np.zeros((len(t), n, 3))
        poses[:, :, 0] = [2.0, 5.0, 8.0]
        poses[:, :, 1] = 5.0
        poses[:, 1, 1] += 0.05 * t  # robot 2 drives 0.05 m/s
        np.savez(d / "timeseries.npz", t=t, cost=np.full(len(t), final),
                 weights=np.zeros((len(t), n)), masses=np.ones((len(t), n)), ids=np.arange(1, 4),
                 poses=poses, areas=np.full((len(t), n), 30.0), workspace_area=100.0,
                 workspace=np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]]),
                 position_error=np.zeros((len(t), n)))
        raw = {**_metrics(), "final_cost": final, "messages_dropped": 0, "min_gap_m": 2.78,
               "max_outside_m": -1.89, "rejected_by_reason": {"radius": 40}, "max_lag_ms": 1.0,
               "final_true_cost": 100.0 if run.kind == "none" else 97.0}
        raw.pop("cost_ratio")
        if run.kind == "hostile":
            raw["hostile_phases"] = [
                _phase("radius", at_s=8.0, end_s=10.0, settled_s=11.5, claimed_id=3,
                       target_moved_m=0.175, cover_min=0.1, cover_max=0.6, min_gap_m=2.8,
                       max_outside_m=-1.9, true_cost=200.0),
                _phase("odd_keys", at_s=11.5, end_s=13.5, settled_s=15.0, claimed_id=3,
                       rejected={"duplicate_id": 12}, target_moved_m=0.175, cover_min=0.6,
                       cover_max=0.6, min_gap_m=2.8, max_outside_m=-1.9)]
        runs[run.run_id] = run
        rows.append({"run_id": run.run_id, "case": run.case, "fault": run.kind,
                     "parameters": {"severity": run.severity, "at_s": run.at_s,
                                    "window_s": run.window_s, "robot": run.robot, **run.extra},
                     "seed_index": 0, "seed": 15, "dir": str(d), "raw": raw, "wall_s": 70.0})
    finish(rows, runs)
    h = rows[1]
    assert h["baseline_run"] == "baseline-s0" and h["metrics"]["cost_ratio"] == pytest.approx(1.05)
    p0, p1 = h["metrics"]["hostile_phases"]
    assert p0["cost_ratio"] == pytest.approx(1.05)
    assert p0["target_moved_fault_free_m"] == pytest.approx(0.175)  # 3.5 s at 0.05 m/s
    assert p0["cover_min_fault_free"] == pytest.approx(0.6)  # robot 3's column left out
    assert h["metrics"]["true_cost_ratio"] == pytest.approx(0.97)
    # the fault-free run's true cost over the phase's last 0.25 s: nearly three vertical strips
    # of the 10 x 10 m square about the points x = 2.1, 5.1, 8.1 (l = 0.1 m ahead of the axles;
    # robot 2 is 0.57 m up by then, which tilts its cell's sides)
    ref = 200.0 / p0["true_cost_ratio"]
    strips = sum(10 * ((b - c) ** 3 - (a - c) ** 3) / 3 + (b - a) * 250 / 3
                 for a, b, c in ((0, 3.6, 2.1), (3.6, 6.6, 5.1), (6.6, 10, 8.1)))
    assert ref == pytest.approx(strips, rel=0.02) and p1["true_cost_ratio"] is None
    assert h["metrics"]["reconverge_s"] == 0.0  # counted from the last attack's end (15 s)
    checks = {c["check"]: c for c in h["checks"]}
    assert not checks["every attack counted under a rejection reason"]["ok"]  # odd_keys
    assert checks["0.90 <= cost_ratio <= 1.10"]["ok"] and not h["passed"]
    doc = {"suite": "t", "description": "d", "scenario": "paper-15", "duration_s": 40.0,
           "command": "simworld experiments t", "wall_s": 140.0, "passed": False, "rows": rows}
    text = render_markdown(json.loads(json.dumps(doc)), "", {})
    assert "### Hostile peer: what each attack changed" in text
    assert p0["max_outside_m_fault_free"] == pytest.approx(-1.89)  # 2 m from x = 0, r 0.11 m
    assert p0["min_gap_m_fault_free"] == pytest.approx(np.hypot(3.0, 0.4) - 0.22, abs=1e-4)
    assert "| radius | 8.0-11.5 | 100 | radius 40 | - | 0.10-0.60 (0.60) | 1.050 (0.217) | " \
        "+2.800 (+2.807) | -1.900 (-1.890) | 0.17 / 0.17 |" in text
    assert "| odd_keys | 11.5-15.0 | 100 | duplicate_id 12 |" in text
    assert "| hostile peer (paper-15): 0 crashes | 0 crashes over 1 runs | met |" in text
    assert "not counted: odd_keys (hm-50-s0)" in text
    assert "| `hostile` | from the world's true poses" in text
