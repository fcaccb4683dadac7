"""``qfsitl router``: a zenoh router on tcp/127.0.0.1:PORT (no ``zenohd`` binary needed).

A Python session opened with ``mode: "router"`` relays between *clients*; peers on one host
connect to each other directly (see :mod:`qfsitl.telemetry.session`).
"""

from __future__ import annotations

import argparse
import json
import sys
import threading

import zenoh

from qfsitl.mavlink.ports import LOOPBACK, ZENOH_ROUTER_PORT
from qfsitl.telemetry import lifecycle, session


def open_router(port: int = ZENOH_ROUTER_PORT, config_file: str | None = None) -> zenoh.Session:
    """Open a router session listening on tcp/127.0.0.1:``port`` (or from ``config_file``)."""
    if config_file is not None:
        config = session.load_config(config_file)
        config.insert_json5("mode", json.dumps("router"))
        return zenoh.open(config)
    return zenoh.open(session.loopback_config(port, [], mode="router"))


def run_router(
    port: int = ZENOH_ROUTER_PORT,
    config_file: str | None = None,
    stop: threading.Event | None = None,
) -> int:
    """Run a router until ``stop`` is set (the CLI sets it on SIGINT/SIGTERM)."""
    stop = stop or threading.Event()
    router = open_router(port, config_file)
    try:
        where = config_file or session.endpoint(port)
        print(f"qfsitl router: listening ({where}); Ctrl-C to stop", file=sys.stderr, flush=True)
        lifecycle.wait(stop)
    finally:
        router.close()
    return 0


def cmd_router(args: argparse.Namespace) -> int:
    """``qfsitl router``: run until Ctrl-C/SIGTERM."""
    with lifecycle.stop_on_signals() as stop:
        return run_router(args.port, args.zenoh_config, stop)


def add_router_args(parser: argparse.ArgumentParser) -> None:
    """Options of ``qfsitl router``."""
    parser.add_argument(
        "--port",
        type=int,
        default=ZENOH_ROUTER_PORT,
        help=f"TCP port on {LOOPBACK} (default {ZENOH_ROUTER_PORT})",
    )
    parser.add_argument(
        "--zenoh-config",
        metavar="FILE",
        default=None,
        help="zenoh JSON5 config file (mode forced to router; overrides --port)",
    )
