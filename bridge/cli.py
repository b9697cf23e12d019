"""Command line entry point of `bridge`."""

from __future__ import annotations

import argparse


def build_parser() -> argparse.ArgumentParser:
    """Parser of the `bridge` command; its subcommands are added as they are built."""
    return argparse.ArgumentParser(prog="bridge", description="Drive layer on the robot: connects an agent to a Kobuki base over serial or to ROS 2 topics. (No subcommands are available yet.)")


def main(argv: list[str] | None = None) -> int:
    """Print the help: this command has no working subcommand yet."""
    parser = build_parser()
    parser.parse_args(argv)
    parser.print_help()
    return 0
