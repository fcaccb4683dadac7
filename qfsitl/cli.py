"""The ``qfsitl`` command: one subcommand per application."""

from __future__ import annotations

import argparse
import importlib
import sys

# modules with a ``register(subparsers)`` function, in the order shown by --help
COMMAND_MODULES = (
    "qfsitl.apps.simulate",
    "qfsitl.apps.campaign",
    "qfsitl.apps.vehicle",
    "qfsitl.apps.offboard.cli",
    "qfsitl.apps.run",
    "qfsitl.apps.telemetry_tools",
    "qfsitl.apps.analysis_tools",
    "qfsitl.apps.paper",
)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand."""
    parser = argparse.ArgumentParser(
        prog="qfsitl",
        description="Quadrotor software-in-the-loop: flatness-based control over MAVLink 2.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
