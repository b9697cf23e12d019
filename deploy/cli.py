"""Command line entry point of `deploy`."""

from __future__ import annotations

import argparse


def build_parser() -> argparse.ArgumentParser:
    """Parser of the `deploy` command; its subcommands are added as they are built."""
    return argparse.ArgumentParser(prog="deploy", description="Deployment to robot laptops: inventory, per-robot bundles, certificates, push, status and stop. (No subcommands are available yet.)")


def main(argv: list[str] | None = None) -> int:
    """Print the help: this command has no working subcommand yet."""
    parser = build_parser()
    parser.parse_args(argv)
    parser.print_help()
    return 0
