"""Command-line options that several apps share (``offboard`` and ``run``)."""

from __future__ import annotations

import argparse
import math
from dataclasses import fields

from qfsitl.analysis.log_formats import LOG_FORMATS, add_plots_arg
from qfsitl.mavlink.impairment import PROBABILITIES, ImpairmentConfig, ImpairmentError
from qfsitl.mavlink.ports import (
    GCS_PORT,
    LOOPBACK,
    OFFBOARD_PORT_BASE,
    PX4_SEPARATE_API_INSTANCES,
    VEHICLE_OFFBOARD_PORT_BASE,
)
from qfsitl.mavlink.signing import load_key
from qfsitl.runtime.telemetry import add_telemetry_args

#: What an offboard can fly: the simulated vehicle's own stack, or a real flight stack.
STACKS = ("qfsitl", "px4", "ardupilot")
#: Control rate of the companion against a real stack: its estimate stream's rate [Hz].
STACK_RATE_HZ = 50.0


def stack_instance_error(stack: str, instance: int) -> str | None:
    """Why a companion cannot fly instance ``instance`` of ``stack``, or None."""
    if instance < 0:
        return f"instance {instance} is negative"
    if stack == "px4" and instance >= PX4_SEPARATE_API_INSTANCES:
        return (f"PX4 instance {instance}: a companion flies PX4 instances 0.."
                f"{PX4_SEPARATE_API_INSTANCES - 1} (from {PX4_SEPARATE_API_INSTANCES} on, PX4 "
                "sends every instance's API link to one port)")
    return None


def add_offboard_args(p: argparse.ArgumentParser) -> None:
    """Options shared by ``offboard`` and ``run``."""
    p.add_argument("--mission", required=True, help="mission YAML file")
    p.add_argument("--out", default=None, help="output directory (default out/<mission>)")
    p.add_argument("--output", choices=("actuators", "attitude"), default="actuators",
                   help="actuators: full loop, HIL_ACTUATOR_CONTROLS (default); attitude: "
                        "position loop only, SET_ATTITUDE_TARGET")
    p.add_argument("--instance", type=int, default=0, help="adds N to every port (default 0)")
    p.add_argument("--sysid", type=int, default=None, metavar="N",
                   help="the vehicle's MAVLink system id (run: given to the vehicle, or the "
                        "stack, too; default: the vehicle's own, instance + 1, as the offboard "
                        "hears it; --stack: PX4's instance + 1, ArduCopter's 1); other "
                        "systems' messages are ignored")
    p.add_argument("--port", type=int, default=OFFBOARD_PORT_BASE,
                   help="listen port, + instance (default %(default)s)")
    p.add_argument("--vehicle-port", type=int, default=VEHICLE_OFFBOARD_PORT_BASE,
                   help="the vehicle's port, + instance (default %(default)s)")
    p.add_argument("--check", action="store_true",
                   help="exit 1 when the mission's tolerances fail")
    p.add_argument("--connect-timeout", type=float, default=30.0, metavar="S",
                   help="wall seconds to wait for the vehicle (default %(default)s)")
    p.add_argument("--lost-timeout", type=float, default=5.0, metavar="S",
                   help="wall seconds without state before the vehicle counts as lost")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    p.add_argument("--format", choices=LOG_FORMATS, default="csv",
                   help="the timeseries file, written as the flight goes (default csv)")
    add_plots_arg(p)
    p.add_argument("--stack", choices=STACKS, default="qfsitl",
                   help="what flies the vehicle: qfsitl (the simulated vehicle's own MAVLink, "
                        "default), px4 or ardupilot (a real flight stack: the offboard is its "
                        "companion, the stack closes attitude)")
    p.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help=f"control rate against a real stack (default {STACK_RATE_HZ:g} Hz)")
    p.add_argument("--attitude-steps", action="store_true",
                   help="--stack: before the mission, step the stack's attitude setpoint in "
                        "roll, pitch and yaw and identify its attitude loop (metrics.json "
                        "attitude_steps)")
    add_signing_arg(p)
    add_telemetry_args(p)


GCS_SCHEME = "udp"
GCS_HOST = LOOPBACK  # loopback only: a ground station elsewhere is not reached from here


def gcs_address(text: str) -> tuple[str, int]:
    """``udp:127.0.0.1:PORT`` -> ("127.0.0.1", PORT); anything else is an ``ArgumentTypeError``
    (only loopback addresses: nothing leaves the machine)."""
    parts = text.split(":")
    if len(parts) != 3 or parts[0] != GCS_SCHEME or parts[1] != GCS_HOST:
        raise argparse.ArgumentTypeError(f"{text!r}: expected {GCS_SCHEME}:{GCS_HOST}:PORT")
    try:
        port = int(parts[2])
    except ValueError:
        port = -1
    if not 1 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"{text!r}: port must be 1..65535")
    return GCS_HOST, port


def real_time_factor(flag: str, value: float | None) -> float | None:
    """A real-time factor option (``--speed``, ``--lockstep-speed``, ``--stack-speed``): finite
    and > 0 (else a ValueError naming ``flag``), or None."""
    if value is not None and not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{flag} {value}: must be a real-time factor > 0")
    return value


def add_gcs_arg(p: argparse.ArgumentParser) -> None:
    """``--gcs udp:127.0.0.1:PORT`` (repeatable): the ground stations the vehicle streams to."""
    p.add_argument("--gcs", action="append", type=gcs_address, default=[],
                   metavar=f"{GCS_SCHEME}:{GCS_HOST}:PORT",
                   help="a ground station the vehicle streams to, repeatable (default "
                        f"{GCS_SCHEME}:{GCS_HOST}:{GCS_PORT} for every instance); ground stations "
                        "that send HEARTBEATs get the stream too while they do")


def gcs_args(addrs: list[tuple[str, int]]) -> list[str]:
    """The ``--gcs`` options that give a vehicle these ground stations."""
    return [a for host, port in addrs for a in ("--gcs", f"{GCS_SCHEME}:{host}:{port}")]


def add_signing_arg(p: argparse.ArgumentParser) -> None:
    """``--signing-key FILE``: MAVLink 2 signing on every link (``vehicle``, ``offboard``,
    ``run``)."""
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="sign every MAVLink frame sent and accept only frames signed with "
                        "this key: the file holds 64 hex digits (the key) or one word, a "
                        "passphrase (key = SHA-256 of it, as MAVProxy's 'signing key "
                        "PASSPHRASE')")


def signing_key(args: argparse.Namespace) -> bytes | None:
    """The key of ``--signing-key`` (None without it); a ValueError (``SigningKeyError``
    naming the file) when it holds none, or when a real flight stack's links are meant
    (``--stack``, ``--bridge``): those the stack signs itself."""
    if args.signing_key is None:
        return None
    if getattr(args, "stack", "qfsitl") != "qfsitl" or getattr(args, "bridge", None):
        raise ValueError("--signing-key signs qfsitl's own vehicle and offboard links; a "
                         "flight stack signs its links itself (PX4: MAV_SIGN_CFG and "
                         "SETUP_SIGNING, ArduPilot: SETUP_SIGNING)")
    return load_key(args.signing_key)


#: what each impairment option means (the option is ``--link-`` + the field, dashed)
_IMPAIRMENT_HELP = {
    "loss": "drop each datagram sent with probability P",
    "delay_ms": "delay each datagram sent by MS milliseconds",
    "jitter_ms": "vary the delay uniformly within +-MS milliseconds (clipped at 0)",
    "duplicate": "send each datagram twice with probability P (the copy's own delay)",
    "reorder": "hold a datagram back behind the next one with probability P",
    "seed": "the seed of every impairment decision",
}


def _impairment_option(name: str) -> str:
    return "--link-" + name.replace("_", "-")


def add_link_impairment_args(p: argparse.ArgumentParser) -> None:
    """``--link-loss P``, ``--link-delay-ms MS``, ``--link-jitter-ms MS``, ``--link-duplicate
    P``, ``--link-reorder P``, ``--link-seed N``: what this process does to every datagram it
    sends (egress; ``qfsitl.mavlink.impairment``). Defaults: nothing."""
    g = p.add_argument_group("impaired links", "what this process does to each UDP datagram "
                             "it sends (give both processes the options to impair both "
                             "directions; qfsitl run gives them to both)")
    default = ImpairmentConfig()
    for f in fields(ImpairmentConfig):
        is_p = f.name in PROBABILITIES
        g.add_argument(_impairment_option(f.name), dest=f"link_{f.name}",
                       type=int if f.name == "seed" else float, default=getattr(default, f.name),
                       metavar="N" if f.name == "seed" else ("P" if is_p else "MS"),
                       help=f"{_IMPAIRMENT_HELP[f.name]} (default %(default)s)")


def link_impairment(args: argparse.Namespace) -> ImpairmentConfig:
    """The impairment the options ask for; a ``ValueError`` naming the option if a value is
    out of range (a probability outside 0..1, a negative or non-finite duration)."""
    try:
        return ImpairmentConfig(**{f.name: getattr(args, f"link_{f.name}")
                                   for f in fields(ImpairmentConfig)})
    except ImpairmentError as exc:
        raise ValueError(f"{_impairment_option(exc.field)} {exc.value}: {exc.reason}") from None


def link_impairment_args(args: argparse.Namespace) -> list[str]:
    """The options that give another process the same impairment (none when unimpaired)."""
    config = link_impairment(args)
    if not config.active:
        return []
    return [a for f in fields(ImpairmentConfig)
            for a in (_impairment_option(f.name), str(getattr(config, f.name)))]
