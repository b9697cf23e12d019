"""Run outputs: settling times and ratios (pure), summary, time series, figures, MCAP, CLI."""

from __future__ import annotations

import io
import json
import math
import re

import numpy as np
import pytest

from simworld.cli import main
from simworld.outputs.report.docs import RESULTS_BEGIN, RESULTS_END, splice_results_section
from simworld.outputs.report.progress import Progress, progress_text
from simworld.outputs.report.ratios import (
    first_over_others,
    neutral_ratio,
    paper_first_over_others,
    region_ratios_from_areas,
)
from simworld.outputs.report.settling import (
    ESTIMATE_BAND,
    delta_disagreement,
    estimate_error,
    position_band,
    settling_time,
    settling_times,
    weights_band,
)
from simworld.outputs.report.tables import region_ratio_table, settling_table
from simworld.outputs.report.timeseries import frame_cells, frames_flat
from simworld.run import load, run, with_sensing

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
PNG_END = b"IEND\xaeB`\x82"  # the last chunk of a complete PNG
FIGURES = ("fig4_position_error.png", "fig5_cost.png", "fig6_estimation_error.png",
           "fig7_delta.png", "fig8_weights.png", "fig9_trajectories.png",
           "fig16_final_cells.png")
SERIES = ("t", "poses", "points", "targets", "k_hat", "weights", "deltas", "areas", "masses",
          "position_error", "cost", "commands")


# ---------------------------------------------------------------------------------------------
# Pure functions


def test_settling_time_is_the_first_sample_after_the_last_exit():
    t = np.arange(6) * 0.5
    e = np.array([1.0, 0.5, 0.01, 0.3, 0.01, 0.0])
    assert settling_time(t, e, 0.1) == 2.0          # leaves again at t = 1.5, back at 2.0
    assert settling_time(t, e, 2.0) == 0.0          # always inside
    assert settling_time(t, np.append(e[:-1], 0.2), 0.1) is None   # ends outside
    assert settling_time(t, e, 0.3) == 1.0          # the band is inclusive


def test_settling_time_needs_every_component_and_treats_nan_as_outside():
    t = np.arange(4.0)
    e = np.zeros((4, 2, 2))
    e[2, 1, 0] = 1.0
    assert settling_time(t, e, 0.5) == 3.0
    e[2, 1, 0] = np.nan
    assert settling_time(t, e, 0.5) == 3.0
    with pytest.raises(ValueError):
        settling_time(t, np.zeros(3), 0.1)


def test_bands_and_errors():
    k_hat = np.array([[[1.1, 0.45]], [[1.0, 0.5]]])
    err = estimate_error(k_hat, np.array([[1.0, 0.5]]))
    assert np.allclose(err, [[[0.1, 0.1]], [[0.0, 0.0]]])
    pe = np.array([[4.0, 1.0], [0.0, 0.0]])
    assert position_band(pe, np.array([0.1, 0.1])) == pytest.approx(0.08)   # 2 % of 4 m
    assert position_band(pe / 100, np.array([0.1, 0.2])) == pytest.approx(0.1)  # 0.5 r_max
    assert position_band(pe / 100, np.zeros(2)) == pytest.approx(0.01)      # absolute floor
    d = np.array([[0.0, 0.0], [1.0, -1.0], [0.1, 0.0]])
    assert np.allclose(delta_disagreement(d), [0.0, 2.0, 0.1])
    assert weights_band(d) == pytest.approx(0.04)
    assert weights_band(d * 1e-6) == pytest.approx(1e-3)


def test_settling_times_of_a_synthetic_run():
    t = np.arange(101) * 0.1
    decay = np.exp(-t)[:, None]
    k = np.array([[0.5, 0.5], [1.0, 1.0]])
    k_hat = k * (1 + 2 * decay[:, :, None])                       # relative error 2 exp(-t)
    pe = np.column_stack([5 * np.exp(-t), 4 * np.exp(-t)])         # band 0.1 m
    deltas = np.column_stack([np.exp(-t) * t, -np.exp(-t) * t])    # peak 2 / e at t = 1
    st = settling_times(t, pe, np.array([0.1, 0.1]), k_hat, k, deltas)
    assert st.estimate == pytest.approx(math.ceil(10 * math.log(2 / ESTIMATE_BAND)) / 10)
    assert st.position == pytest.approx(math.ceil(10 * math.log(5 / 0.1)) / 10)
    assert st.position_band_m == pytest.approx(0.1)
    assert st.weights_band_m2 == pytest.approx(0.02 * 2 / math.e, rel=1e-3)
    assert st.weights is not None and 5.0 < st.weights < 7.0


def test_ratios_and_the_paper_values():
    r = region_ratios_from_areas(np.array([1.0, 2.0, 4.0]), 10.0)
    assert np.allclose(r, [0.1, 0.2, 0.4])
    assert neutral_ratio(np.array([1.0, 2.0, 4.0]), 10.0) == pytest.approx(0.3)
    assert neutral_ratio(np.array([6.0, 6.0]), 10.0) == 0.0
    assert first_over_others(r) == pytest.approx(0.1 / 0.3)
    assert math.isnan(first_over_others(np.array([0.5])))
    assert paper_first_over_others("paper-15") == pytest.approx(0.58, abs=0.005)
    assert paper_first_over_others("turtlebot-2") == pytest.approx(0.195 / 0.6484)
    assert paper_first_over_others("hotspot-15") is None
    with pytest.raises(ValueError):
        region_ratios_from_areas(np.ones(2), 0.0)


def test_frames_round_trip_through_the_flat_arrays():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    frames = {4: [square, None], 0: [None, square[:2]]}
    steps, offsets, points = frames_flat(frames, 2)
    assert steps.tolist() == [0, 4]
    arrays = {"frame_offsets": offsets, "frame_points": points}
    first, second = frame_cells(arrays, 0), frame_cells(arrays, 1)
    assert len(first[0]) == 0 and np.array_equal(first[1], square[:2])
    assert np.array_equal(second[0], square) and len(second[1]) == 0
    with pytest.raises(ValueError):
        frames_flat({0: [square]}, 2)


def test_tables_and_the_docs_section():
    summary = {"scenario": "turtlebot-2", "neutral_region_ratio": 0.1,
               "agents": [{"id": 1, "true_gain": [0.9, 0.9], "k_hat": [0.9, 0.9],
                           "weight": -0.07, "region_ratio": 0.4},
                          {"id": 2, "true_gain": [1.0, 1.0], "k_hat": [1.0, 1.0],
                           "weight": 0.07, "region_ratio": 0.5}]}
    table = region_ratio_table(summary)
    assert "0.1950" in table and "0.6484" in table and table.count("\n") == 4
    runs = {k: {"settling_time_s": {"position": 1.0, "estimate": e, "weights": None},
                "final_cost": 1.0, "neutral_region_ratio": 0.1,
                "robot1_ratio_over_others": {"value": 0.5}} for k, e in (("hnn", 0.3), ("base", None))}
    text = settling_table(runs)
    assert "| estimate | 0.30 | not settled |" in text and "| weights | not settled |" in text
    doc = f"head\n{RESULTS_BEGIN}\nold\n{RESULTS_END}\ntail\n"
    assert splice_results_section(doc, "NEW") == "head\nNEW\ntail\n"
    with pytest.raises(ValueError):
        splice_results_section("no markers", "NEW")


def test_progress_prints_only_a_final_line_off_a_terminal():
    out = io.StringIO()
    bar = Progress("run", out)
    for k in range(11):
        bar(k, 10)
    assert out.getvalue() == ""
    bar.close(5.0)
    lines = out.getvalue().splitlines()
    assert len(lines) == 1 and lines[0].startswith("run: 10 steps (5 s simulated)")
    assert "50%" in progress_text("x", 5, 10, 1.0) and "eta 1 s" in progress_text("x", 5, 10, 1.0)


# ---------------------------------------------------------------------------------------------
# A short turtlebot-2 run with every output, in the paper's setting (its HNN on the executed
# twists: --sensing ideal --estimator hnn)


@pytest.fixture(scope="module")
def turtlebot_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("turtlebot")
    return run(with_sensing(load("turtlebot-2"), "ideal"), "hnn", 5.0, out, progress=False)


def test_summary_keys_types_and_values(turtlebot_run):
    res = turtlebot_run
    s = json.loads((res.out_dir / "summary.json").read_text())
    assert s["scenario"] == "turtlebot-2" and s["estimator"] == "hnn" and s["seed"] == 2
    assert s["sensing"] == {"preset": "ideal"}
    assert s["sim_time_s"] == pytest.approx(5.0) and s["wall_time_s"] > 0
    assert set(s["settling_time_s"]) == {"position", "estimate", "weights"}
    # The HNN finds both gains within 2 % in well under a second (docs/estimation-and-control.md).
    assert 0.0 < s["settling_time_s"]["estimate"] < 1.0
    assert isinstance(s["final_cost"], float) and s["final_cost"] < s["initial_cost"]
    assert 0.0 < s["neutral_region_ratio"] < 1.0
    r1 = s["robot1_ratio_over_others"]
    assert r1["agent_id"] == 1 and r1["paper"] == pytest.approx(0.30, abs=0.005)
    assert set(s["diagnostics"]) >= {"empty_cell", "fallback", "saturated"}
    rec = res.recording
    assert [a["id"] for a in s["agents"]] == [1, 2]
    keys = {"id", "true_gain", "k_hat", "weight", "delta", "position", "radius", "region_ratio",
            "position_error"}
    for i, a in enumerate(s["agents"]):
        assert keys <= set(a)
        assert a["true_gain"] == pytest.approx(rec.true_gain[i].tolist())
        assert a["k_hat"] == pytest.approx(rec.k_hat[-1, i].tolist())
        assert a["position"] == pytest.approx(rec.points[-1, i].tolist())
        assert a["region_ratio"] == pytest.approx(rec.areas[-1, i] / 4.0)
        assert a["position_error"] == pytest.approx(
            float(np.hypot(*(rec.targets[-1, i] - rec.points[-1, i]))))
        assert a["radius"] == pytest.approx(0.1)
    assert s["agents"][0]["true_gain"] == pytest.approx([0.9, 0.9])
    assert r1["value"] == pytest.approx(s["agents"][0]["region_ratio"] / s["agents"][1]["region_ratio"])


def test_timeseries_arrays_and_shapes(turtlebot_run):
    rec = turtlebot_run.recording
    with np.load(turtlebot_run.out_dir / "timeseries.npz") as z:
        T, n = 51, 2
        for name in SERIES:
            assert name in z.files, name
            assert np.array_equal(z[name], getattr(rec, name)), name
        assert z["poses"].shape == (T, n, 3) and z["k_hat"].shape == (T, n, 2)
        assert z["weights"].shape == (T, n) and z["cost"].shape == (T,)
        assert z["ids"].tolist() == [1, 2] and z["true_gain"].shape == (n, 2)
        assert z["frame_offsets"].shape == (len(rec.frames), n + 1)
        assert z["frame_steps"].tolist() == sorted(rec.frames)
        arrays = {k: z[k] for k in ("frame_offsets", "frame_points")}
        for f, k in enumerate(sorted(rec.frames)):
            for got, want in zip(frame_cells(arrays, f), rec.frames[k]):
                assert np.array_equal(got, np.empty((0, 2)) if want is None else want)


def test_figures_and_ratio_table_are_written(turtlebot_run):
    for name in FIGURES:
        path = turtlebot_run.out_dir / name
        data = path.read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 5000, name
    md = (turtlebot_run.out_dir / "region_ratios.md").read_text()
    assert "0.1950" in md and "paper: 0.30" in md


def test_mcap_reads_back_with_the_expected_topics(turtlebot_run):
    from mcap.reader import make_reader

    rec = turtlebot_run.recording
    with open(turtlebot_run.out_dir / "run.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        counts = summary.statistics.channel_message_counts
        by_topic = {c.topic: (summary.schemas[c.schema_id].name, counts[c.id])
                    for c in summary.channels.values()}
        steps = len(rec.t)
        assert by_topic == {
            "/workspace": ("foxglove.SceneUpdate", 1),
            "/robots": ("foxglove.SceneUpdate", steps),
            "/uncertainty": ("foxglove.SceneUpdate", steps),
            "/centroids": ("foxglove.SceneUpdate", steps),
            "/cells": ("foxglove.SceneUpdate", len(rec.frames)),
            "/metrics": ("simworld.Metrics", steps),
            "/tf": ("foxglove.FrameTransforms", steps),
            "/log": ("foxglove.Log", by_topic["/log"][1]),
        }
        assert by_topic["/log"][1] >= 2  # the run's start and end
        metrics = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/metrics"])]
    assert [m["t"] for m in metrics] == pytest.approx(rec.t.tolist())
    assert metrics[-1]["agents"][1]["weight"] == pytest.approx(rec.weights[-1, 1])
    assert [a["id"] for a in metrics[0]["agents"]] == [1, 2]


# ---------------------------------------------------------------------------------------------
# Command line


def _status(argv: list[str]) -> int:
    """Exit status of ``simworld argv`` (argparse errors exit through SystemExit)."""
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code)


def test_cli_run_paper_15(tmp_path, capsys):
    """The defaults: our estimator (wls) on the Kobuki's measurements, paper-15's [sensing]."""
    out = tmp_path / "p15"
    assert main(["run", "paper-15", "--duration", "2", "--out", str(out), "--no-mcap"]) == 0
    captured = capsys.readouterr()
    text = captured.out
    # stderr is not a terminal here: no progress bar, one final line.
    assert captured.err.startswith("paper-15 wls: 40 steps (2 s simulated) in ")
    assert len(captured.err.splitlines()) == 1
    assert "paper-15 (wls)" in text and "settling:" in text and "(paper 0.58)" in text
    s = json.loads((out / "summary.json").read_text())
    assert s["estimator"] == "wls" and s["sensing"]["preset"] == "kobuki"
    assert [a["id"] for a in s["agents"]] == list(range(1, 16))
    assert s["n_steps"] == 40 and not (out / "run.mcap").exists()
    assert "0.0349" in (out / "region_ratios.md").read_text()


def test_cli_run_in_the_papers_setting_is_the_explicit_one(tmp_path, capsys):
    """--sensing ideal --estimator hnn gives what the library gives for the paper's setting,
    to the last bit (the figures of docs/results.md are made so)."""
    out = tmp_path / "paper"
    assert main(["run", "turtlebot-2", "--sensing", "ideal", "--estimator", "hnn", "--duration",
                 "2", "--out", str(out), "--no-mcap", "--quiet"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["estimator"] == "hnn" and s["sensing"] == {"preset": "ideal"}
    ref = run(with_sensing(load("turtlebot-2"), "ideal"), "hnn", 2.0, tmp_path / "ref",
              progress=False, mcap=False).recording
    with np.load(out / "timeseries.npz") as z:
        for name in ("poses", "points", "k_hat", "weights", "areas", "cost", "commands"):
            assert np.array_equal(z[name], getattr(ref, name)), name


def test_cli_compare_prints_both(tmp_path, capsys):
    out = tmp_path / "cmp"
    assert main(["compare", "turtlebot-2", "--sensing", "ideal", "--duration", "3", "--out",
                 str(out), "--quiet", "--no-mcap"]) == 0
    text = capsys.readouterr().out
    assert "| settling time (s) | hnn | base |" in text
    for row in ("position", "estimate", "weights"):
        assert f"| {row} |" in text
    hnn = json.loads((out / "hnn" / "summary.json").read_text())
    base = json.loads((out / "base" / "summary.json").read_text())
    assert hnn["estimator"] == "hnn" and base["estimator"] == "base"
    assert hnn["seed"] == base["seed"]
    assert hnn["sensing"] == base["sensing"] == {"preset": "ideal"}
    # Same seed and start: the first step's measurements agree, the estimators differ after.
    with np.load(out / "hnn" / "timeseries.npz") as a, np.load(out / "base" / "timeseries.npz") as b:
        assert np.array_equal(a["points"][0], b["points"][0])
        assert not np.array_equal(a["k_hat"][-1], b["k_hat"][-1])


def test_cli_report_replaces_only_the_marked_section(tmp_path, capsys):
    doc = tmp_path / "results.md"
    doc.write_text(f"# Title\n\nkept text\n\n{RESULTS_BEGIN}\nplaceholder\n{RESULTS_END}\n\nafter\n")
    assert main(["report", "turtlebot-2", "--sensing", "ideal", "--docs", str(doc), "--duration",
                 "2", "--out", str(tmp_path / "rep"), "--quiet", "--no-mcap"]) == 0
    text = doc.read_text()
    assert text.startswith("# Title\n\nkept text\n\n" + RESULTS_BEGIN) and text.endswith(RESULTS_END + "\n\nafter\n")
    assert "placeholder" not in text and "### turtlebot-2" in text
    assert "| settling time (s) | hnn | base |" in text and "0.6484" in text
    assert "simworld report turtlebot-2 --sensing ideal --docs" in text
    assert "weight law 'paper', sensing 'ideal'; wall time" in text
    base = json.loads((tmp_path / "rep" / "turtlebot-2" / "base" / "summary.json").read_text())
    assert base["sensing"] == {"preset": "ideal"}


@pytest.mark.parametrize("argv, fragment", [
    (["run", "no-such-scenario"], "no bundled scenario named 'no-such-scenario'"),
    (["run", "missing/file.toml"], "scenario file not found"),
    (["run", "turtlebot-2", "--estimator", "magic"], "invalid choice: 'magic'"),
    (["run", "turtlebot-2", "--duration", "-1"], "--duration must be a positive number"),
    (["compare", "turtlebot-2", "--duration", "nan"], "--duration must be a positive number"),
    (["compare", "turtlebot-2", "--sensing", "ideal", "--sensing", "kobuki"],
     "--sensing: one preset without --seeds"),
    (["run"], "required: scenario"),
    (["frobnicate"], "invalid choice: 'frobnicate'"),
])
def test_cli_errors_are_one_line_with_status_2(argv, fragment, capsys):
    assert _status(argv) == 2
    err = capsys.readouterr().err
    assert fragment in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_cli_rejects_a_bad_scenario_file_and_a_document_without_markers(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n')
    assert _status(["run", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "duration_s: missing required key" in err and len(err.strip().splitlines()) == 1
    doc = tmp_path / "plain.md"
    doc.write_text("no markers here\n")
    assert _status(["report", "turtlebot-2", "--docs", str(doc), "--quiet"]) == 2
    assert "no <!-- BEGIN GENERATED RESULTS" in capsys.readouterr().err
    assert doc.read_text() == "no markers here\n"


# ---------------------------------------------------------------------------------------------
# Killed writers (issue 18): every file is written whole or not at all, summary.json last

_DIE_WHILE_WRITING = """
import os, pickle, sys
from pathlib import Path
from simworld.outputs.report import files

rec = pickle.loads(Path(sys.argv[1]).read_bytes())
target = sys.argv[3]
real = os.replace

def replace(src, dst):  # the writer of ``target`` dies with its file half written
    if Path(dst).name == target:
        data = Path(src).read_bytes()
        Path(src).write_bytes(data[: len(data) // 2])
        os._exit(9)
    real(src, dst)

os.replace = replace
files.write_run_outputs(rec, sys.argv[2], mcap=True)
"""


@pytest.mark.parametrize("dies_in", [
    "timeseries.npz", pytest.param("fig7_delta.png", marks=pytest.mark.slow),  # as the others
    "run.mcap", "summary.json"])
def test_a_writer_killed_mid_write_leaves_complete_files_or_none(turtlebot_run, tmp_path,
                                                                   dies_in):
    import pickle
    import subprocess
    import sys

    from simworld.outputs.report.files import (
        OUTPUT_FILES,
        PARTIAL_MARK,
        IncompleteRunError,
        read_summary,
    )

    rec_file = tmp_path / "rec.pickle"
    rec_file.write_bytes(pickle.dumps(turtlebot_run.recording))
    out = tmp_path / "out"
    p = subprocess.run([sys.executable, "-c", _DIE_WHILE_WRITING, str(rec_file), str(out),
                        dies_in], capture_output=True, text=True, timeout=300)
    assert p.returncode == 9, p.stderr
    written = {name for name in OUTPUT_FILES if (out / name).exists()}
    assert dies_in not in written and "summary.json" not in written
    stem, suffix = dies_in.rsplit(".", 1)
    (partial,) = out.glob(f".*{PARTIAL_MARK}*")  # the dead writer's file, hidden, half written
    assert re.fullmatch(rf"\.{stem}{PARTIAL_MARK}\d+\.{suffix}", partial.name), partial.name
    # What is there is whole: the arrays load, every figure is a complete PNG.
    if "timeseries.npz" in written:
        with np.load(out / "timeseries.npz") as z:
            assert np.array_equal(z["t"], turtlebot_run.recording.t)
    for name in written & set(FIGURES):
        data = (out / name).read_bytes()
        assert data.startswith(PNG_MAGIC) and data.endswith(PNG_END), name
    with pytest.raises(IncompleteRunError, match="no summary.json"):
        read_summary(out)
    assert _status(["summary", str(out)]) == 1
    # The next run in the folder removes the partial file and the previous outputs first.
    from simworld.outputs.report.files import write_run_outputs

    write_run_outputs(turtlebot_run.recording, out, mcap=False)
    assert not list(out.glob(f".*{PARTIAL_MARK}*")) and not (out / "run.mcap").exists()
    assert read_summary(out, require_complete=True)["complete"] is True


def test_the_summary_reader_names_what_is_missing(turtlebot_run, tmp_path, capsys):
    from simworld.outputs.report.files import IncompleteRunError, read_summary
    from simworld.outputs.report.summary import SUMMARY_KEYS, completeness, summary_gaps

    full = json.loads((turtlebot_run.out_dir / "summary.json").read_text())
    assert tuple(full) == SUMMARY_KEYS and summary_gaps(full) == [] and full["complete"]
    assert _status(["summary", str(turtlebot_run.out_dir)]) == 0
    assert "turtlebot-2 (hnn)" in capsys.readouterr().out
    d = tmp_path / "cut"
    d.mkdir()
    # A summary without some sections (as the world used to leave one), and no marks.
    partial = {k: v for k, v in full.items() if k not in ("agents", "final_cost", "complete",
                                                          "cut_short", "missing")}
    (d / "summary.json").write_text(json.dumps(partial))
    with pytest.raises(IncompleteRunError, match="the summary has no final_cost, agents"):
        read_summary(d, require_complete=True)
    assert read_summary(d)["scenario"] == "turtlebot-2"  # readable when not asked for more
    assert _status(["summary", str(d)]) == 1
    assert "the run was cut short: the summary has no final_cost, agents" in \
        capsys.readouterr().err
    # A run marked as cut short says why and what it did not write.
    marked = dict(full, **completeness("stopped at scenario time 2.00 s of 5 s", ["figures"]))
    (d / "summary.json").write_text(json.dumps(marked))
    assert summary_gaps(marked) == ["stopped at scenario time 2.00 s of 5 s",
                                    "not written: figures"]
    with pytest.raises(IncompleteRunError, match="stopped at scenario time 2.00 s of 5 s; "
                                                 "not written: figures"):
        read_summary(d / "summary.json", require_complete=True)
    # A truncated file (a writer without the atomic rename) is not a KeyError either.
    (d / "summary.json").write_text(json.dumps(full)[:100])
    with pytest.raises(IncompleteRunError, match="not a readable summary"):
        read_summary(d)
