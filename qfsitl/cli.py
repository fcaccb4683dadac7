"""The ``qfsitl`` command: one subcommand per application.

Only the chosen subcommand's module is imported (``qfsitl simulate`` never loads Dask, nor
``qfsitl --help`` any app): ``COMMANDS`` says which module registers each subcommand and holds
its line in ``qfsitl --help``, which needs no app at all.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import importlib
import os
import signal
import sys
import threading
from typing import Any, NoReturn

from qfsitl.mavlink.ports import LOOPBACK
from qfsitl.runtime import phases
from qfsitl.runtime.collector import collector_paused
from qfsitl.runtime.exit_codes import EXIT_BAD_INPUT, EXIT_INTERRUPTED
from qfsitl.telemetry.session import TelemetryOpenError

#: subcommand -> (the module with its ``register(subparsers)``, its line in --help), in the
#: order shown by --help
COMMANDS = {
    "simulate": ("qfsitl.apps.simulate", "fly a mission in one process (fast, deterministic)"),
    "campaign": ("qfsitl.apps.campaign", "Monte Carlo / grid sweep of a mission (Dask)"),
    "vehicle": ("qfsitl.apps.vehicle", "run the simulated quadrotor as a MAVLink 2 vehicle"),
    "offboard": ("qfsitl.apps.offboard.cli",
                 "fly a mission with the paper's controller over MAVLink"),
    "run": ("qfsitl.apps.run", "start vehicle and offboard together, fly a mission"),
    "record": ("qfsitl.apps.telemetry_tools", "record telemetry to MCAP (and CSV)"),
    "monitor": ("qfsitl.apps.telemetry_tools", "live terminal view of telemetry"),
    "router": ("qfsitl.apps.telemetry_tools", f"run a zenoh router on {LOOPBACK}"),
    "foxglove": ("qfsitl.apps.telemetry_tools", f"live Foxglove WebSocket server on {LOOPBACK}"),
    "plot": ("qfsitl.apps.analysis_tools", "PNG plots (Figs. 2-5 style) from an MCAP recording"),
    "report": ("qfsitl.apps.analysis_tools", "the metrics table of an MCAP recording or of a "
                                            "run's output directory"),
    "recover": ("qfsitl.apps.analysis_tools",
                "rewrite a recording cut short into a complete MCAP file"),
    "export": ("qfsitl.apps.analysis_tools",
               "a recording as a PX4 ULog file (pyulog, Flight Review)"),
    "paper": ("qfsitl.apps.paper", "fly Figs. 2-5 and write the reproduction report "
                                   "(report.html, report.md, summary.json)"),
}
#: modules with a ``register(subparsers)`` function
COMMAND_MODULES = tuple(dict.fromkeys(module for module, _ in COMMANDS.values()))


class _Subcommands(argparse._SubParsersAction):
    """Subparsers whose ``add_parser`` takes a subcommand's --help line from ``COMMANDS``."""

    def add_parser(self, name: str, **kwargs: Any) -> argparse.ArgumentParser:
        if name in COMMANDS:
            kwargs.setdefault("help", COMMANDS[name][1])
        return super().add_parser(name, **kwargs)


def build_parser(commands: tuple[str, ...] | None = None) -> argparse.ArgumentParser:
    """The argument parser. The modules of ``commands`` (default: every module) are imported
    and register their options; every other subcommand of ``COMMANDS`` is listed by name and
    help only (``qfsitl --help`` imports no app)."""
    parser = argparse.ArgumentParser(
        prog="qfsitl",
        description="Quadrotor software-in-the-loop: flatness-based control over MAVLink 2.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                action=_Subcommands)
    modules = COMMAND_MODULES if commands is None else \
        tuple(dict.fromkeys(COMMANDS[c][0] for c in commands))
    for name in modules:
        importlib.import_module(name).register(sub)
    for name in COMMANDS:  # the others: listed only
        if name not in sub.choices:
            sub.add_parser(name)
    order = {name: i for i, name in enumerate(COMMANDS)}
    sub._choices_actions.sort(key=lambda a: order.get(a.dest, len(order)))
    return parser


def _commands(argv: list[str]) -> tuple[str, ...] | None:
    """The subcommands whose modules ``argv`` needs: its first word's when that is one of
    ``COMMANDS``, none for ``--help`` or nothing, every module for anything else."""
    if not argv or argv[0].startswith("-"):
        return ()
    return (argv[0],) if argv[0] in COMMANDS else None


_interrupts: list[int] = []  # SIGINTs that came while the apps were being imported


def _interrupt_at_start(signum: int, _frame: object) -> None:
    _interrupts.append(signum)
    raise KeyboardInterrupt


def main(argv: list[str] | None = None, *, freeze_imports: bool = False) -> int:
    """Entry point of the console script. Ctrl-C while it starts up (importing an app takes
    a second) ends it with EXIT_INTERRUPTED and no traceback, even when a library swallowed
    the KeyboardInterrupt; after that each app handles its signals itself.
    ``freeze_imports`` (the console script: a process of its own) imports the app with the
    cyclic collector paused and keeps what it loaded out of every later collection
    (``qfsitl.runtime.collector``); a caller in a process with a life of its own (a test)
    leaves it off."""
    signal.signal(signal.SIGINT, _interrupt_at_start)
    argv = sys.argv[1:] if argv is None else argv
    try:
        with collector_paused() if freeze_imports else contextlib.nullcontext():
            args = build_parser(_commands(argv)).parse_args(argv)
        if _interrupts:
            raise KeyboardInterrupt
        phases.mark(args.command, "imports")
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("qfsitl: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except TelemetryOpenError as exc:
        print(f"error: {exc}", flush=True)
        return EXIT_BAD_INPUT


def _exit_code(code: object) -> int:
    """The process status of ``sys.exit(code)`` (a text is printed and is 1)."""
    if code is None:
        return 0
    if isinstance(code, int):
        return code
    print(code, file=sys.stderr)
    return 1


def console() -> NoReturn:
    """The ``qfsitl`` console script: :func:`main`, then the end without the interpreter's
    teardown of every module and object (about a second once numba, scipy and matplotlib
    are loaded). What a normal exit does that matters still happens first: the threads that
    are not daemons are joined, the atexit handlers run (Dask, multiprocessing, logging),
    the standard streams are flushed."""
    try:
        code = _exit_code(main(freeze_imports=True))
    except SystemExit as exc:
        code = _exit_code(exc.code)
    for t in threading.enumerate():
        if t is not threading.main_thread() and not t.daemon:
            t.join()
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: nothing more can be said
            code = code or 1
    os._exit(code)


if __name__ == "__main__":
    console()
