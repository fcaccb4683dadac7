"""``qfsitl offboard``: command-line options of the offboard controller process."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from qfsitl.apps.offboard.app import OffboardApp, OffboardOptions, install_signal_handlers
from qfsitl.mavlink.ports import LOOPBACK
from qfsitl.mission import Mission, MissionError, load_mission
from qfsitl.runtime import phases, placement
from qfsitl.runtime.exit_codes import EXIT_BAD_INPUT
from qfsitl.runtime.options import (
    STACK_RATE_HZ,
    add_link_impairment_args,
    add_offboard_args,
    link_impairment,
    signing_key,
    stack_instance_error,
)
from qfsitl.runtime.plot_workers import PlotWorkers
from qfsitl.runtime.telemetry import OpeningTelemetry, open_telemetry

if TYPE_CHECKING:  # the companion (and its scipy.signal) is imported by --stack only
    from qfsitl.apps.offboard.companion import StackCompanion


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``offboard`` subcommand."""
    p = sub.add_parser("offboard")
    add_offboard_args(p)
    p.add_argument("--cpu", type=int, default=None, metavar="N",
                   help="run on CPU N only (lockstep: give vehicle and offboard a core each)")
    p.add_argument("--lockstep", action="store_true",
                   help="the vehicle runs in lockstep: an answer waits for the truth of the "
                        "period before, which the vehicle's resend brings when it was lost "
                        "(qfsitl run says so unless --realtime)")
    p.add_argument("--companion-gate", action="store_true",
                   help="--stack: report each estimate done to the bridged vehicle's companion "
                        "gate (qfsitl vehicle --companion-gate), which holds the simulated clock "
                        "for the companion (qfsitl run --stack sets it)")
    add_link_impairment_args(p)
    p.set_defaults(func=run_offboard)


def run_companion(args: argparse.Namespace, mission: Mission, out: Path) -> int:
    """Fly a real flight stack as its companion computer (its module imported here: the
    attitude-step identification's scipy.signal is a second of ``qfsitl offboard``'s
    start-up that a flight of the simulated stack does not need)."""
    from qfsitl.apps.offboard.companion import CompanionOptions, StackCompanion

    why = stack_instance_error(args.stack, args.instance)
    if why:
        print(f"error: {why}")
        return EXIT_BAD_INPUT
    opts = CompanionOptions(mission=mission, out_dir=out, stack=args.stack,
                            instance=args.instance, sysid=args.sysid, check=args.check,
                            rate_hz=args.rate or STACK_RATE_HZ,
                            lost_timeout_s=args.lost_timeout, progress=not args.quiet,
                            log_format=args.format, attitude_steps=args.attitude_steps,
                            companion_gate=args.companion_gate, plots=args.plots)
    # forked before any thread (zenoh's): matplotlib is imported while the stack boots, the
    # plots drawn side by side after the flight
    workers = PlotWorkers() if args.plots else None
    telemetry = open_telemetry(args, role="offboard", source="offboard")
    try:
        app = StackCompanion(opts, telemetry, plot_workers=workers)
    except ValueError as exc:
        if workers is not None:
            workers.close()
        telemetry.close()
        print(f"error: {exc}")
        return EXIT_BAD_INPUT
    return _fly(app, telemetry)


def _fly(app: OffboardApp | StackCompanion, telemetry: Any) -> int:
    """Run the app with the signal handlers; always release it and its telemetry."""
    install_signal_handlers(app)
    try:
        return app.run()
    finally:
        app.close()
        telemetry.close()


def run_offboard(args: argparse.Namespace) -> int:
    """Fly; the exit status says how it went (see ``qfsitl.apps.offboard.app``)."""
    try:
        mission = load_mission(args.mission)
        key = signing_key(args)
        impairment = link_impairment(args)
        if args.cpu is not None:
            placement.pin_process(args.cpu)
    except (MissionError, ValueError) as exc:
        print(f"error: {exc}")
        return EXIT_BAD_INPUT
    out = Path(args.out) if args.out else Path("out") / Path(args.mission).stem
    if args.stack != "qfsitl":
        return run_companion(args, mission, out)
    opts = OffboardOptions(mission=mission, out_dir=out, instance=args.instance,
                           listen_port=args.port, vehicle_port=args.vehicle_port,
                           output=args.output, check=args.check,
                           connect_timeout_s=args.connect_timeout,
                           lost_timeout_s=args.lost_timeout, progress=not args.quiet,
                           target_system=args.sysid, lockstep=args.lockstep,
                           link_impairment=impairment, signing_key=key,
                           log_format=args.format, plots=args.plots)
    # forked before any thread: matplotlib is imported while the kernels load (qfsitl run:
    # before the flight, which needs both cores), the plots drawn by them after it
    workers = PlotWorkers() if args.plots else None
    opening = OpeningTelemetry(args, role="offboard", source="offboard")  # while kernels load
    try:
        app = OffboardApp(opts, plot_workers=workers)
    except OSError as exc:
        if workers is not None:
            workers.close()
        opening.result().close()
        print(f"error: cannot open udp {LOOPBACK}:{opts.listen_port_n}: {exc}")
        return EXIT_BAD_INPUT
    phases.mark("offboard", "sockets")
    telemetry = app.telemetry = opening.result()
    phases.mark("offboard", "zenoh")  # what is left of its wait
    return _fly(app, telemetry)
