"""The ROS 2 side: safety stops through kobuki_ros's diagnostics, and the markers of ``swarm view
--ros2``.

Usage: python bench/ros2.py [--trials N] [--robots R] [--seconds S] [--only safety|markers]

Prints, each against its target (issue 17) and a baseline measured in the same run:
  1. safety: a bumper bit set in a FakeBase (kobuki_ros's diagnostics at 10 Hz) -> the zero
     Twist at the base, mean / max over ``--trials`` (target max <= 200 ms: one diagnostics
     period and delivery); baseline: the command-timeout stop of the same rig (the core's own
     watchdog, no ROS message in between);
  2. markers: ``simworld.outputs.ros2_view.RosViewSink`` publishing the frames of a fleet of
     ``--robots`` (15) at 10 Hz for ``--seconds`` (10) s, to a subscriber in another process:
     the CPU time of this process per wall second above the baseline (target < 5 % of a
     core); baseline: the same frame loop without publishing (computing the cells and their
     boundaries, which the live view does anyway).
Needs rclpy (the ``ros2`` extra). DDS stays on this machine (ROS_AUTOMATIC_DISCOVERY_RANGE).
Exit code 0 when every target is met.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
DOMAIN = 90 + os.getpid() % 9


def _stopped(v: float, w: float) -> bool:
    return v == 0.0 and w == 0.0


def _moving(v: float, w: float) -> bool:
    return abs(v) + abs(w) > 0


def safety(trials: int) -> bool:
    """Section 1; True when the target is met."""
    from bridge.config import Ros2Config
    from bridge.link import LoopbackLink
    from bridge.ros2.backend import Ros2Backend
    from bridge.ros2.fake_base import FakeBase

    ns = f"bench{os.getpid()}"
    base = FakeBase(ns, domain_id=DOMAIN, diagnostics_topic="diagnostics").start()
    link = LoopbackLink()
    cfg = Ros2Config(namespace=ns, diagnostics_topic="diagnostics")
    backend = Ros2Backend(link, cfg, domain_id=DOMAIN)
    backend.start()
    bumper, timeout = [], []
    try:
        for i in range(trials):
            # drive, then the bumper
            until = time.monotonic() + 0.3 + 0.037 * (i % 5)
            while time.monotonic() < until:
                link.send_command(0.2, 0.0)
                time.sleep(0.05)
            assert base.wait_command(_moving, 5.0), "the fake base never drove"
            t0 = time.monotonic()
            base.set_safety("bumper", 2)
            c = base.wait_command(_stopped, 2.0, since=t0)
            bumper.append(c[0] - t0 if c else float("inf"))
            base.set_safety("bumper", 0)
            time.sleep(0.25)
            # drive, then stop commanding: the command timeout
            until = time.monotonic() + 0.3
            while time.monotonic() < until:
                last = link.send_command(0.2, 0.0)
                time.sleep(0.05)
            deadline = last + cfg.core.command_timeout_s
            c = base.wait_command(_stopped, 2.0, since=deadline - 0.05)
            timeout.append(c[0] - deadline if c else float("inf"))
    finally:
        backend.stop()
        base.stop()
    ok = max(bumper) <= 0.2
    print(f"safety: bumper in /diagnostics -> zero Twist at the base: mean "
          f"{1e3 * statistics.mean(bumper):.1f} ms, max {1e3 * max(bumper):.1f} ms over "
          f"{trials} (target max <= 200 ms) {'MET' if ok else 'MISSED'}")
    print(f"        baseline, command timeout -> zero Twist: mean "
          f"{1e3 * statistics.mean(timeout):.1f} ms, max {1e3 * max(timeout):.1f} ms")
    return ok


_LISTENER = """
import sys, time, rclpy, rclpy.node
from rclpy.executors import SingleThreadedExecutor
from visualization_msgs.msg import MarkerArray
rclpy.init(domain_id=int(sys.argv[1]))
node = rclpy.node.Node("bench_listener")
got = []
node.create_subscription(MarkerArray, sys.argv[2], lambda m: got.append(time.monotonic()), 10)
ex = SingleThreadedExecutor(); ex.add_node(node)
end = time.monotonic() + float(sys.argv[3])
while time.monotonic() < end:
    ex.spin_once(timeout_sec=0.05)
print(len(got), (got[-1] - got[0]) if len(got) > 1 else 0.0, flush=True)
"""


def _frames(robots: int):
    """An endless stream of live-view frames of ``robots`` robots of paper-15's workspace
    (random walks of the start points), with their cells: what the view computes anyway."""
    import numpy as np

    from simworld.outputs.live import Frame
    from swarm.control import offset_point
    from swarm.geometry import gpvd_cells
    from swarm.mission.build import workspace_of
    from swarm.mission.scenario import load_scenario

    sc = load_scenario("paper-15")
    ws = workspace_of(sc)
    rng = np.random.default_rng(1)
    lo, hi = ws.vertices.min(axis=0) + 0.3, ws.vertices.max(axis=0) - 0.3
    pts = offset_point(sc.poses(), sc.params.l)[:, :2]
    if robots > len(pts):
        pts = rng.uniform(lo, hi, size=(robots, 2))
    pts = pts[:robots].copy()
    ids = list(range(1, robots + 1))
    radii = np.full(robots, 0.1)
    while True:
        pts = np.clip(pts + rng.normal(0.0, 0.005, pts.shape), lo, hi)
        cells = gpvd_cells(pts, radii, np.zeros(robots), ws)
        targets = np.array([c.mass_centroid() if not c.is_empty else p for c, p in zip(cells, pts)])
        poses = np.column_stack([pts, np.zeros(robots)])
        yield ids, ws, Frame(t=time.time(), present=np.ones(robots, bool), points=pts,
                             targets=targets, radii=radii, weights=np.zeros(robots),
                             deltas=np.zeros(robots), k_hat=np.zeros((robots, 2)),
                             areas=np.zeros(robots), costs=np.zeros(robots), poses=poses,
                             has_pose=np.ones(robots, bool), cells=list(cells))


def _loop(frames, seconds: float, hz: float, sink=None) -> tuple[float, int]:
    """Run the view's frame loop at ``hz`` for ``seconds``: (CPU s of this process, frames)."""
    from simworld.lockstep import FRAME_TOL

    period, n = 1.0 / hz, 0
    cpu0, t_next = time.process_time(), time.monotonic()
    end = t_next + seconds
    while time.monotonic() < end:
        _, _, f = next(frames)
        if sink is None:
            f.boundaries(FRAME_TOL)  # the sink's own call, kept in the baseline's work
        else:
            sink.publish(f)
        n += 1
        t_next += period
        time.sleep(max(0.0, t_next - time.monotonic()))
    return time.process_time() - cpu0, n


def markers(robots: int, seconds: float, hz: float = 10.0) -> bool:
    """Section 2; True when the target is met."""
    import subprocess

    from simworld.outputs.ros2_view import RosViewSink

    frames = _frames(robots)
    ids, ws, _ = next(frames)
    prefix = f"/bench{os.getpid()}"
    sink = RosViewSink(ids, ws.vertices, frame="map", prefix=prefix, domain_id=DOMAIN)
    listener = subprocess.Popen([sys.executable, "-c", _LISTENER, str(DOMAIN),
                                 f"{prefix}/markers", str(2 * seconds + 5.0)],
                                stdout=subprocess.PIPE, text=True)
    try:
        time.sleep(3.0)  # the listener's start and discovery
        base_cpu, base_n = _loop(frames, seconds, hz)
        cpu, n = _loop(frames, seconds, hz, sink)
    finally:
        out, _ = listener.communicate(timeout=60)
        sink.close()
    got, span = out.split()
    rate = (int(got) - 1) / float(span) if float(span) > 0 else 0.0
    markers_per = len(sink.builder.markers(next(frames)[2], sink.node.get_clock().now().to_msg(),
                                           next(frames)[2].boundaries(1e-3)).markers)
    # per frame, so that frames a loaded machine made late do not flatter the figure
    per_frame = cpu / max(n, 1) - base_cpu / max(base_n, 1)
    share = per_frame * hz
    ok = share < 0.05
    print(f"markers: {robots} robots ({markers_per} markers a frame and {robots} poses) at "
          f"{hz:g} Hz for {seconds:g} s: publishing {1e3 * per_frame:.2f} ms of CPU a frame, "
          f"{100 * share:.2f} % of a core at {hz:g} Hz (target < 5 %) {'MET' if ok else 'MISSED'}"
          f"; received {got} MarkerArrays at {rate:.1f} Hz")
    print(f"         the view's loop with publishing {100 * cpu / seconds:.1f} % of a core, "
          f"baseline without it {100 * base_cpu / seconds:.1f} % ({base_n} and {n} frames; "
          "the cells' computation, which the view does anyway)")
    return ok


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--robots", type=int, default=15)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--only", choices=("safety", "markers"))
    args = ap.parse_args(argv)
    from bridge.ros2 import rclpy_available

    ok, why = rclpy_available()
    if not ok:
        print(why, file=sys.stderr)
        return 2
    met = True
    if args.only in (None, "safety"):
        met = safety(args.trials) and met
    if args.only in (None, "markers"):
        met = markers(args.robots, args.seconds) and met
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())
