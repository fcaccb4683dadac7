"""The ``qfsitl`` command: one subcommand per application."""

from __future__ import annotations

import argparse
import importlib
import signal
import sys

from qfsitl.runtime import phases
from qfsitl.runtime.exit_codes import EXIT_INTERRUPTED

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


_interrupts: list[int] = []  # SIGINTs that came while the apps were being imported


def _interrupt_at_start(signum: int, _frame: object) -> None:
    _interrupts.append(signum)
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script. Ctrl-C while it starts up (importing the apps takes
    seconds) ends it with EXIT_INTERRUPTED and no traceback, even when a library swallowed the
    KeyboardInterrupt; after that each app handles its signals itself."""
    signal.signal(signal.SIGINT, _interrupt_at_start)
    try:
        args = build_parser().parse_args(argv)
        if _interrupts:
            raise KeyboardInterrupt
        phases.mark(args.command, "imports")
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("qfsitl: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
