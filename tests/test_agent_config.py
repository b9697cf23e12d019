"""Agent config files and key expressions: valid ones load, broken ones name the key."""

import pytest

from swarm import keys
from swarm.config import ConfigError, load_agent_config, parse_agent_config

GOOD = {"fleet": "lab", "robot": 3, "scenario": "paper-15",
        "timeouts": {"neighbour_s": 2.0, "pose_s": 0.3},
        "zenoh": {"listen": ["tcp/127.0.0.1:7501"], "connect": ["tcp/127.0.0.1:7500"],
                  "lease_ms": 1500}}


def test_good_config_and_id_override():
    cfg = parse_agent_config(GOOD)
    assert (cfg.fleet, cfg.robot, cfg.neighbour_timeout_s, cfg.pose_timeout_s) == \
        ("lab", 3, 2.0, 0.3)
    assert cfg.zenoh.connect == ("tcp/127.0.0.1:7500",) and cfg.zenoh.lease_ms == 1500
    assert parse_agent_config(GOOD, robot=7).robot == 7


@pytest.mark.parametrize("change, key", [
    ({"fleet": "bad name"}, "fleet"),
    ({"robot": -1}, "robot"),
    ({"robot": "3"}, "robot"),
    ({"scenario": ""}, "scenario"),
    ({"estimator": "oracle"}, "estimator"),
    ({"weight_law": "magic"}, "weight_law"),
    ({"colour": "red"}, "colour"),
    ({"time_scale": 0}, "time_scale"),
    ({"control_hz": float("nan")}, "control_hz"),
    ({"timeouts": {"pose_s": -1}}, "timeouts.pose_s"),
    ({"timeouts": {"later": 1}}, "timeouts.later"),
    ({"zenoh": {"mode": "satellite"}}, "zenoh.mode"),
    ({"zenoh": {"listen": "tcp/127.0.0.1:1"}}, "zenoh.listen"),
    ({"zenoh": {"lease_ms": 1.5}}, "zenoh.lease_ms"),
    ({"zenoh": {"multicast": "yes"}}, "zenoh.multicast"),
    ({"start_time": 5.0, "start_file": "x"}, "start_file"),
    ({"tick_phase": 1.0}, "tick_phase"),
    ({"tick_phase": -0.1}, "tick_phase"),
    ({"tick_phase": "half"}, "tick_phase"),
])
def test_bad_values_name_their_key(change, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        parse_agent_config({**GOOD, **change})


def test_missing_scenario_and_file_errors(tmp_path):
    with pytest.raises(ConfigError, match="scenario: missing"):
        parse_agent_config({"fleet": "lab", "robot": 1})
    with pytest.raises(ConfigError, match="no such config file"):
        load_agent_config(tmp_path / "none.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("fleet = [unclosed")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_agent_config(bad)


def test_relative_paths_resolve_against_the_config_folder(tmp_path):
    f = tmp_path / "agent.toml"
    f.write_text('fleet = "lab"\nrobot = 1\nscenario = "mission.toml"\n'
                 '[zenoh]\nconfig_file = "zenoh.json5"\n')
    cfg = load_agent_config(f)
    assert cfg.scenario_ref() == str(tmp_path / "mission.toml")
    assert cfg.zenoh.config_file == str(tmp_path / "zenoh.json5")


def test_key_layout_round_trips():
    assert keys.topic("lab", 3, "state") == "swarm/lab/3/state"
    assert keys.parse("swarm/lab/3/state") == ("lab", 3, "state")
    assert keys.parse("swarm/lab/3/alive/agent") == ("lab", 3, "alive/agent")
    assert keys.every("lab", "cmd") == "swarm/lab/*/cmd"
    for bad in ("swarm/lab/03/state", "swarm/lab/x/state", "other/lab/3/state",
                "swarm/lab/3/teleport", "swarm/la b/3/state", "swarm/lab/3"):
        assert keys.parse(bad) is None
    with pytest.raises(ValueError):
        keys.topic("lab", 3, "teleport")


def test_config_knows_every_estimator_without_importing_them():
    import subprocess
    import sys

    from swarm.config import ESTIMATOR_NAMES as listed
    from swarm.estimation.registry import ESTIMATOR_NAMES

    assert set(listed) == set(ESTIMATOR_NAMES)
    code = "import sys, swarm.config; print('numba' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "False", out.stderr


def test_tick_phases_spread_robots_over_the_period():
    from swarm.runtime import ScenarioClock, tick_phase

    assert parse_agent_config({**GOOD, "tick_phase": 0.25}).tick_phase == 0.25
    assert parse_agent_config(GOOD).tick_phase is None
    assert tick_phase(4, 0.25) == 0.25
    phases = sorted(tick_phase(i, None) for i in range(1, 16))
    assert all(0.0 <= p < 1.0 for p in phases)
    gaps = [b - a for a, b in zip(phases, phases[1:])] + [1.0 + phases[0] - phases[-1]]
    assert min(gaps) > 0.25 / 15  # no two of 15 robots within a quarter of an even share
    clock = ScenarioClock(start_wall=1000.0, scale=2.0, mono0=50.0, wall0=1001.0)
    for t in (0.0, 3.0, 7.5):  # mono_of inverts now(): scenario t, 2 s per wall second
        assert clock.wall_of(t) - 1000.0 == pytest.approx(clock.mono_of(t) - 49.0)


def test_the_guards_radius_bound_is_never_below_what_the_node_accepts():
    from swarm.runtime import build_agent

    small, _ = build_agent(parse_agent_config({"robot": 3, "fleet": "lab", "scenario": "paper-15"}))
    large, _ = build_agent(parse_agent_config({"robot": 3, "fleet": "lab", "scenario": "paper-15",
                                               "r_max": 2.5}))
    assert small.params.r_max == 1.0 and large.params.r_max == 2.5


# The robot's room in its agent config: [workspace] over the scenario's (issue 16, item 6).
TABLE = [[1.0, 4.0], [3.0, 4.0], [3.0, 6.0], [1.0, 6.0]]


@pytest.mark.parametrize("workspace, key", [
    ({"walls": []}, "workspace.walls"),
    ({"polygon": [[0, 0], [1, 0]]}, "workspace.polygon"),
    ({"polygon": [[0, 0], [1, 0], [1, 1]], "map": "m.yaml"}, "workspace.map"),
    ({"map": ""}, "workspace.map"),
    ({"map": 3}, "workspace.map"),
    ({"obstacles": [{"polygon": [[0, 0], [1, 0]]}]}, r"workspace.obstacles\[0\].polygon"),
    ({"obstacles": [{"polygon": TABLE}, {"polygon": [[0, 0], [1, 1], [1, 0], [0, 1]]}]},
     r"workspace.obstacles\[1\].polygon"),
    ({"obstacles": [{"polygon": [[0, 0], [1, float("nan")], [1, 1]]}]},
     r"workspace.obstacles\[0\].polygon\[1\]"),
    ({"obstacles": [{"shape": TABLE}]}, r"workspace.obstacles\[0\].shape"),
    ({"cells": "voronoi"}, "workspace.cells"),
])
def test_bad_workspace_values_name_their_key(workspace, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.") if "\\" not in key else key):
        parse_agent_config({**GOOD, "workspace": workspace})


def test_config_obstacles_and_map_replace_the_scenarios(tmp_path):
    from swarm.geometry import Workspace
    from swarm.mission.occupancy import load_map
    from swarm.mission.scenario import resolve_scenario
    from swarm.runtime import build_agent

    f = tmp_path / "agent.toml"
    f.write_text('fleet = "lab"\nrobot = 3\nscenario = "paper-15"\n'
                 f'[[workspace.obstacles]]\npolygon = {TABLE}\n')
    agent, sc = build_agent(load_agent_config(f))
    ws = agent.ws
    assert isinstance(ws, Workspace) and ws.has_obstacles and len(ws.obstacles) == 1
    assert ws.obstacles[0].area == pytest.approx(4.0)
    assert not ws.contains([2.0, 5.0]) and ws.contains([5.0, 5.0])
    assert sc.cells == "geodesic" and agent._room is not None

    # A map relative to the config file: S becomes the map's rectangle, its walls obstacles.
    lab = resolve_scenario("lab-map").parent / "maps"
    (tmp_path / "maps").mkdir()
    for name in ("lab.yaml", "lab.pgm"):
        (tmp_path / "maps" / name).write_bytes((lab / name).read_bytes())
    g = tmp_path / "robot.toml"
    g.write_text('fleet = "lab"\nrobot = 1\nscenario = "lab-map"\n'
                 '[workspace]\nmap = "maps/lab.yaml"\ncells = "clipped"\n')
    cfg = load_agent_config(g)
    assert cfg.workspace is not None and cfg.workspace["map"] == str(tmp_path / "maps/lab.yaml")
    agent, sc = build_agent(cfg)
    expect = load_map(lab / "lab.yaml")
    assert sc.cells == "clipped" and sc.map is not None
    assert sc.map.blocked.tolist() == expect.blocked.tolist()
    assert agent.ws.free_polygon.area == pytest.approx(
        Workspace(expect.extent(), expect.obstacles()).free_polygon.area)

    # A broken map fails when the config loads, naming the key and the map's file.
    (tmp_path / "maps" / "lab.pgm").unlink()
    with pytest.raises(ConfigError, match=r"robot\.toml: workspace\.map: .*lab\.yaml: image: "
                                          r"image file not found"):
        load_agent_config(g)


def test_config_obstacle_over_a_robots_start_is_refused_at_build(tmp_path):
    from swarm.runtime import build_agent

    # paper-15's robot 1 starts near (0.5, 0.5): a table there cannot be.
    f = tmp_path / "agent.toml"
    f.write_text('fleet = "lab"\nrobot = 3\nscenario = "paper-15"\n'
                 '[[workspace.obstacles]]\npolygon = [[0, 0], [1, 0], [1, 1], [0, 1]]\n')
    with pytest.raises(ValueError, match=r"robots\[0\]\.pose: body overlaps an obstacle"):
        build_agent(load_agent_config(f))


def test_the_default_estimator_is_ours_with_the_scenarios_drive_model():
    """wls (swarm.config.DEFAULT_ESTIMATOR) where none is named; on paper-15, whose [sensing]
    is the kobuki preset, with the lag fit of its drive model; hnn when asked for."""
    from swarm.config import DEFAULT_ESTIMATOR
    from swarm.runtime import build_agent

    cfg = parse_agent_config(GOOD)
    assert cfg.estimator == DEFAULT_ESTIMATOR == "wls"
    agent, _ = build_agent(cfg)
    assert agent.params.estimator == "wls" and agent.params.estimator_params["lag_s"] > 0
    paper = parse_agent_config({**GOOD, "estimator": "hnn"})
    assert paper.estimator == "hnn" and build_agent(paper)[0].params.estimator == "hnn"


def test_one_constant_decides_every_default_estimator():
    """Every function, parameter object and command line that picks an estimator picks
    DEFAULT_ESTIMATOR."""
    import dataclasses
    import inspect

    from simworld import api, coverage_env, lockstep, run, stepping
    from simworld.cli import build_parser as simworld_parser
    from simworld.experiments.lockstep_task import LockstepRun
    from simworld.fleet.launcher import Fleet
    from simworld.process.recorder import FleetRecorder
    from simworld.process.server import ServeOptions
    from swarm.agent import AgentParams
    from swarm.cli import build_parser as swarm_parser
    from swarm.config import DEFAULT_ESTIMATOR, AgentConfig
    from swarm.mission.build import agent_params_of

    for f in (lockstep.run_lockstep, stepping.LockstepStepper, api.run, api.stepper, run.run,
              Fleet, FleetRecorder, coverage_env.CoverageEnv, agent_params_of):
        assert inspect.signature(f).parameters["estimator"].default == DEFAULT_ESTIMATOR, f
    for cls in (AgentParams, AgentConfig, LockstepRun, ServeOptions):
        field = {x.name: x for x in dataclasses.fields(cls)}["estimator"]
        assert field.default == DEFAULT_ESTIMATOR, cls
    for parser, commands in ((simworld_parser(), ("run", "serve", "fleet")),
                             (swarm_parser(), ("demo",))):
        sub = next(a for a in parser._actions if a.dest == "command").choices
        for name in commands:
            flag = next(a for a in sub[name]._actions if a.dest == "estimator")
            assert flag.default == DEFAULT_ESTIMATOR, name
