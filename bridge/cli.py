"""Command line entry point of ``bridge``: the Kobuki serial backend and the Kobuki emulator."""

from __future__ import annotations

import argparse
import logging
import sys
import threading


def build_parser() -> argparse.ArgumentParser:
    """Parser of the ``bridge`` command and its subcommands."""
    parser = argparse.ArgumentParser(
        prog="bridge", description="Drive layer on the robot: connects an agent to a Kobuki base "
        "over serial (ROS 2 backend to come).")
    sub = parser.add_subparsers(dest="command")
    k = sub.add_parser("kobuki", help="drive a Kobuki base over USB serial for robot N")
    k.add_argument("--robot", type=int, required=True, help="robot number N")
    k.add_argument("--device", default=None, help="serial device (default /dev/kobuki)")
    k.add_argument("--config", default=None, help="TOML settings file (keys in docs/bridge.md)")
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
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the chosen subcommand; print the help when there is none."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "kobuki":
        return _kobuki(args)
    if args.command == "kobuki-emulator":
        return _emulator(args)
    parser.print_help()
    return 0


def _kobuki(args: argparse.Namespace) -> int:
    from .config import load_config
    from .kobuki.backend import run_backend
    from .link import LinkUnavailable, open_link

    logging.basicConfig(level=getattr(logging, str(args.log_level).upper(), logging.INFO),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    overrides = {"device": args.device, "command_timeout_s": args.command_timeout_s,
                 "accel_limit": args.accel_limit, "r0": args.r0,
                 "drift_per_m": args.drift_per_m, "initial_pose": args.initial_pose,
                 "heading": args.heading}
    try:
        config = load_config(args.config, overrides)
    except (OSError, ValueError) as exc:
        print(f"bridge kobuki: bad settings: {exc}", file=sys.stderr)
        return 2
    try:
        link = open_link(args)
    except LinkUnavailable as exc:
        print(f"bridge kobuki: {exc}", file=sys.stderr)
        return 2
    return run_backend(link, config)


def _emulator(args: argparse.Namespace) -> int:
    from .kobuki.backend import install_stop_signals
    from .kobuki.emulator import KobukiEmulator
    from .kobuki.faults import parse_faults

    try:
        faults = parse_faults(args.faults)
        emu = KobukiEmulator(args.link, faults=faults, time_scale=args.time_scale,
                             seed=args.seed)
    except ValueError as exc:
        print(f"bridge kobuki-emulator: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    install_stop_signals(stop)
    try:
        emu.start()
    except OSError as exc:
        print(f"bridge kobuki-emulator: cannot create the device: {exc}", file=sys.stderr)
        return 1
    try:
        print(f"kobuki emulator: device {emu.path} -> {emu.pty_name}", flush=True)
        stop.wait(args.duration)
    finally:
        emu.stop()
        x, y, th = emu.model.truth()
        print(f"kobuki emulator: stopped; {emu.stats.packets_sent} packets sent, "
              f"{emu.stats.commands} commands, {emu.stats.faults} faults; "
              f"truth x={x:.4f} y={y:.4f} theta={th:.4f}", flush=True)
    return 0
