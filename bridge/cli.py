"""Command line entry point of ``swarm-bridge`` (also ``python -m bridge``; not ``bridge``, which
iproute2 installs in /usr/sbin): the Kobuki serial backend, the ROS 2 backend, the
Kobuki emulator and a stand-in ROS 2 base."""

from __future__ import annotations

import argparse
import logging
import sys
import threading

EXAMPLES = """examples:
  swarm-bridge kobuki --robot 3 --config bridge.toml   # a Kobuki base on /dev/kobuki
  swarm-bridge ros2 --robot 3 --config bridge.toml     # through kobuki_ros (pip install .[ros2])
  swarm-bridge kobuki-emulator --link /tmp/kobuki0     # a fake Kobuki on a pty, to try it out
  swarm-bridge fleet turtlebot-2 --duration 30         # a scenario's fleet on emulated Kobukis

(The command is swarm-bridge, or python -m bridge: `bridge` is iproute2's.) docs/bridge.md."""


def build_parser() -> argparse.ArgumentParser:
    """Parser of the ``swarm-bridge`` command and its subcommands."""
    from swarm.version import version_text

    parser = argparse.ArgumentParser(
        prog="swarm-bridge", description="Drive layer on the robot: connects an agent to a Kobuki base "
        "over serial, or to a ROS 2 base driver (kobuki_ros) through rclpy.",
        formatter_class=argparse.RawDescriptionHelpFormatter, epilog=EXAMPLES)
    parser.add_argument("--version", action="version", version=version_text("swarm-bridge"))
    sub = parser.add_subparsers(dest="command")
    k = sub.add_parser("kobuki", help="drive a Kobuki base over USB serial for robot N")
    k.add_argument("--robot", type=int, required=True, help="robot number N")
    k.add_argument("--device", default=None, help="serial device (default /dev/kobuki)")
    k.add_argument("--config", default=None, help="TOML settings file: fleet, robot, [zenoh], "
                   "[kobuki] (docs/bridge.md)")
    k.add_argument("--fleet", default=None, help="fleet name (overrides the config file's)")
    k.add_argument("--command-timeout", type=float, default=None, dest="command_timeout_s",
                   help="watchdog: stop when no agent command for this long, s (default 0.5)")
    k.add_argument("--accel-limit", action="store_true", default=None,
                   help="enable kobuki_core's acceleration limiter")
    k.add_argument("--r0", type=float, default=None, help="floor of the uncertainty radius, m")
    k.add_argument("--drift-per-m", type=float, default=None,
                   help="growth of the uncertainty radius per metre travelled, m/m")
    k.add_argument("--initial-pose", type=float, nargs=3, default=None,
                   metavar=("X", "Y", "THETA"), help="start pose in the bridge frame (m, m, rad)")
    k.add_argument("--heading", choices=("gyro", "encoders"), default=None,
                   help="heading source (default gyro)")
    k.add_argument("--log-level", default="INFO", help="logging level (default INFO)")

    r = sub.add_parser("ros2", help="drive a base through ROS 2 topics (kobuki_ros) for robot N")
    r.add_argument("--robot", type=int, required=True, help="robot number N")
    r.add_argument("--config", default=None, help="TOML settings file: fleet, robot, [zenoh], "
                   "[ros2] (docs/bridge.md)")
    r.add_argument("--fleet", default=None, help="fleet name (overrides the config file's)")
    r.add_argument("--namespace", default=None, help="ROS namespace of the base (e.g. tb5)")
    r.add_argument("--command-topic", default=None, dest="command_topic",
                   help="geometry_msgs/Twist topic (default commands/velocity)")
    r.add_argument("--odom-topic", default=None, dest="odom_topic",
                   help="nav_msgs/Odometry topic (default odom)")
    r.add_argument("--command-timeout", type=float, default=None, dest="command_timeout_s",
                   help="watchdog: stop when no agent command for this long, s (default 0.5)")
    r.add_argument("--initial-pose", type=float, nargs=3, default=None,
                   metavar=("X", "Y", "THETA"), help="start pose in the bridge frame (m, m, rad)")
    r.add_argument("--domain-id", type=int, default=None,
                   help="ROS domain id (default: ROS_DOMAIN_ID or 0)")
    r.add_argument("--log-level", default="INFO", help="logging level (default INFO)")

    f = sub.add_parser("ros2-fake-base", help="a unicycle standing in for kobuki_ros: "
                       "Twist in, Odometry out")
    f.add_argument("--namespace", default="", help="ROS namespace (e.g. tb5)")
    f.add_argument("--odom-origin", type=float, nargs=3, default=(0.0, 0.0, 0.0),
                   metavar=("X", "Y", "THETA"), help="start pose in the odometry frame")
    f.add_argument("--rate", type=float, default=50.0, help="odometry rate, Hz (default 50)")
    f.add_argument("--domain-id", type=int, default=None, help="ROS domain id")
    f.add_argument("--duration", type=float, default=None, help="stop after S s (default never)")

    fl = sub.add_parser("fleet", help="a whole fleet on this machine: per robot an emulated "
                        "Kobuki, a swarm-bridge kobuki and a swarm agent process")
    fl.add_argument("scenario", nargs="?", default="turtlebot-2",
                    help="bundled scenario name or TOML path (default turtlebot-2)")
    fl.add_argument("--duration", type=float, default=None,
                    help="stop after S s (default: until SIGINT/SIGTERM)")
    fl.add_argument("--out", default="out/bridge-fleet", help="configs and logs (default "
                    "out/bridge-fleet)")
    fl.add_argument("--fleet", default="emu", help="fleet name (default emu)")
    fl.add_argument("--status-every", type=float, default=2.0, dest="status_s",
                    help="seconds between status lines (default 2)")

    e = sub.add_parser("kobuki-emulator", help="a fake Kobuki on a pseudo-terminal")
    e.add_argument("--link", default=None,
                   help="stable device path (a symlink to the pty; default in a temp folder)")
    e.add_argument("--faults", default="", help="faults to inject, e.g. "
                   "'bad_checksum:every=1,stall:at=5,loss:at=8:dur=1.5,bumper:at=3' "
                   "(names: bad_checksum truncate aa55 unknown_id garbage stall loss bumper "
                   "cliff wheel_drop wrap)")
    e.add_argument("--time-scale", type=float, default=1.0,
                   help="simulated seconds per real second (default 1)")
    e.add_argument("--duration", type=float, default=None, help="stop after S s (default never)")
    e.add_argument("--seed", type=int, default=1, help="random seed of the faults (default 1)")
    e.add_argument("--record", default=None, metavar="FILE",
                   help="append every BaseControl received ('cmd T SPEED_MM_S RADIUS_MM') and "
                   "the true pose every 20 ms ('truth T X Y THETA') to FILE; T is "
                   "time.monotonic() (the same clock in every process of the machine)")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the chosen subcommand; print the help when there is none."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "kobuki":
        return _kobuki(args)
    if args.command == "ros2":
        return _ros2(args)
    if args.command == "ros2-fake-base":
        return _fake_base(args)
    if args.command == "fleet":
        return _fleet(args)
    if args.command == "kobuki-emulator":
        return _emulator(args)
    parser.print_help()
    return 0


def _kobuki(args: argparse.Namespace) -> int:
    from .config import load_config
    from .kobuki.backend import run_backend
    from .zenoh_link import LinkUnavailable, open_link

    logging.basicConfig(level=getattr(logging, str(args.log_level).upper(), logging.INFO),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    overrides = {"device": args.device, "command_timeout_s": args.command_timeout_s,
                 "accel_limit": args.accel_limit, "r0": args.r0,
                 "drift_per_m": args.drift_per_m, "initial_pose": args.initial_pose,
                 "heading": args.heading}
    try:
        config = load_config(args.config, overrides)
    except (OSError, ValueError) as exc:
        print(f"swarm-bridge kobuki: bad settings: {exc}", file=sys.stderr)
        return 2
    try:
        link = open_link(args)
    except LinkUnavailable as exc:
        print(f"swarm-bridge kobuki: {exc}", file=sys.stderr)
        return 2
    return run_backend(link, config)


def _ros2(args: argparse.Namespace) -> int:
    from .config import load_ros2_config
    from .ros2 import rclpy_available
    from .zenoh_link import LinkUnavailable, open_link

    logging.basicConfig(level=getattr(logging, str(args.log_level).upper(), logging.INFO),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    overrides = {"namespace": args.namespace, "command_topic": args.command_topic,
                 "odom_topic": args.odom_topic, "command_timeout_s": args.command_timeout_s,
                 "initial_pose": args.initial_pose}
    try:
        config = load_ros2_config(args.config, overrides)
    except (OSError, ValueError) as exc:
        print(f"swarm-bridge ros2: bad settings: {exc}", file=sys.stderr)
        return 2
    ok, why = rclpy_available()
    if not ok:
        print(f"swarm-bridge ros2: {why}", file=sys.stderr)
        return 2
    from .ros2.backend import run_ros2_backend

    try:
        link = open_link(args)
    except LinkUnavailable as exc:
        print(f"swarm-bridge ros2: {exc}", file=sys.stderr)
        return 2
    return run_ros2_backend(link, config, domain_id=args.domain_id)


def _fake_base(args: argparse.Namespace) -> int:
    from .backend import install_stop_signals
    from .ros2 import rclpy_available

    ok, why = rclpy_available()
    if not ok:
        print(f"swarm-bridge ros2-fake-base: {why}", file=sys.stderr)
        return 2
    from .ros2.fake_base import FakeBase

    stop = threading.Event()
    install_stop_signals(stop)
    base = FakeBase(args.namespace, rate_hz=args.rate, odom_origin=tuple(args.odom_origin),
                    domain_id=args.domain_id).start()
    try:
        ns = "/" + base.namespace if base.namespace else ""
        print(f"fake base: {ns}/commands/velocity -> {ns}/odom at {args.rate:g} Hz", flush=True)
        stop.wait(args.duration)
    finally:
        base.stop()
        x, y, th = base.truth()
        print(f"fake base: stopped; {len(base.commands())} commands, {base.published} odometry "
              f"messages; truth x={x:.4f} y={y:.4f} theta={th:.4f}", flush=True)
    return 0


def _fleet(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .backend import install_stop_signals
    from .fleet import run_fleet

    stop = threading.Event()
    install_stop_signals(stop)
    try:
        return run_fleet(args.scenario, Path(args.out), args.duration, args.status_s,
                         args.fleet, stop, printer=lambda line: print(line, flush=True))
    except (OSError, ValueError) as exc:
        print(f"swarm-bridge fleet: {exc}", file=sys.stderr)
        return 2


def _record(emu, path: str, stop: threading.Event) -> None:
    """The emulator's received BaseControls and true pose, to a text file (``--record``)."""
    import time

    since = -1e300
    with open(path, "a", buffering=1) as fh:
        while True:
            done = stop.wait(0.02)
            new = [c for c in emu.base_controls(since) if c[0] > since]
            if new:
                since = new[-1][0]
            lines = [f"cmd {t:.6f} {s} {r}" for t, s, r in new]
            x, y, th = emu.truth()
            lines.append(f"truth {time.monotonic():.6f} {x:.6f} {y:.6f} {th:.6f}")
            fh.write("\n".join(lines) + "\n")
            if done:
                return


def _emulator(args: argparse.Namespace) -> int:
    from .backend import install_stop_signals
    from .kobuki.emulator import KobukiEmulator
    from .kobuki.faults import parse_faults

    try:
        faults = parse_faults(args.faults)
        emu = KobukiEmulator(args.link, faults=faults, time_scale=args.time_scale,
                             seed=args.seed)
    except ValueError as exc:
        print(f"swarm-bridge kobuki-emulator: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    install_stop_signals(stop)
    try:
        emu.start()
    except OSError as exc:
        print(f"swarm-bridge kobuki-emulator: cannot create the device: {exc}", file=sys.stderr)
        return 1
    recorder = None
    if args.record:
        recorder = threading.Thread(target=_record, args=(emu, args.record, stop), daemon=True)
        recorder.start()
    try:
        print(f"kobuki emulator: device {emu.path} -> {emu.pty_name}", flush=True)
        stop.wait(args.duration)
    finally:
        stop.set()
        if recorder is not None:
            recorder.join(1.0)
        emu.stop()
        x, y, th = emu.model.truth()
        print(f"kobuki emulator: stopped; {emu.stats.packets_sent} packets sent, "
              f"{emu.stats.commands} commands, {emu.stats.faults} faults; "
              f"truth x={x:.4f} y={y:.4f} theta={th:.4f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
