"""Several agents in one process on one Zenoh session (``swarm host``, ``simworld fleet
--agents-per-process``): the fleet converges as the lockstep world does, a killed host's agents
are dropped by liveliness, one agent's failing step leaves the others driving."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from netns import square_scenario
from procs import gone, wait_for

from simworld.fleet.launcher import Fleet, FleetError
from swarm import keys, wire
from swarm.config import parse_agent_config
from swarm.host import AgentHost, HostError, check_host_configs
from swarm.mission.scenario import load_scenario
from swarm.transport import (
    Bus,
    Inbox,
    Liveliness,
    SharedBus,
    ZenohSettings,
    endpoints,
    free_ports,
)

#: Six robots in 5 x 5 m (two rows of three), robot 1 at half gain, uncertainty radius 0.05 m
#: and exact localisation: the fleet and the lockstep world differ by their timing alone.
SIX = square_scenario("six-host", "Six robots in 5 x 5 m", 5.0, 6,
                      [(0.6, 0.6, 2.4, 0.5), (1.4, 0.6, -1.48, 1.0), (2.2, 0.6, 0.92, 1.0),
                       (0.6, 1.4, -2.97, 1.0), (1.4, 1.4, -0.57, 1.0), (2.2, 1.4, 1.83, 1.0)])
SIX = SIX.replace("\n[localisation]\ntau_s = 5.0\nspread = 1.0\nheading_bound_rad = 0.0\n",
                  "").replace("radius = 0.08", "radius = 0.05")
assert "[localisation]" not in SIX and "0.08" not in SIX


def _six(tmp_path: Path) -> Path:
    path = tmp_path / "six-host.toml"
    path.write_text(SIX)
    return path


def _final_h0(ts) -> float:
    from simworld.experiments.runner import coverage_series, final_value

    get = ts.__getitem__ if hasattr(ts, "files") else lambda k: getattr(ts, k)
    t, _, h0 = coverage_series({k: get(k) for k in ("t", "cost", "weights", "masses")})
    return final_value(t, h0)


def test_a_fleet_three_agents_to_a_process_converges_as_one_to_a_process_and_lockstep(tmp_path):
    """Six robots as two hosts of three agents, and as six agent processes: both reach the
    lockstep world's coverage (final cost H0 within 1 %, sorted area shares within 0.01: the
    measures that do not depend on which centroidal configuration is reached), every step
    certified, every process ended."""
    from simworld.lockstep import run_lockstep

    path = _six(tmp_path)
    sc = load_scenario(path)
    # The paper's HNN: what is compared is hosting, one process against several agents per
    # process, against lockstep. (With wls, the default, a fleet's sorted shares at 15 s were
    # 0.015 from lockstep's: wls in fleets, open under issue 13. With the drive's timeline
    # pairing, on a machine at load 11-16, the three-agent hosts' final cost H0 was 1.44 % from
    # lockstep's: still over the 1 % of this test, so it stays on hnn.)
    rec = run_lockstep(sc, "hnn", duration_s=15.0)
    h_lock = _final_h0(rec)
    share_lock = np.sort(rec.areas[-1] / rec.workspace.area)
    for k in (3, 1):
        out = tmp_path / f"k{k}"
        fleet = Fleet(sc, str(path), out, estimator="hnn", duration_s=15.0, mcap=False, figures=False,
                      agents_per_process=k, gossip="local")
        s = fleet.run()
        f = s["fleet"]
        assert f["crashes"] == 0, f["unexpected_exits"]
        assert f["processes"] == 1 + 6 // k and f["agents_per_process"] == k
        roles = sorted({c.role for c in fleet.children})
        assert roles == (["agent", "world"] if k == 1 else ["host", "world"])
        assert all(gone(c.popen.pid) for c in fleet.children), "a process was left behind"
        assert sorted(f["agents"]) == [str(i) for i in range(1, 7)]  # each its own status
        assert all(int(a["steps"]) > 100 for a in f["agents"].values())
        assert all(int(a.get("host_crashes", 0)) == 0 for a in f["agents"].values())
        assert s["uncertified_steps"] == 0
        if k == 1:  # the hosts' CPU by phase (swarm.cpu), merged; agent processes write none
            assert "host_cpu" not in f
        else:
            cpu = f["host_cpu"]
            assert (cpu["hosts"], cpu["missing"]) == (2, 0)
            assert cpu["agent_steps"] >= f["agent_steps"] > 0 and 0 < cpu["timed_steps"]
            per = cpu["ms_per_agent_step"]
            assert per["step"] > 0 and per["receive"] > 0 and per["process"] >= per["step"]
        h = _final_h0(np.load(out / "timeseries.npz"))
        share = np.sort([a["region_ratio"] for a in s["agents"]])
        assert abs(h / h_lock - 1) < 0.01, (k, h, h_lock)
        assert np.abs(share - share_lock).max() < 0.01, (k, share, share_lock)


def test_killing_a_host_process_drops_all_of_its_agents(tmp_path):
    """SIGKILL on the host of robots 1-3 mid-run: their three liveliness tokens go at once
    (the launcher's own session sees 3 of 6 agents alive within a second), and the survivors'
    cells stop listing them."""
    path = _six(tmp_path)
    sc = load_scenario(path)
    seen: dict = {}

    def progress(t, total, view) -> None:
        if "killed_at" not in seen and t >= 4.0:
            host = next(c for c in fleet.children if c.role == "host" and 1 in c.robots)
            host.faulted = True
            os.kill(host.popen.pid, signal.SIGKILL)
            seen["killed_at"], seen["pid"] = time.monotonic(), host.popen.pid
        elif "killed_at" in seen and "dropped_s" not in seen and view["alive"] == 3:
            seen["dropped_s"] = time.monotonic() - seen["killed_at"]

    fleet = Fleet(sc, str(path), tmp_path / "out", duration_s=10.0, mcap=False, figures=False,
                  agents_per_process=3, progress=progress)
    s = fleet.run()
    assert "killed_at" in seen, "the run ended before the kill"
    assert seen.get("dropped_s") is not None and seen["dropped_s"] <= 1.5, seen
    f = s["fleet"]
    assert f["crashes"] == 0, f["unexpected_exits"]  # the killed host is marked faulted
    survivors = {rid: nbs for rid, nbs in f["cell_neighbours"].items() if int(rid) > 3}
    assert len(survivors) == 3
    assert all(not {1, 2, 3} & set(nbs) for nbs in survivors.values()), survivors
    assert all(gone(c.popen.pid) for c in fleet.children)


def _host_configs(tmp_path: Path, port: int, start: float) -> list:
    path = _six(tmp_path)
    return [parse_agent_config({
        "fleet": "th", "robot": rid, "scenario": str(path), "start_time": start,
        "tick_phase": (rid - 1) / 3,
        "zenoh": {"listen": [f"tcp/127.0.0.1:{port}"], "lease_ms": 1000}}) for rid in (1, 2, 3)]


def test_an_agent_whose_step_raises_is_counted_and_the_others_go_on(tmp_path):
    """Three agents on one session against a test drive: agent 2's algorithm raises at every
    step (the node counts ``step_errors`` and stops its robot), agent 3's period raises out of
    the loop itself (the host counts ``host_crashes`` and stops its robot); agent 1 steps and
    drives all along, and each of the three kept its own token until the stop."""
    host_port, drive_port = free_ports(2)
    cfgs = _host_configs(tmp_path, host_port, time.time())
    host = AgentHost(cfgs)
    a1, a2, a3 = host.agents

    def broken_step(*args, **kwargs):
        raise RuntimeError("a bug in robot 2's step")

    def broken_period():
        raise RuntimeError("a bug in robot 3's period")

    a2.agent.step = broken_step
    a3._apply_liveliness = broken_period
    bus = SharedBus.open(cfgs[0].zenoh)
    drive = Bus.open(ZenohSettings(listen=tuple(endpoints([drive_port])),
                                   connect=tuple(endpoints([host_port])), lease_ms=1000))
    runner = threading.Thread(target=host.run, args=(bus,), daemon=True)
    try:
        cmds = {rid: Inbox() for rid in (1, 2, 3)}
        for rid, box in cmds.items():
            drive.subscribe(keys.topic("th", rid, "cmd"), box)
        live = Liveliness()
        drive.watch(keys.every_alive("th", "agent"), live)
        runner.start()
        tokens = [keys.alive("th", rid, "agent") for rid in (1, 2, 3)]
        assert wait_for(lambda: all(live.is_alive(t) for t in tokens), 20), live.alive()
        pubs = {rid: drive.publisher(keys.topic("th", rid, "pose")) for rid in (1, 2, 3)}
        got: dict[int, list] = {1: [], 2: [], 3: []}
        for seq in range(30):  # 3 s of poses at 10 Hz
            for rid, pub in pubs.items():
                pub.put(wire.encode(wire.Pose(wire.Header(rid, 7, seq, time.time()),
                                              0.6 + 0.8 * (rid - 1), 0.6, 0.0, 0.0, 0.0, 0.05,
                                              0.0)))
            for rid, box in cmds.items():
                got[rid] += [wire.decode(p, "cmd", rid) for _, p, _ in box.take()]
            time.sleep(0.1)
        assert runner.is_alive()
        assert all(live.is_alive(t) for t in tokens)
    finally:
        host.stop.set()
        runner.join(10)
        bus.close()
    try:
        assert not runner.is_alive()
        assert wait_for(lambda: not any(live.is_alive(t) for t in tokens), 5)
    finally:
        drive.close()
    assert a1.node.stats.steps > 15 and a1.host_crashes == 0 and a1.loop_errors == 0
    assert any(abs(c.v) + abs(c.omega) > 0 for c in got[1]), "agent 1 never drove"
    assert a2.node.stats.steps == 0 and a2.node.stats.step_errors > 15
    assert a3.host_crashes > 15 and a3.node.stats.steps == 0
    for rid in (2, 3):  # commands were sent, every one a stop
        assert got[rid] and all((c.v, c.omega) == (0.0, 0.0) for c in got[rid]), rid
    assert a3.deadline_misses <= 2  # a crash moves the schedule on; it is not a miss
    status = a3.node.status_values(a3._status_extra())
    assert status["host_crashes"] == a3.host_crashes


def test_configs_that_cannot_share_a_process_are_refused_with_the_key(tmp_path):
    port = free_ports(1)[0]
    cfgs = _host_configs(tmp_path, port, 1000.0)
    from dataclasses import replace

    check_host_configs(cfgs)
    with pytest.raises(HostError, match="at least one"):
        check_host_configs([])
    with pytest.raises(HostError, match=r"robot: \[1\]"):
        check_host_configs([cfgs[0], cfgs[0]])
    with pytest.raises(HostError, match="fleet: robot 2"):
        check_host_configs([cfgs[0], replace(cfgs[1], fleet="other")])
    with pytest.raises(HostError, match="zenoh: robot 3"):
        check_host_configs([cfgs[0], replace(cfgs[2], zenoh=ZenohSettings())])
    with pytest.raises(HostError, match="time_scale"):
        check_host_configs([cfgs[0], replace(cfgs[1], time_scale=0.5)])
    a = tmp_path / "a.toml"
    a.write_text(f'fleet = "th"\nrobot = 1\nscenario = "{_six(tmp_path)}"\n')
    b = tmp_path / "b.toml"
    b.write_text(f'fleet = "tx"\nrobot = 2\nscenario = "{_six(tmp_path)}"\n')
    p = subprocess.run([sys.executable, "-m", "swarm.cli", "host", "--config", str(a),
                        "--config", str(b)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "swarm host: fleet: robot 2" in p.stderr, p.stderr


def test_a_fleet_refuses_agents_per_process_where_a_process_is_one_robot(tmp_path):
    faults = load_scenario("faults-4")
    with pytest.raises(FleetError, match="process faults on agents"):
        Fleet(faults, "faults-4", tmp_path, agents_per_process=2)
    with pytest.raises(FleetError, match=">= 1"):
        Fleet(load_scenario("turtlebot-2"), "turtlebot-2", tmp_path, agents_per_process=0)
    Fleet(faults, "faults-4", tmp_path, agents_per_process=1)  # one per process: as before
