"""The world's running safety figures (simworld.process.safety_figures), its status on the wire
and the live view's display of it (issue 15, item 3: "the live view shows them")."""

from __future__ import annotations

import dataclasses
import os
import time
from types import SimpleNamespace

import msgpack
import numpy as np
import pytest

from simworld.outputs.report.summary import safety_section
from simworld.process.safety_figures import RunningSafety, world_values_problem
from swarm import keys, wire


def _running(rec) -> RunningSafety:
    run = RunningSafety(rec.scenario.params.r_robot, getattr(rec, "workspace", None))
    for t, p in zip(rec.t, rec.poses):
        run.update(float(t), p)
    return run


def _assert_same(run: RunningSafety, s: dict) -> None:
    v = run.values()
    assert v["min_true_distance_m"] == s["min_true_distance_m"]
    assert v["contacts"] == s["contacts"]
    assert v["contact_distance_m"] == s["contact_distance_m"]
    if "min_obstacle_clearance_m" in s:
        assert v["min_obstacle_clearance_m"] == s["min_obstacle_clearance_m"]
    else:
        assert "min_obstacle_clearance_m" not in v


def test_running_figures_equal_the_summary_on_a_recorded_room_run():
    """A short lockstep run of two-room-10: sample by sample, the running figures end equal
    (==) to summary.py's end-of-run safety section on the same recorded poses."""
    from simworld.lockstep import run_lockstep
    from swarm.mission.scenario import load_scenario

    rec = run_lockstep(load_scenario("two-room-10"), duration_s=1.0, frame_every_s=1.0)
    s = safety_section(rec)
    assert "min_obstacle_clearance_m" in s
    run = _running(rec)
    _assert_same(run, s)
    assert run.samples == len(rec.t) and run.t == float(rec.t[-1])


def test_the_world_servers_samples_give_the_summarys_figures():
    """The world process samples the recorder and its running figures together
    (``WorldServer.sample``): its status values equal build_summary's safety section of its own
    recording (room poses with a contact and a robot at the wall)."""
    from simworld.outputs.report.summary import build_summary
    from simworld.process.server import ServeOptions, WorldServer
    from swarm.mission.scenario import load_scenario
    from swarm.transport import ZenohSettings

    sc = load_scenario("two-room-10")
    server = WorldServer(sc, ServeOptions("wsf", ZenohSettings()))
    rng = np.random.default_rng(3)
    poses = sc.poses()
    n = len(poses)
    for k in range(30):
        poses = poses + np.concatenate([rng.normal(0, 0.02, (n, 2)), np.zeros((n, 1))], axis=1)
        p = poses.copy()
        if k in (10, 11):
            p[1, :2] = p[0, :2] + (0.15, 0.0)  # a contact at two samples
        server.sample(k * 0.1, p, np.zeros((n, 2)))
    s = build_summary(server.recorder.recording())["safety"]
    assert s["contacts"] == 2
    _assert_same(server.safety, s)
    key, payload = server.world_status()
    msg = wire.decode_world_status(key, payload, "wsf", time.time())
    assert msg.values == server.safety.values()


def test_running_figures_count_contacts_like_the_summary():
    """Poses with contacts, in a room and in an open workspace: the same counts and minima."""
    from swarm.mission.build import workspace_of
    from swarm.mission.scenario import load_scenario

    rng = np.random.default_rng(7)
    for name in ("two-room-10", "swap-8"):
        sc = load_scenario(name)
        n = len(sc.robots)
        poses = np.concatenate([rng.uniform(0.5, 3.0, (40, n, 2)),
                                rng.uniform(-np.pi, np.pi, (40, n, 1))], axis=2)
        poses[5:9, 1, :2] = poses[5:9, 0, :2] + 0.1  # 0.14 m apart: a contact at 4 samples
        rec = SimpleNamespace(t=np.arange(40) * 0.1, poses=poses, scenario=sc,
                              workspace=workspace_of(sc), diagnostics={})
        s = safety_section(rec)
        assert s["contacts"] >= 4
        _assert_same(_running(rec), s)


def test_one_robot_leaves_the_distance_out():
    run = RunningSafety(0.11)
    assert run.values() == {"samples": 0, "contacts": 0, "contact_distance_m": 0.22}
    run.update(0.5, np.zeros((1, 3)))
    assert "min_true_distance_m" not in run.values() and run.values()["t"] == 0.5


def test_world_values_are_checked():
    assert world_values_problem({"contacts": 3, "min_true_distance_m": 0.4}) is None
    assert world_values_problem({"contacts": -1}) is not None
    assert world_values_problem({"contacts": 1.5}) is not None
    assert world_values_problem({"min_true_distance_m": -0.1}) is not None
    assert world_values_problem({"cost": 1.0}) is not None


def _world_payload(values, role="world", t=None, seq=0) -> bytes:
    h = wire.Header(keys.WORLD_ID, time.time_ns(), seq, time.time() if t is None else t)
    return wire.encode(wire.Status(h, role, values))


def test_the_world_status_decodes_and_bad_ones_are_refused():
    fleet = "wf"
    key = keys.world_status(fleet)
    assert key == "swarm/wf/world/world_status" and keys.parse(key) is None
    msg = wire.decode_world_status(key, _world_payload({"contacts": 0}), fleet, time.time())
    assert msg.role == "world" and msg.values == {"contacts": 0}
    for bad_key, payload, reason in (
            ("swarm/other/world/world_status", _world_payload({}), "bad_key"),
            (key, _world_payload({}, role="agent"), "role"),
            (key, b"\xc1junk", "msgpack"),
            (key, _world_payload({}, t=time.time() + 1e4), "time_skew")):
        with pytest.raises(wire.WireError) as exc:
            wire.decode_world_status(bad_key, payload, fleet, time.time())
        assert exc.value.reason == reason


def _poll(live, until, timeout=10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        f = live.frame(time.time())
        if until(f):
            return f
        time.sleep(0.05)
    return live.frame(time.time())


def test_the_view_frame_carries_the_worlds_figures_over_zenoh(tmp_path):
    """A world server's status and two agents' statuses, put on a real Zenoh session: the live
    view's frame (its /metrics safety and the PNG title line) carries the world's figures and
    the agents' summed counters; malformed world statuses are rejected and counted."""
    from simworld.outputs.live import LiveState
    from simworld.process.server import ServeOptions, WorldServer
    from swarm.mission.scenario import load_scenario
    from swarm.transport import Bus, ZenohSettings, endpoints, free_ports

    fleet = f"sf{os.getpid()}"
    sc = load_scenario("turtlebot-2")
    port = free_ports(1)[0]
    world_bus = Bus.open(ZenohSettings(listen=tuple(endpoints([port])), lease_ms=1000))
    view_bus = Bus.open(ZenohSettings(connect=tuple(endpoints([port])), lease_ms=1000))
    try:
        server = WorldServer(sc, ServeOptions(fleet, ZenohSettings()))
        poses = np.array([[0.5, 0.5, 0.0], [0.8, 0.5, 0.0]])
        server.safety.update(0.1, poses)
        server.safety.update(0.2, np.array([[0.5, 0.5, 0.0], [0.7, 0.5, 0.0]]))  # contact
        live = LiveState(sc, fleet)
        live.attach(view_bus)
        epoch = time.time_ns()
        for seq in range(200):
            world_bus.put(*server.world_status())
            for rid, (filtered, braked) in zip(sc.ids(), ((5, 1), (7, 0))):
                h = wire.Header(int(rid), epoch, seq, time.time())
                world_bus.put(keys.topic(fleet, int(rid), "status"), wire.encode(
                    wire.Status(h, "agent", {"filtered": filtered, "braked": braked})))
            f = _poll(live, lambda f: f.safety.get("agents_reporting") == 2
                      and "contacts" in f.safety, timeout=0.1)
            if f.safety.get("agents_reporting") == 2 and "contacts" in f.safety:
                break
        s = f.safety
        assert s["min_true_distance_m"] == pytest.approx(0.2)
        assert s["contacts"] == 1 and s["world_t"] == pytest.approx(0.2)
        assert (s["filtered_steps"], s["braked_steps"]) == (12, 1)
        assert "min_obstacle_clearance_m" not in s  # no room
        assert f.safety_line() == "min dist 0.200 m, contacts 1, filtered 12, braked 1"
        assert live.rejected == 0

        key = keys.world_status(fleet)
        bad = [b"\xc1junk",
               _world_payload({"contacts": -3}, seq=10**6),
               _world_payload({"contacts": 0}, role="drive", seq=10**6 + 1),
               msgpack.packb({"schema": 1, "kind": "status", "id": keys.WORLD_ID})]
        for k, payload in enumerate(bad, 1):  # one at a time: an inbox keeps a key's newest
            world_bus.put(key, payload)
            f = _poll(live, lambda f, k=k: live.rejected >= k)
            assert live.rejected == k
        assert {r: n for r, n in f.rejections.items()} == {
            "world_msgpack": 1, "world_values": 1, "world_role": 1, "world_fields": 1}
        assert f.safety["contacts"] == 1  # the last good figures stay
    finally:
        view_bus.close()
        world_bus.close()


def test_a_room_view_shows_the_obstacle_clearance():
    from simworld.outputs.live import Frame

    f = Frame(t=0.0, present=np.zeros(0, bool), points=np.zeros((0, 2)),
              targets=np.zeros((0, 2)), radii=np.zeros(0), weights=np.zeros(0),
              deltas=np.zeros(0), k_hat=np.zeros((0, 2)), areas=np.zeros(0),
              costs=np.zeros(0), poses=np.zeros((0, 3)), has_pose=np.zeros(0, bool), cells=[],
              safety={"min_true_distance_m": 0.5, "contacts": 0, "filtered_steps": 3,
                      "braked_steps": 0, "min_obstacle_clearance_m": 0.042})
    assert f.safety_line().endswith("braked 0, clearance 0.042 m")
    empty = dataclasses.replace(f, safety={})
    assert empty.safety_line() == "min dist -, contacts -, filtered -, braked -"
