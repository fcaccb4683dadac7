"""``qfsitl vehicle``: command-line options of the simulated MAVLink vehicle."""

from __future__ import annotations

import argparse
import dataclasses
import math
import signal
import sys

from qfsitl.compose.vehicle import VehicleSetup
from qfsitl.mavlink.frames import DEFAULT_HOME, Home
from qfsitl.mavlink.ids import SYSID_RANGE, sysid_for_instance, valid_sysid
from qfsitl.mavlink.ports import (
    ARDUPILOT_INSTANCE_STEP,
    ARDUPILOT_JSON_PORT_BASE,
    GCS_PORT,
    LOOPBACK,
    OFFBOARD_PORT_BASE,
    PX4_SIM_PORT_BASE,
    VEHICLE_GATE_PORT_BASE,
    VEHICLE_GCS_PORT_BASE,
    VEHICLE_OFFBOARD_PORT_BASE,
    ardupilot_json_port,
    px4_sim_port,
    vehicle_gate_port,
)
from qfsitl.mission import MissionError, load_mission
from qfsitl.runtime import phases, placement
from qfsitl.runtime.exit_codes import EXIT_BAD_INPUT, EXIT_INTERRUPTED
from qfsitl.runtime.options import (
    add_gcs_arg,
    add_link_impairment_args,
    add_signing_arg,
    link_impairment,
    real_time_factor,
    signing_key,
)
from qfsitl.runtime.telemetry import OpeningTelemetry, add_telemetry_args, disabled
from sim_vehicle.bridge.rates import DEFAULT_STACK_RATES, STACK_RATE_PROFILES
from sim_vehicle.flightstack.commander import CommanderConfig
from sim_vehicle.flightstack.qgc_plan import load_plan
from sim_vehicle.params import load_params
from sim_vehicle.process import VehicleOptions, VehicleProcess, install_signal_handlers
from sim_vehicle.sensors import NO_NOISE

BRIDGES = ("px4", "ardupilot")


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``vehicle`` subcommand."""
    p = sub.add_parser("vehicle")
    p.add_argument("--instance", type=int, default=0,
                   help="adds N to every port but the ground station's peer (default 0)")
    p.add_argument("--sysid", type=int, default=None, metavar="N",
                   help="MAVLink system id (default instance + 1, as PX4 SITL; the parameter "
                        "MAV_SYS_ID changes it at the next reboot)")
    p.add_argument("--mission", help="take vehicle, sensors, wind, rates, seed and start pose "
                                     "from this mission file")
    p.add_argument("--params", help="vehicle parameter YAML (default: Table I)")
    p.add_argument("--plan", metavar="FILE.plan",
                   help="QGroundControl .plan: the autopilot's waypoint plan, geofence and "
                        "rally points, stored at start (a ground station's plan; not a "
                        "--mission file)")
    p.add_argument("--lockstep", action="store_true",
                   help="advance simulated time only when the offboard answers")
    p.add_argument("--lockstep-timeout", type=float, default=VehicleOptions.lockstep_timeout_s,
                   metavar="S", help="wall seconds without an answer before running on in real "
                                     "time (default %(default)s)")
    p.add_argument("--lockstep-resend-ms", type=float,
                   default=VehicleOptions.lockstep_resend_s * 1e3, metavar="MS",
                   help="lockstep: wall milliseconds without an answer before the state is "
                        "sent again, then as often (0: never; default %(default)s)")
    p.add_argument("--speed", type=float, default=1.0,
                   help="real-time factor when not in lockstep (default 1)")
    p.add_argument("--rate", type=float, default=None,
                   help="control rate, Hz (default: the mission's, "
                        f"{VehicleSetup.control_rate_hz:g} without one)")
    p.add_argument("--physics-rate", type=float, default=None,
                   help="physics rate, Hz (default: the mission's, "
                        f"{VehicleSetup.physics_rate_hz:g} without one)")
    p.add_argument("--offboard-port", type=int, default=VEHICLE_OFFBOARD_PORT_BASE,
                   help="offboard link: listen port (default %(default)s)")
    p.add_argument("--offboard-peer-port", type=int, default=OFFBOARD_PORT_BASE,
                   help="offboard link: send-to port (default %(default)s)")
    p.add_argument("--gcs-port", type=int, default=VEHICLE_GCS_PORT_BASE,
                   help="ground-station link: listen port (default %(default)s)")
    p.add_argument("--gcs-peer-port", type=int, default=GCS_PORT,
                   help="ground-station link: send-to port without --gcs, the same for every "
                        "instance (default %(default)s)")
    add_gcs_arg(p)
    add_link_impairment_args(p)
    p.add_argument("--home", nargs=3, type=float, metavar=("LAT", "LON", "ALT"),
                   default=(DEFAULT_HOME.lat_deg, DEFAULT_HOME.lon_deg, DEFAULT_HOME.alt_amsl_m),
                   help="home position: degrees, degrees, m AMSL (default PX4's Zurich)")
    p.add_argument("--start", nargs=4, type=float, metavar=("X", "Y", "Z", "PSI_DEG"),
                   help="start pose in the paper's frame (z up); default: on the ground at home")
    p.add_argument("--failsafe-timeout", type=float,
                   default=CommanderConfig().setpoint_timeout_s, metavar="S",
                   help="simulated seconds without commands before the failsafe lands "
                        "(COM_OF_LOSS_T, default %(default)s)")
    p.add_argument("--seed", type=int, default=None, help="sensor noise seed")
    p.add_argument("--no-noise", action="store_true", help="sensors report the truth")
    p.add_argument("--hil-sensor", action="store_true",
                   help="also send HIL_SENSOR every period on the offboard link")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after this much simulated time")
    p.add_argument("--cpu", type=int, default=None, metavar="N",
                   help="run on CPU N only (lockstep: give vehicle and offboard a core each)")
    p.add_argument("--bridge", choices=BRIDGES, default=None,
                   help="be the physics of a real flight stack instead of a MAVLink vehicle: "
                        f"px4 (simulator_mavlink, TCP server on {PX4_SIM_PORT_BASE}+N) or "
                        f"ardupilot (SIM_JSON, UDP {ARDUPILOT_JSON_PORT_BASE}+"
                        f"{ARDUPILOT_INSTANCE_STEP}N); the stack is the clock and the flight "
                        "stack")
    p.add_argument("--lockstep-speed", type=float, default=None, metavar="F",
                   help="--lockstep (or --bridge px4): hold the lockstep to at most F x real "
                        "time (default: as fast as the offboard or PX4 answers; qfsitl run "
                        "--speed F, --stack-speed F set it)")
    p.add_argument("--stack-rates", choices=tuple(STACK_RATE_PROFILES),
                   default=DEFAULT_STACK_RATES,
                   help="--bridge: the stack's loop rates the bridge runs at (PX4's HIL_SENSOR, "
                        "ArduCopter's frames; qfsitl run --stack-rates sets it; default "
                        f"{DEFAULT_STACK_RATES})")
    p.add_argument("--companion-gate", type=float, default=None, metavar="HZ",
                   help="--bridge: a companion at HZ (its control rate) gates the clock: the "
                        "stack is never more than 1.5 periods ahead of the newest estimate the "
                        f"companion answered (it reports on udp {LOOPBACK}:"
                        f"{VEHICLE_GATE_PORT_BASE}+N; qfsitl run --stack sets it)")
    p.add_argument("--companion-gate-watch", action="store_true",
                   help="--companion-gate: only watch (count the companion's lags), never hold")
    add_signing_arg(p)
    add_telemetry_args(p)
    p.set_defaults(func=run_vehicle)


def _resend_s(args: argparse.Namespace) -> float:
    """``--lockstep-resend-ms`` in s: finite, >= 0 and below ``--lockstep-timeout``."""
    ms = args.lockstep_resend_ms
    if not (math.isfinite(ms) and 0.0 <= ms * 1e-3 < args.lockstep_timeout):
        raise ValueError(f"--lockstep-resend-ms {ms}: must be >= 0 and below "
                         f"--lockstep-timeout ({args.lockstep_timeout} s)")
    return ms * 1e-3


def _lockstep_speed(args: argparse.Namespace) -> float | None:
    """``--lockstep-speed``: a real-time factor, for a lockstep that takes one: the onboard
    vehicle's (``--lockstep``) or PX4's (``--bridge px4``); else a ValueError (ArduPilot
    paces itself, ``--speedup``; a real-time vehicle has ``--speed``)."""
    speed = real_time_factor("--lockstep-speed", args.lockstep_speed)
    if speed is not None and not (args.bridge == "px4"
                                  or (args.bridge is None and args.lockstep)):
        raise ValueError(f"--lockstep-speed {speed}: only with --lockstep or --bridge px4 "
                         "(ArduPilot paces itself: its --speedup; in real time: --speed)")
    return speed


def options_from_args(args: argparse.Namespace) -> tuple[VehicleOptions, VehicleSetup]:
    """Process options and the vehicle's setup (a mission supplies the defaults)."""
    real_time_factor("--speed", args.speed)
    opts = VehicleOptions(
        instance=args.instance, offboard_listen_port=args.offboard_port,
        offboard_peer_port=args.offboard_peer_port, gcs_listen_port=args.gcs_port,
        gcs_peer_port=args.gcs_peer_port, home=Home(*args.home), lockstep=args.lockstep,
        lockstep_timeout_s=args.lockstep_timeout, speed=args.speed, duration_s=args.duration,
        hil_sensor=args.hil_sensor, gcs_addrs=tuple(args.gcs), signing_key=signing_key(args),
        lockstep_resend_s=_resend_s(args), link_impairment=link_impairment(args),
        lockstep_speed=_lockstep_speed(args),
    )
    setup = VehicleSetup.from_mission(load_mission(args.mission)) if args.mission else \
        VehicleSetup()
    sysid = sysid_for_instance(args.instance) if args.sysid is None else args.sysid
    if not valid_sysid(sysid):
        lo, hi = SYSID_RANGE
        raise ValueError(f"system id {sysid} outside {lo}..{hi} (--sysid, or --instance + 1)")
    setup.commander = dataclasses.replace(setup.commander, sysid=sysid,
                                          setpoint_timeout_s=args.failsafe_timeout)
    if args.params:
        setup.params = load_params(args.params)
    if args.rate:
        setup.control_rate_hz = args.rate
    if args.physics_rate:
        setup.physics_rate_hz = args.physics_rate
    if args.start:
        x, y, z, psi = args.start
        setup.start_pos_m, setup.start_psi_rad = (x, y, z), math.radians(psi)
    if args.seed is not None:
        setup.seed = args.seed
    if args.no_noise:
        setup.sensors = NO_NOISE
    return opts, setup


def build_process(args: argparse.Namespace, opts: VehicleOptions, setup: VehicleSetup,
                  opening: OpeningTelemetry) -> VehicleProcess:
    """The vehicle process: the onboard flight stack and its links, or with ``--bridge`` a
    real flight stack's bridge as its partner (one loop either way). The onboard process is
    built while ``opening`` opens its zenoh session, and gets it after."""
    if not args.bridge:
        proc = setup.build_process(opts, disabled("vehicle"))
        proc.telemetry = opening.result()
        return proc
    rates = STACK_RATE_PROFILES[args.stack_rates]
    # ArduPilot sends servo frames at its SIM_RATE_HZ and adapts that rate to the time each
    # reply reports (SIM_JSON ``adjust_frame_time``): one physics step per frame, at the frame
    # rate ``qfsitl run`` gives ArduCopter (``StackRates.ardupilot_frame_rate_hz`` of
    # ``--stack-rates``). RK4 steps of 1.25 ms (1 ms) on the 5 ms motor lag: h/τ ≤ 0.25,
    # inside RK4's 2.79.
    if args.bridge == "ardupilot" and not args.physics_rate:  # one step per servo frame
        setup.physics_rate_hz = float(rates.ardupilot_frame_rate_hz)
    return setup.build_bridge_process(opts, opening.result(), args.bridge,
                                      px4_imu_rate_hz=rates.px4_imu_rate_hz,
                                      px4_position_rate_hz=rates.px4_position_rate_hz,
                                      ardupilot_extnav_rate_hz=rates.ardupilot_extnav_rate_hz,
                                      companion_gate_hz=_gate_rate(args),
                                      gate_hold=not args.companion_gate_watch)


def _gate_rate(args: argparse.Namespace) -> float | None:
    """``--companion-gate HZ``: finite and > 0 (else a ValueError), or None."""
    hz = args.companion_gate
    if hz is not None and not (math.isfinite(hz) and hz > 0.0):
        raise ValueError(f"--companion-gate {hz}: must be a rate > 0 Hz")
    return hz


def listen_ports(args: argparse.Namespace, opts: VehicleOptions) -> list[str]:
    """The ports the process binds, as ``udp 127.0.0.1:P`` / ``tcp 127.0.0.1:P``."""
    gate = [] if args.companion_gate is None else [
        f"udp {LOOPBACK}:{vehicle_gate_port(opts.instance)}"]
    if args.bridge == "px4":
        return [f"tcp {LOOPBACK}:{px4_sim_port(opts.instance)}", *gate]
    if args.bridge == "ardupilot":
        return [f"udp {LOOPBACK}:{ardupilot_json_port(opts.instance)}", *gate]
    return [f"udp {LOOPBACK}:{opts.port(opts.offboard_listen_port)}",
            f"udp {LOOPBACK}:{opts.port(opts.gcs_listen_port)}"]


def banner(args: argparse.Namespace, opts: VehicleOptions, proc: VehicleProcess) -> str:
    """The line that says what the process listens on."""
    gate = "" if args.companion_gate is None else (
        f", companion gate on udp {LOOPBACK}:{vehicle_gate_port(opts.instance)}"
        + (" (watch only)" if args.companion_gate_watch else ""))
    if args.bridge == "px4":
        return (f"qfsitl vehicle {opts.instance}: PX4 bridge, simulator_mavlink on tcp "
                f"{LOOPBACK}:{px4_sim_port(opts.instance)} (PX4 connects){gate}")
    if args.bridge == "ardupilot":
        return (f"qfsitl vehicle {opts.instance}: ArduPilot bridge, JSON physics on udp "
                f"{LOOPBACK}:{ardupilot_json_port(opts.instance)}{gate}")
    return (f"qfsitl vehicle {opts.instance} (system {proc.sysid}): offboard link udp "
            f"{LOOPBACK}:{opts.port(opts.offboard_listen_port)} -> "
            f"{opts.port(opts.offboard_peer_port)}, ground station udp {LOOPBACK}:"
            f"{opts.port(opts.gcs_listen_port)} -> "
            f"{', '.join(str(port) for _, port in opts.ground_stations())}, "
            f"{'lockstep' if opts.lockstep else 'real time'}")


def run_vehicle(args: argparse.Namespace) -> int:
    """Run the vehicle until SIGINT/SIGTERM (or ``--duration``): EXIT_OK, its normal end, with
    its counters printed; EXIT_INTERRUPTED if the signal comes before it is up."""
    early: list[int] = []  # signals while it is being built: noted, acted on once it is up
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, _frame: early.append(signum))
    try:
        opts, setup = options_from_args(args)
        plans = load_plan(args.plan, opts.home) if args.plan else None
        _gate_rate(args)
        if args.cpu is not None:
            placement.pin_process(args.cpu)
    except (MissionError, ValueError) as exc:
        print(f"error: {exc}")
        return EXIT_BAD_INPUT
    phases.mark("vehicle", "imports")
    opening = OpeningTelemetry(args, role="vehicle", source="vehicle")  # while it is built
    try:
        proc = build_process(args, opts, setup, opening)
    except OSError as exc:
        opening.result().close()
        print(f"error: cannot open the {'bridge' if args.bridge else 'vehicle'}'s ports "
              f"({', '.join(listen_ports(args, opts))}): {exc}")
        return EXIT_BAD_INPUT
    phases.mark("vehicle", "zenoh")  # what is left of its wait
    if plans is not None and not args.bridge:
        proc.flight.missions.load(plans)
    install_signal_handlers(proc)
    if early:
        proc.close()
        print("qfsitl vehicle: interrupted while starting", file=sys.stderr)
        return EXIT_INTERRUPTED
    print(banner(args, opts, proc), flush=True)
    phases.mark("vehicle", "sockets")
    return proc.run()
