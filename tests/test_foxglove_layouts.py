"""What the Foxglove recordings and the ROS tools get beside the scene: ``/log`` (foxglove.Log:
the run, its faults, its diagnostics, rejections) and ``/tf`` (a FrameTransform per robot) in
the MCAP replay, and the shipped Foxglove layout and RViz config, which must name the topics
the recordings and ``swarm view --ros2`` publish."""

from __future__ import annotations

import json

import pytest

from simworld.outputs.mcap import (
    LOG_TOPIC,
    SCENE_TOPICS,
    TF_TOPIC,
    fault_log,
    rejection_log,
    write_mcap,
)
from swarm.mission.scenario import load_scenario


def test_fault_and_rejection_log_entries():
    sc = load_scenario("faults-4")
    entries = fault_log(sc.faults)
    assert (6.0, "warning", "fault", "freeze of robot 2 starts for 3 s") in entries
    assert (9.0, "info", "fault", "freeze of robot 2 ends") in entries
    assert any(e[3] == "kill of robot 4 starts" and e[0] == 18.0 for e in entries)
    assert rejection_log(5.0, {"replay": 2, "size": 0}) == [
        (5.0, "warning", "rejected", "2 message(s) rejected: replay")]


def test_mcap_has_a_log_and_a_frame_per_robot(tmp_path):
    from mcap.reader import make_reader

    from simworld.lockstep import run_lockstep

    sc = load_scenario("turtlebot-2")
    rec = run_lockstep(sc, "hnn", duration_s=1.0, frame_every_s=0.5)
    path = tmp_path / "run.mcap"
    extra = fault_log(load_scenario("faults-4").faults) + rejection_log(1.0, {"replay": 3})
    counts = write_mcap(rec, path, log_entries=extra)
    assert counts[TF_TOPIC] == len(rec.t) and counts[LOG_TOPIC] == 2 + len(extra) + sum(
        1 for v in rec.diagnostics.values() if v)
    with open(path, "rb") as f:
        reader = make_reader(f)
        logs = [(m.log_time, m.data) for _, _, m in reader.iter_messages(topics=[LOG_TOPIC])]
        tf = [m.data for _, _, m in reader.iter_messages(topics=[TF_TOPIC])]
    times = [t for t, _ in logs]
    assert times == sorted(times)  # written in time order
    text = b"".join(d for _, d in logs)
    for needle in (b"turtlebot-2 with hnn: 2 robots", b"freeze of robot 2 starts",
                   b"3 message(s) rejected: replay", b"end at 1 s"):
        assert needle in text
    assert b"robot_1" in tf[0] and b"robot_2" in tf[0] and b"world" in tf[0]


def test_the_shipped_foxglove_layout_names_the_recorded_topics():
    from simworld.outputs.ros2_view import LAYOUTS

    layout = json.loads((LAYOUTS / "swarm.foxglove-layout.json").read_text())
    panels = layout["configById"]
    three_d = panels["3D!swarm"]
    assert three_d["followTf"] == "world"
    assert set(three_d["topics"]) == {*SCENE_TOPICS[:-1], TF_TOPIC}
    assert panels["RosOut!log"]["topicToRender"] == LOG_TOPIC
    plotted = [p["value"] for k, v in panels.items() if k.startswith("Plot!") for p in v["paths"]]
    assert "/metrics.cost" in plotted and "/metrics.agents[:].weight" in plotted
    # the live view's safety figures: every plotted field is one /metrics carries
    from simworld.outputs.mcap import METRICS_SCHEMA

    safety_fields = set(METRICS_SCHEMA["properties"]["safety"]["properties"])
    plotted_safety = {v.removeprefix("/metrics.safety.") for v in plotted
                      if v.startswith("/metrics.safety.")}
    assert {"min_true_distance_m", "contacts", "min_obstacle_clearance_m",
            "braked_steps"} <= plotted_safety <= safety_fields

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(panels)


def test_the_shipped_rviz_config_is_paper_15s_and_names_the_view_topics():
    yaml = pytest.importorskip("yaml")
    from simworld.outputs.ros2_view import NAMESPACES, RVIZ_CONFIG, rviz_config

    sc = load_scenario("paper-15")
    assert RVIZ_CONFIG.read_text() == rviz_config(sc.ids())
    cfg = yaml.safe_load(RVIZ_CONFIG.read_text())
    vm = cfg["Visualization Manager"]
    assert vm["Global Options"]["Fixed Frame"] == "map"
    displays = {d["Class"]: d for d in vm["Displays"]}
    markers = displays["rviz_default_plugins/MarkerArray"]
    assert markers["Topic"]["Value"] == "/swarm/markers"
    assert set(markers["Namespaces"]) == set(NAMESPACES)
    poses = [d["Topic"]["Value"] for d in vm["Displays"]
             if d["Class"] == "rviz_default_plugins/Pose"]
    assert poses == [f"/swarm/r{i}/pose" for i in sc.ids()]
    assert vm["Views"]["Current"]["Class"] == "rviz_default_plugins/TopDownOrtho"
