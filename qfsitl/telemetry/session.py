"""Zenoh sessions on loopback only: config building, opening, and CLI options.

Port scheme (all TCP on 127.0.0.1; instance ``N`` adds ``N``, like PX4's SITL ports; the
ports are :mod:`qfsitl.mavlink.ports`'s):

=============  ==========================  ===============================================
process        listens on                  connects to
=============  ==========================  ===============================================
router         7447                        nothing
vehicle N      7450 + N                    offboard N (7460 + N), router 7447, tools
                                           7440..7443
offboard N     7460 + N                    vehicle N (7450 + N), router 7447, tools
                                           7440..7443
tools          first free of 7440..7443    router 7447, vehicles 7450..7453,
(record,                                   offboards 7460..7463
monitor)
=============  ==========================  ===============================================

Every process is an embedded zenoh *peer*; there is nothing to install or start. Two peers
find each other because one of them connects to the other's well-known port: no router, no
multicast. A connect to a port where nobody listens does not fail the open: a peer retries
in the background (``connect/exit_on_failure: false``, retry period at most 1 s), so the
processes may start in any order.

Scouting is off (``scouting/multicast/enabled: false``, ``scouting/gossip/enabled: false``),
so a peer talks only to the endpoints written in its config. Consequence: a *router* relays
between *clients* (``mode: "client"``, as in ``docker/``), not between peers that only know the
router; on one host the peers connect to each other directly, as above.

``--zenoh-config FILE`` (a standard zenoh JSON5 file) replaces this scheme. Keys the file
leaves unset get loopback-safe values rather than zenoh's own defaults: multicast and gossip
scouting off, and no listener (router mode: ``tcp/127.0.0.1:7447``) instead of zenoh's
"every interface".
"""

from __future__ import annotations

import argparse
import json
import socket
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # zenoh is imported where a session is made: parsers load none of it
    import zenoh

from qfsitl.mavlink.ports import (
    LOOPBACK,
    ZENOH_ROUTER_PORT,
    zenoh_endpoint,
    zenoh_offboard_port,
    zenoh_tool_ports,
    zenoh_vehicle_port,
)

TOOL_INSTANCES = 4
"""Tools connect to this many vehicle and offboard instances (0..3)."""
# Tools listen on the first free of ZENOH_TOOL_PORTS ports; vehicle and offboard connect to
# all of them, so a recorder started first is connected the moment an app opens its session
# and sees its first sample (a tool that only connected would miss up to a retry period).

RETRY_PERIOD_MAX_MS = 1000
"""Upper bound of the background reconnect period, in ms (zenoh's default is 4000)."""

SCOUTING_DELAY_MS = 100
"""How long a peer's open waits for its connections (zenoh's ``scouting/delay``, 500 ms by
default): with an endpoint where nobody listens (a tool not running: the usual case) the
open waits it out whole, half a second of every start-up. A listening tool is connected
within it: its first sample was seen 15 of 15 times at 10 ms, on the 2-core machine with
three busy processes beside (at 0 ms, 1 of 15); 100 ms leaves ten times that."""

ROLES = ("vehicle", "offboard", "tool", "router")
_MODES = ("peer", "client", "router")


def endpoint(port: int) -> str:
    """Return the zenoh TCP endpoint ``tcp/127.0.0.1:PORT`` for a loopback port."""
    if not 0 < int(port) < 65536:
        raise ValueError(f"port {port} out of range 1..65535")
    return zenoh_endpoint(int(port))


def tool_connect_ports(instances: int = TOOL_INSTANCES) -> list[int]:
    """Ports a tool (monitor, recorder) connects to: router, vehicles and offboards."""
    return (
        [ZENOH_ROUTER_PORT]
        + [zenoh_vehicle_port(i) for i in range(instances)]
        + [zenoh_offboard_port(i) for i in range(instances)]
    )


def _free_tool_port() -> int | None:
    for port in zenoh_tool_ports():
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind((LOOPBACK, port))
            except OSError:
                continue
            return port
    return None


def default_ports(role: str, instance: int = 0) -> tuple[int | None, list[int]]:
    """Return ``(listen_port, connect_ports)`` of the default scheme for a process role.

    ``role`` is one of ``vehicle``, ``offboard``, ``tool``, ``router``.
    """
    if role == "vehicle":
        return zenoh_vehicle_port(instance), [zenoh_offboard_port(instance), ZENOH_ROUTER_PORT,
                                              *zenoh_tool_ports()]
    if role == "offboard":
        return zenoh_offboard_port(instance), [zenoh_vehicle_port(instance), ZENOH_ROUTER_PORT,
                                               *zenoh_tool_ports()]
    if role == "tool":
        return _free_tool_port(), tool_connect_ports()
    if role == "router":
        return ZENOH_ROUTER_PORT, []
    raise ValueError(f"unknown role {role!r}, expected one of {ROLES}")


def _insert(config: zenoh.Config, key: str, value: Any) -> None:
    config.insert_json5(key, json.dumps(value))


def loopback_config(
    listen_port: int | None, connect_ports: Sequence[int], mode: str = "peer"
) -> zenoh.Config:
    """Build a zenoh config that only uses TCP on 127.0.0.1.

    :param listen_port: TCP port to listen on, or None to listen nowhere.
    :param connect_ports: TCP ports to connect to; unreachable ones are retried in the
        background (peer, router) or waited for (client) and never fail the open.
    :param mode: ``peer`` (default), ``client`` or ``router``.
    """
    if mode not in _MODES:
        raise ValueError(f"unknown zenoh mode {mode!r}, expected one of {_MODES}")
    import zenoh

    config = zenoh.Config()
    _insert(config, "mode", mode)
    _insert(config, "scouting/multicast/enabled", False)
    _insert(config, "scouting/gossip/enabled", False)
    _insert(config, "listen/endpoints", [] if listen_port is None else [endpoint(listen_port)])
    _insert(config, "connect/endpoints", [endpoint(p) for p in connect_ports])
    _insert(config, "connect/exit_on_failure", False)
    _insert(config, "scouting/delay", SCOUTING_DELAY_MS)
    # No shared memory: zenoh maps a 16 MB pool in /dev/shm (and 12 kB segments per session)
    # the first time a sample of 3 kB or more goes to a peer on this host, so a process's
    # memory stepped up mid-flight when a tool joined (issue 23), and a killed process
    # leaves its segments behind. Telemetry samples are small: TCP on loopback carries them.
    _insert(config, "transport/shared_memory/enabled", False)
    _insert(
        config,
        "connect/retry",
        {"period_init_ms": 250, "period_max_ms": RETRY_PERIOD_MAX_MS, "period_increase_factor": 2},
    )
    if mode == "client":
        # A client needs its router: wait for it (background retry) instead of failing.
        _insert(config, "connect/timeout_ms", -1)
    return config


def sanitize_config(config: zenoh.Config) -> zenoh.Config:
    """Give keys a config file left unset loopback-safe values (see module docstring)."""
    for key in ("scouting/multicast/enabled", "scouting/gossip/enabled"):
        if json.loads(config.get_json(key)) is None:
            _insert(config, key, False)
    listen = json.loads(config.get_json("listen/endpoints"))
    if isinstance(listen, dict):  # zenoh's mode-dependent default: every interface
        mode = json.loads(config.get_json("mode")) or "peer"
        router = [endpoint(ZENOH_ROUTER_PORT)] if mode == "router" else []
        _insert(config, "listen/endpoints", router)
    return config


def load_config(config_file: str) -> zenoh.Config:
    """Load a zenoh JSON5 config file and sanitize it (see :func:`sanitize_config`)."""
    import zenoh

    return sanitize_config(zenoh.Config.from_file(config_file))


class TelemetryOpenError(RuntimeError):
    """zenoh could not open a session (its listening port in use, a bad config): the app
    says so in one line and exits (``qfsitl.cli.main``), without a traceback."""


def open_session(
    config_file: str | None = None,
    *,
    listen_port: int | None = None,
    connect_ports: Sequence[int] | None = None,
    mode: str = "peer",
) -> zenoh.Session:
    """Open a zenoh session: from ``config_file`` if given, else a loopback config.

    :param config_file: zenoh JSON5 file; when given, the other arguments are ignored.
    :param listen_port: TCP port on 127.0.0.1 to listen on (None: no listener).
    :param connect_ports: TCP ports on 127.0.0.1 to connect to (None: the tool ports).
    :param mode: zenoh mode of the loopback config.
    """
    import zenoh

    try:
        if config_file is not None:
            return zenoh.open(load_config(config_file))
        ports = tool_connect_ports() if connect_ports is None else list(connect_ports)
        return zenoh.open(loopback_config(listen_port, ports, mode))
    except zenoh.ZError as exc:
        text = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
        if config_file is not None:
            raise TelemetryOpenError(f"telemetry: zenoh cannot open a session from "
                                     f"--zenoh-config {config_file}: {text}") from None
        if listen_port is not None and "in use" in text:
            raise TelemetryOpenError(
                f"telemetry: zenoh cannot listen on tcp/{LOOPBACK}:{listen_port}, which "
                "another process holds (one of the same --instance?): another --instance, "
                "--zenoh-listen PORT or --no-telemetry") from None
        raise TelemetryOpenError(f"telemetry: zenoh cannot open its session: {text}") from None


def _port_list(text: str) -> list[int]:
    try:
        return [int(p) for p in text.split(",") if p.strip()]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected comma-separated ports, got {text!r}") from exc


def add_zenoh_args(parser: argparse.ArgumentParser) -> None:
    """Add ``--zenoh-config``, ``--zenoh-listen`` and ``--zenoh-connect`` to a parser."""
    group = parser.add_argument_group("telemetry (zenoh)")
    group.add_argument(
        "--zenoh-config",
        metavar="FILE",
        default=None,
        help="zenoh JSON5 config file (overrides the loopback port scheme)",
    )
    group.add_argument(
        "--zenoh-listen",
        metavar="PORT",
        type=int,
        default=None,
        help=f"TCP port on {LOOPBACK} to listen on (default: by role, see docs)",
    )
    group.add_argument(
        "--zenoh-connect",
        metavar="PORTS",
        type=_port_list,
        default=None,
        help=f"comma-separated TCP ports on {LOOPBACK} to connect to (default: by role)",
    )


def session_from_args(args: argparse.Namespace, role: str, instance: int = 0) -> zenoh.Session:
    """Open the session described by :func:`add_zenoh_args` options for a process role."""
    config_file = getattr(args, "zenoh_config", None)
    listen = getattr(args, "zenoh_listen", None)
    connect = getattr(args, "zenoh_connect", None)
    default_listen, default_connect = default_ports(role, instance)
    mode = "router" if role == "router" else "peer"
    return open_session(
        config_file,
        listen_port=default_listen if listen is None else listen,
        connect_ports=default_connect if connect is None else connect,
        mode=mode,
    )
