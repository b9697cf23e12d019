"""Multi-host fleet in network namespaces: three agents on three "hosts", the world on a fourth.

Hosts 1-3 each run one real ``swarm agent`` (robots 1-3 of a 3-robot scenario written here);
host 4 runs ``simworld serve``, the drive layer of all three simulated robots. The hosts are
network namespaces on a Linux bridge (``tests/netns.py``), on a private 10.232.x.0/24 with no
route out. The test process joins the bridge from the root namespace through one more veth and
watches the fleet with a Zenoh session of its own (read-only: states and liveliness tokens).

Two variants of discovery:

- ``multicast``: no connect endpoint anywhere; every process scouts by multicast on its own veth
  (``multicast_interface``), which is safe because the namespaces reach nothing but each other;
- ``static``: multicast off; each agent connects to the world and to the agents before it.

Both must discover each other (every agent's state lists the two others as neighbours, and each
agent accepts the others' states) and converge (|C - P| of every robot below 0.1 m for 1 s; it
starts 0.7-0.9 m away). The processes are started like the fleet launcher does (``simworld.fleet.launcher``):
agents wait for a start file, written once every ``alive/agent`` and ``alive/drive`` token is
seen. Every process is
ended by PID; one that is left running, or a namespace or veth left behind, fails the test.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import pytest
from netns import Lab, checked_lab, square_scenario

from swarm import keys, wire
from swarm.transport import Bus, Inbox, Liveliness, ZenohSettings

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="network namespaces need Linux")

PORT = 17547
ROBOTS = (1, 2, 3)
WORLD_HOST, ROOT_HOST = 4, 254
#: |C - P| (m) every robot must get below for the fleet to count as converged.
CONVERGED_M = 0.1
#: ... and keep below for this long (s).
HOLD_S = 1.0
#: Seconds of scenario time the fleet gets to converge after the start.
RUN_S = 20.0

SCENARIO = square_scenario("netns-3", "Three robots in 2x2 m for the multi-host namespace test",
                           2.0, 3, [(0.3, 0.3, 0.0, 0.9), (0.8, 0.3, 1.57, 1.0),
                                    (0.3, 0.8, 0.0, 1.0)])


@pytest.fixture
def lab():
    with checked_lab(4, prefix="swm", net="10.232", root_host=ROOT_HOST) as lab_:
        yield lab_


def _endpoint(lab: Lab, host: int) -> str:
    return f"tcp/{lab.address(host)}:{PORT}"


def _agent_config(lab: Lab, fleet: str, rid: int, scenario: Path, start_file: Path,
                  multicast: bool) -> str:
    connect = [] if multicast else [_endpoint(lab, WORLD_HOST)] + [
        _endpoint(lab, j) for j in ROBOTS if j < rid]
    return "\n".join([
        f'fleet = "{fleet}"', f"robot = {rid}", f'scenario = "{scenario}"',
        f'start_file = "{start_file}"', "status_hz = 4.0", "",
        "[timeouts]", "neighbour_s = 1.0", "pose_s = 0.5", "",
        "[zenoh]", 'mode = "peer"', f'listen = ["{_endpoint(lab, rid)}"]',
        f"connect = {json.dumps(connect)}", f"multicast = {'true' if multicast else 'false'}",
        f'multicast_interface = "{lab.ifaces[rid - 1]}"', "lease_ms = 1000", ""])


def _world_zenoh(lab: Lab, multicast: bool) -> dict:
    return {"mode": "peer", "listen": {"endpoints": [_endpoint(lab, WORLD_HOST)]},
            "connect": {"endpoints": []},
            "scouting": {"multicast": {"enabled": multicast,
                                       "interface": lab.ifaces[WORLD_HOST - 1]}},
            "transport": {"link": {"tx": {"lease": 1000, "keep_alive": 4}}}}


def _robots(live: Liveliness) -> set[int]:
    return {p[1] for p in map(keys.parse, live.alive()) if p is not None}


def _gap(s: wire.State) -> float:
    return math.hypot(s.target[0] - s.point[0], s.target[1] - s.point[1])


# multicast scouting inside the namespaces: slow-marked (11 s; static discovery stays default)
@pytest.mark.parametrize("discovery", [pytest.param("multicast", marks=pytest.mark.slow),
                                       "static"])
def test_agents_on_three_hosts_discover_each_other_and_converge(lab, tmp_path, discovery):
    from simworld.fleet.launcher import warm_caches
    from swarm.mission.scenario import load_scenario

    multicast = discovery == "multicast"
    fleet = f"mh{lab.tag}"
    scenario = tmp_path / "netns-3.toml"
    scenario.write_text(SCENARIO)
    # Compiled kernels: load (or compile and cache) them once here, not in 4 processes at once.
    warm_caches(load_scenario(scenario), "hnn")
    start_file = tmp_path / "start_time"
    (tmp_path / "world.json5").write_text(json.dumps(_world_zenoh(lab, multicast)))
    procs = {"world": lab.spawn(WORLD_HOST, [
        sys.executable, "-m", "simworld.cli", "serve", str(scenario), "--fleet", fleet,
        "--zenoh-config", str(tmp_path / "world.json5"), "--start-file", str(start_file),
        "--no-mcap", "--no-figures"], tmp_path / "world.log", env={"PYTHONUNBUFFERED": "1"})}
    for rid in ROBOTS:
        cfg = tmp_path / f"agent-{rid}.toml"
        cfg.write_text(_agent_config(lab, fleet, rid, scenario, start_file, multicast))
        procs[f"agent-{rid}"] = lab.spawn(rid, [
            sys.executable, "-m", "swarm.cli", "agent", "--config", str(cfg)],
            tmp_path / f"agent-{rid}.log", env={"PYTHONUNBUFFERED": "1"})
    logs = lambda: "\n".join(f"--- {p.name}\n{p.read_text()[-2000:]}"  # noqa: E731
                             for p in sorted(tmp_path.glob("*.log")))
    # The test's own session, from the root namespace over the bridge: it connects to the world
    # (statically, in both variants: it is the observer, not the subject).
    bus = Bus.open(ZenohSettings(connect=(_endpoint(lab, WORLD_HOST),), lease_ms=1000))
    latest: dict[int, wire.State] = {}
    status: dict[int, dict] = {}
    first_converged: float | None = None
    since: float | None = None  # wall time since when the fleet is meshed and converged
    initial_gap = 0.0   # the largest |C - P| in the first second: the fleet starts far from it
    try:
        agents, drives, states, statuses = Liveliness(), Liveliness(), Inbox(), Inbox()
        bus.watch(keys.every_alive(fleet, "agent"), agents)
        bus.watch(keys.every_alive(fleet, "drive"), drives)
        bus.subscribe(keys.every(fleet, "state"), states)
        bus.subscribe(keys.every(fleet, "status"), statuses)
        t0 = time.monotonic()
        want = set(ROBOTS)
        while not (want <= _robots(agents) and want <= _robots(drives)):
            dead = {n: p.returncode for n, p in procs.items() if p.poll() is not None}
            assert not dead, f"exited during start-up: {dead}\n{logs()}"
            assert time.monotonic() - t0 < 60, (
                f"not up after 60 s: agents {_robots(agents)}, drives {_robots(drives)}\n{logs()}")
            time.sleep(0.05)
        startup_s = time.monotonic() - t0
        start = time.time() + 0.5
        tmp = start_file.with_suffix(".tmp")
        tmp.write_text(repr(start))
        tmp.replace(start_file)
        while time.time() < start + RUN_S:
            for key, payload, _ in states.take():
                p = keys.parse(key)
                latest[p[1]] = wire.decode(payload, "state", p[1])
                if time.time() < start + 1.0:
                    initial_gap = max(initial_gap, _gap(latest[p[1]]))
            for key, payload, _ in statuses.take():
                p = keys.parse(key)
                msg = wire.decode(payload, "status", p[1])
                if msg.role == "agent":
                    status[p[1]] = dict(msg.values)
            meshed = all(r in latest and set(latest[r].neighbours) == want - {r} for r in ROBOTS)
            if meshed and all(_gap(latest[r]) < CONVERGED_M for r in ROBOTS):
                since = time.time() if since is None else since
                if time.time() - since >= HOLD_S:
                    first_converged = since - start
                    break
            else:
                since = None
            dead = {n: p.returncode for n, p in procs.items() if p.poll() is not None}
            assert not dead, f"exited while running: {dead}\n{logs()}"
            time.sleep(0.1)
        time.sleep(0.3)  # one more status round for the figures below
        for key, payload, _ in statuses.take():
            p = keys.parse(key)
            msg = wire.decode(payload, "status", p[1])
            if msg.role == "agent":
                status[p[1]] = dict(msg.values)
    finally:
        bus.close()
        codes = {name: lab.stop(p) for name, p in procs.items()}
    assert all(c == 0 for c in codes.values()), (codes, logs())
    summary = {r: {"neighbours": list(latest[r].neighbours), "gap_m": round(_gap(latest[r]), 4)}
               for r in latest}
    assert initial_gap > 0.3, f"the fleet started converged already: {initial_gap:.3f} m"
    assert first_converged is not None, (
        f"{discovery}: not converged within {RUN_S:g} s: {summary}\n{logs()}")
    for r in ROBOTS:
        st = status.get(r)
        assert st is not None, status
        assert st["accepted_state"] > 10, (r, st)   # it hears its two peers' gossip
        assert st["rejected"] == 0 and st["duplicate_id"] == 0, (r, st)
    print(f"{discovery}: up after {startup_s:.1f} s; |C - P| from {initial_gap:.2f} m to below "
          f"{CONVERGED_M} m, all meshed, {first_converged:.1f} s after the start: {summary}")
