"""``qfsitl offboard``: command-line options of the offboard controller process."""

from __future__ import annotations

import argparse
from pathlib import Path

from qfsitl.mission import MissionError, load_mission
from qfsitl.offboard.app import (
    EXIT_BAD_INPUT,
    LISTEN_PORT,
    VEHICLE_PORT,
    OffboardApp,
    OffboardOptions,
    install_signal_handlers,
)
from qfsitl.sim import placement
from qfsitl.sim.telemetry import add_telemetry_args, open_telemetry


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``offboard`` subcommand."""
    p = sub.add_parser("offboard", help="fly a mission with the paper's controller over MAVLink")
    add_offboard_args(p)
    p.add_argument("--cpu", type=int, default=None, metavar="N",
                   help="run on CPU N only (lockstep: give vehicle and offboard a core each)")
    p.set_defaults(func=run_offboard)


def add_offboard_args(p: argparse.ArgumentParser) -> None:
    """Options shared by ``offboard`` and ``run``."""
    p.add_argument("--mission", required=True, help="mission YAML file")
    p.add_argument("--out", default=None, help="output directory (default out/<mission>)")
    p.add_argument("--output", choices=("actuators", "attitude"), default="actuators",
                   help="actuators: full loop, HIL_ACTUATOR_CONTROLS (default); attitude: "
                        "position loop only, SET_ATTITUDE_TARGET")
    p.add_argument("--instance", type=int, default=0, help="adds N to every port (default 0)")
    p.add_argument("--port", type=int, default=LISTEN_PORT,
                   help="listen port (default %(default)s)")
    p.add_argument("--vehicle-port", type=int, default=VEHICLE_PORT,
                   help="the vehicle's port (default %(default)s)")
    p.add_argument("--check", action="store_true",
                   help="exit 1 when the mission's tolerances fail")
    p.add_argument("--connect-timeout", type=float, default=30.0, metavar="S",
                   help="wall seconds to wait for the vehicle (default %(default)s)")
    p.add_argument("--lost-timeout", type=float, default=5.0, metavar="S",
                   help="wall seconds without state before the vehicle counts as lost")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    add_telemetry_args(p)


def run_offboard(args: argparse.Namespace) -> int:
    """Fly; the exit status says how it went (see ``qfsitl.offboard.app``)."""
    try:
        mission = load_mission(args.mission)
        if args.cpu is not None:
            placement.pin_process(args.cpu)
    except (MissionError, ValueError) as exc:
        print(f"error: {exc}")
        return EXIT_BAD_INPUT
    out = Path(args.out) if args.out else Path("out") / Path(args.mission).stem
    opts = OffboardOptions(mission=mission, out_dir=out, instance=args.instance,
                           listen_port=args.port, vehicle_port=args.vehicle_port,
                           output=args.output, check=args.check,
                           connect_timeout_s=args.connect_timeout,
                           lost_timeout_s=args.lost_timeout, progress=not args.quiet)
    telemetry = open_telemetry(args, role="offboard", source="offboard")
    try:
        app = OffboardApp(opts, telemetry)
    except OSError as exc:
        telemetry.close()
        print(f"error: cannot open udp 127.0.0.1:{args.port + args.instance}: {exc}")
        return EXIT_BAD_INPUT
    install_signal_handlers(app)
    try:
        return app.run()
    finally:
        app.close()
        telemetry.close()
