"""Telemetry subcommands (``record``, ``monitor``, ``router``, ``foxglove``) for the ``qfsitl`` CLI.

The main CLI calls :func:`register` with its subparsers; each subcommand sets
``func(args) -> int`` (exit status). ``python -m qfsitl.apps.telemetry_tools`` runs them standalone.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

import yaml

from qfsitl.mavlink.ports import LOOPBACK, ZENOH_SCHEME
from qfsitl.runtime.exit_codes import EXIT_BAD_INPUT
from qfsitl.telemetry import foxglove_server, monitor, recorder, router
from sim_vehicle.params import load_params

COMMANDS = ("record", "monitor", "router", "foxglove")


def register(subparsers: Any) -> None:
    """Add the ``record``, ``monitor`` and ``router`` subcommands to argparse ``subparsers``.

    ``subparsers`` is what ``ArgumentParser.add_subparsers()`` returned.
    """
    p = subparsers.add_parser(
        "record",
        description="Record qfsitl/** telemetry to an MCAP file until Ctrl-C or SIGTERM.",
    )
    recorder.add_record_args(p)
    add_params_arg(p)
    p.set_defaults(func=run_record)

    p = subparsers.add_parser(
        "monitor",
        description="Live view of the vehicles heard on qfsitl/** (Ctrl-C to quit).",
    )
    monitor.add_monitor_args(p)
    p.set_defaults(func=monitor.cmd_monitor)

    p = subparsers.add_parser(
        "router",
        description=f"Run a zenoh router (mode router) on {ZENOH_SCHEME}/{LOOPBACK}:PORT until "
        "Ctrl-C.",
    )
    router.add_router_args(p)
    p.set_defaults(func=router.cmd_router)

    p = subparsers.add_parser(
        "foxglove",
        description=f"Relay every vehicle heard on qfsitl/** to Foxglove (ws://{LOOPBACK}:PORT): "
        "each topic with its schema, and the 3D scene (transforms, vehicle, paths, events).",
    )
    add_geometry_arg(p)
    p.set_defaults(func=run_foxglove)


def add_params_arg(p: argparse.ArgumentParser) -> None:
    """``--params``: the vehicle's geometry for the Foxglove scene."""
    p.add_argument("--params", default=None, metavar="FILE.yaml",
                   help="vehicle parameter file the flight uses (arm length of the Foxglove "
                        "scene's drawing; default: the default vehicle's)")


def add_geometry_arg(p: argparse.ArgumentParser) -> None:
    """``--params`` and the Foxglove server options."""
    add_params_arg(p)
    foxglove_server.add_foxglove_args(p)


def _arm_length_m(args: argparse.Namespace) -> float | None:
    try:
        return load_params(args.params).arm_length_m
    except (OSError, ValueError, yaml.YAMLError) as exc:
        text = " ".join(str(exc).split())
        print(f"error: {args.params}: {text}", file=sys.stderr)
        return None


def run_foxglove(args: argparse.Namespace) -> int:
    """``qfsitl foxglove``."""
    arm = _arm_length_m(args)
    return EXIT_BAD_INPUT if arm is None else foxglove_server.serve(args, arm)


def run_record(args: argparse.Namespace) -> int:
    """``qfsitl record``; a file or CSV directory it cannot write is one line and exit 2."""
    args.arm_length_m = _arm_length_m(args)
    if args.arm_length_m is None:
        return EXIT_BAD_INPUT
    try:
        return recorder.cmd_record(args)
    except OSError as exc:
        where = exc.filename if exc.filename is not None else args.out
        print(f"error: {where}: cannot write the recording ({exc.strerror or exc})",
              file=sys.stderr)
        return EXIT_BAD_INPUT


def build_parser() -> argparse.ArgumentParser:
    """Standalone parser holding only the telemetry subcommands."""
    parser = argparse.ArgumentParser(prog="python -m qfsitl.apps.telemetry_tools")
    sub = parser.add_subparsers(dest="command", required=True)
    register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Parse ``argv`` and run the chosen telemetry subcommand; returns the exit status."""
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
