"""Command line entry point of `simworld`."""

from __future__ import annotations

import argparse


def build_parser() -> argparse.ArgumentParser:
    """Parser of the `simworld` command; its subcommands are added as they are built."""
    return argparse.ArgumentParser(prog="simworld", description="Simulated world: lockstep fleet simulation, a physics process for agent processes, and the fleet launcher. (No subcommands are available yet.)")


def main(argv: list[str] | None = None) -> int:
    """Print the help: this command has no working subcommand yet."""
    parser = build_parser()
    parser.parse_args(argv)
    parser.print_help()
    return 0
