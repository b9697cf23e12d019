"""One fleet on two hosts: ``simworld fleet`` launchers in two network namespaces joined by a
veth pair, the world and half of the robots in one, the other half in the other.

The namespaces (``tests/netns.py``, ``Lab(2, direct=True)``) are made and removed here, on a
private 10.233.x.0/24 with no route out. Host 1 runs ``simworld fleet SCENARIO --fleet F
--robots 1-k --address A --world-port P`` (the world and its agents), host 2 ``simworld fleet
SCENARIO --fleet F --robots k+1-n --address B --join tcp/A:P`` (docs/fleet.md, "One fleet on
several hosts"). The test checks that the fleet behaves like a one-host run:

- both launchers exit 0, no process crashed, and the world's summary holds the status of every
  agent of both hosts;
- every agent heard its peers across the hosts: its accepted peer states are at least ``HEARD``
  x (n - 1) per step (a peer's state is accepted once per step at most; on this loaded 2-core
  machine states come in bunches, and one of two superseded, so the healthy rate is 0.8 to 1 of
  n - 1, not exactly n - 1), some robot of each host has a cell bounded by one of the other
  host's (it heard it: its cell is made of what it heard);
- it ends where a one-host run on the same seed ends, the deterministic lockstep run, both
  taken ``BEFORE_END_S`` before the end: with 4 robots every robot's cell area within
  ``AREA_TOL`` of the workspace's area of the lockstep run's and its generator within
  ``POINT_TOL_M`` (the coverage cost is printed: it also
  carries the weights' common offset, which drifts with each run's timing while the power cells
  do not depend on it); with 15 robots, which settle in another local optimum of the cost on
  another timing, the final coverage cost (eq. 7) within ``COST_TOL`` of the lockstep run's,
  the covered area within ``AREA_TOL`` and every |C - P| below ``CONVERGED_M``;
- no process is left running (every process has the test's folder in its arguments) and no
  namespace is left behind.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from netns import Lab, checked_lab, square_scenario
from procs import processes_mentioning

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="network namespaces need Linux")

WORLD_PORT = 17600
#: Accepted peer states per step, as a share of n - 1, that counts as hearing the peers.
HEARD = 0.5
#: Largest difference of a final cell area from the reference's, as a share of the workspace.
AREA_TOL = 0.01
#: Largest distance of a final generator from the reference's (m).
POINT_TOL_M = 0.05
#: Largest relative difference of the final coverage cost from the lockstep run's (15 robots).
COST_TOL = 0.15
#: Largest |C - P| of the 15-robot fleet at 28 s (m; lockstep: 0.07 m).
CONVERGED_M = 0.25

FOUR = square_scenario("hosts-4", "Four robots in 3x3 m for the two-host test", 3.0, 7,
                       [(0.4, 0.4, 0.0, 0.9), (1.0, 0.4, 0.0, 1.0), (0.4, 1.0, 0.0, 1.0),
                        (1.0, 1.0, 0.0, 1.0)])


@pytest.fixture
def pair():
    with checked_lab(2, prefix="swf", net="10.233", direct=True) as lab:
        yield lab


def _launcher(scenario: str, out: Path, duration: float, scale: float, *host: str) -> list[str]:
    # the paper's estimator on the executed twists, as the lockstep references below
    return [sys.executable, "-m", "simworld.cli", "fleet", scenario, "--duration", str(duration),
            "--time-scale", str(scale), "--no-mcap", "--no-figures", "--quiet", "--out", str(out),
            "--estimator", "hnn", "--sensing", "ideal", *host]


def _no_process_left(marker: str) -> None:
    left = processes_mentioning(marker)
    for pid in left:  # ended by PID, and the test fails
        subprocess.run(["kill", "-9", str(pid)], check=False)
    assert not left, f"processes left running: {left}"


def _two_hosts(lab: Lab, tmp: Path, scenario: str, n: int, duration: float,
               scale: float = 1.0) -> tuple[dict, dict]:
    """Run the fleet over the two hosts; the head's summary and the other host's part."""
    from simworld.fleet.launcher import warm_caches
    from swarm.mission.scenario import load_scenario

    warm_caches(load_scenario(scenario), "hnn")  # once here, not in both launchers at once
    half = n // 2
    fleet = f"hosts{lab.tag}"
    head = lab.spawn(1, _launcher(scenario, tmp / "head", duration, scale, "--fleet", fleet,
                                  "--robots", f"1-{half}", "--address", lab.address(1),
                                  "--world-port", str(WORLD_PORT)), tmp / "head.log")
    other = lab.spawn(2, _launcher(scenario, tmp / "other", duration, scale, "--fleet", fleet,
                                   "--robots", f"{half + 1}-{n}", "--address", lab.address(2),
                                   "--join", f"tcp/{lab.address(1)}:{WORLD_PORT}"),
                      tmp / "other.log")
    limit = 240 + 2 * duration / scale
    try:
        codes = [head.wait(limit), other.wait(limit)]
    finally:
        for p in (head, other):
            lab.stop(p)
    logs = "\n".join(f"--- {f.name}\n{f.read_text()[-3000:]}" for f in sorted(tmp.glob("*.log")))
    assert codes == [0, 0], f"launchers exited with {codes}\n{logs}"
    _no_process_left(str(tmp))
    summary = json.loads((tmp / "head" / "summary.json").read_text())
    part = json.loads((tmp / "other" / "part.json").read_text())
    return summary, part


def _check_heard(summary: dict, part: dict, n: int) -> None:
    f = summary["fleet"]
    assert f["crashes"] == 0 and part["crashes"] == 0, (f["unexpected_exits"], part)
    assert sorted(map(int, f["agents"])) == list(range(1, n + 1)), sorted(f["agents"])
    assert part["robots"] == list(range(n // 2 + 1, n + 1))
    for rid, st in f["agents"].items():
        per_step = st["accepted_state"] / max(1, st["steps"] + st["before_start"])
        assert per_step >= HEARD * (n - 1), (
            f"robot {rid} accepted {per_step:.2f} peer states per step, not "
            f"{HEARD} x {n - 1}: {st}")
    # The cells bound each other across the hosts: some robot of host 1 lists one of host 2.
    cross = {(int(i) <= n // 2) for i, js in f["cell_neighbours"].items() for j in js
             if (int(i) <= n // 2) != (j <= n // 2)}
    assert cross == {True, False}, f["cell_neighbours"]


#: Seconds of scenario time before the end at which the runs are compared: the agents stop at
#: the end's wall time, and a world process that runs late under load records on past it with
#: the agents gone (seen: the last second of a 30 s run at half speed, one robot left alone).
BEFORE_END_S = 2.0


def _row(t: np.ndarray, at: float) -> int:
    """Index of the last sample at or before scenario time ``at`` (s)."""
    return max(0, int(np.searchsorted(t, at + 1e-9)) - 1)


def _final_cells(folder: Path, at: float) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Cell areas (m^2), generators (m), cost and largest |C - P| (m) of a fleet run at ``at``."""
    z = np.load(folder / "timeseries.npz")
    k = _row(z["t"], at)
    return (z["areas"][k], z["points"][k], float(z["cost"][k]),
            float(z["position_error"][k].max()))


def _check_cells(areas, points, ref_areas, ref_points, workspace_area: float) -> tuple[float, float]:
    da = float(np.max(np.abs(areas - ref_areas))) / workspace_area
    dp = float(np.max(np.linalg.norm(points - ref_points, axis=1)))
    assert da <= AREA_TOL and dp <= POINT_TOL_M, (da, dp, areas, ref_areas, points, ref_points)
    return da, dp


@pytest.mark.slow  # 26 s; tests/test_multihost_netns.py keeps three hosts in the default suite
def test_four_robots_on_two_hosts_converge_like_one_host(pair, tmp_path):
    from simworld.lockstep import run_lockstep
    from swarm.mission.scenario import load_scenario

    scenario = tmp_path / "hosts-4.toml"
    scenario.write_text(FOUR)
    duration = 15.0
    summary, part = _two_hosts(pair, tmp_path, str(scenario), 4, duration)
    _check_heard(summary, part, 4)
    at = duration - BEFORE_END_S
    areas, points, cost, _ = _final_cells(tmp_path / "head", at)
    rec = run_lockstep(load_scenario(scenario), "hnn", duration, frame_every_s=0.0)
    k = _row(rec.t, at)
    da, dp = _check_cells(areas, points, rec.areas[k], rec.points[k], 9.0)
    print(f"4 robots on 2 hosts: cells within {da:.2%} of the area and {dp * 1000:.1f} mm of "
          f"the lockstep run's at {at:g} s; cost {cost:.3f} (lockstep {rec.cost[k]:.3f})")


@pytest.mark.slow
def test_fifteen_robots_on_two_hosts_converge_like_one_host(pair, tmp_path):
    from simworld.lockstep import run_lockstep
    from simworld.run import with_sensing
    from swarm.mission.scenario import load_scenario

    # 16 processes of paper-15 at 20 Hz on 2 shared cores: at half speed, so that the agents
    # keep their control rate (at full speed and a load average of 40 to 90 from other jobs,
    # 1,432 deadlines were missed and the one-host fleet was far from converged after 20 s).
    duration, scale = 30.0, 0.5
    summary, part = _two_hosts(pair, tmp_path, "paper-15", 15, duration, scale)
    _check_heard(summary, part, 15)
    at = duration - BEFORE_END_S
    areas, _, cost, gap = _final_cells(tmp_path / "head", at)
    whole = float(np.load(tmp_path / "head" / "timeseries.npz")["workspace_area"])
    # The reference: the same scenario and seed on one host, in the deterministic lockstep
    # world. 15 robots reach another local optimum of the cost on another timing (generators
    # metres apart), so the cells are not compared one by one; the cost and the convergence
    # are (a one-host fleet run under this machine's load was no reference: see docs/fleet.md).
    rec = run_lockstep(with_sensing(load_scenario("paper-15"), "ideal"), "hnn", duration,
                       frame_every_s=0.0)
    k = _row(rec.t, at)
    ref_cost = float(rec.cost[k])
    assert gap <= CONVERGED_M, f"max |C - P| {gap:.3f} m at {at:g} s"
    assert abs(cost - ref_cost) <= COST_TOL * abs(ref_cost), (cost, ref_cost)
    assert abs(areas.sum() - rec.areas[k].sum()) <= AREA_TOL * whole, (areas.sum(), whole)
    print(f"15 robots on 2 hosts at {at:g} s: cost {cost:.2f} (lockstep {ref_cost:.2f}), max "
          f"|C - P| {gap:.3f} m (lockstep {rec.position_error[k].max():.3f} m), covered area "
          f"{areas.sum():.2f} m^2 (lockstep {rec.areas[k].sum():.2f}); deadline misses "
          f"{summary['fleet']['deadline_misses']}, gossip p50 "
          f"{summary['fleet']['gossip_latency_ms']['p50']:.1f} ms")


# -- the options, without namespaces ------------------------------------------------------------

def test_robot_lists_parse_and_bad_ones_are_clear_errors():
    from simworld.fleet.launcher import HostPart, parse_robots

    assert parse_robots("1-3,7") == (1, 2, 3, 7) and parse_robots("5") == (5,)
    for bad, why in (("3-1", "empty range"), ("1,1", "twice"), ("a", "list like"),
                     ("1-", "list like"), ("", "list like")):
        with pytest.raises(ValueError, match=why):
            parse_robots(bad)
    with pytest.raises(ValueError, match="not both or neither"):
        HostPart((1,), "10.0.0.1", 7500, "tcp/10.0.0.2:7500")


@pytest.mark.parametrize("argv, code, message", [
    (["--robots", "1"], 2, "needs --fleet NAME and --address IP"),
    (["--fleet", "f", "--address", "127.0.0.1", "--robots", "1"], 2, "--world-port PORT"),
    (["--fleet", "f", "--address", "127.0.0.1", "--world-port", "0"], 2, "is not a port"),
    (["--fleet", "bad/name", "--address", "127.0.0.1", "--world-port", "7500"], 2,
     "not a valid name"),
    (["--fleet", "f", "--address", "127.0.0.1", "--world-port", "7500", "--robots", "3-4"], 1,
     "robots [3, 4] are not in scenario turtlebot-2"),
])
def test_fleet_host_options_are_checked_before_anything_starts(tmp_path, capsys, argv, code,
                                                               message):
    from simworld.cli import main

    assert main(["fleet", "turtlebot-2", "--quiet", "--out", str(tmp_path / "o"), *argv]) == code
    assert message in capsys.readouterr().err
    assert not (tmp_path / "o" / "logs").exists()  # nothing was started
