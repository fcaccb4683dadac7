"""``qfsitl vehicle``: command-line options of the simulated MAVLink vehicle."""

from __future__ import annotations

import argparse
import math

from qfsitl.mavlink.frames import DEFAULT_HOME, Home
from qfsitl.mission import MissionError, load_mission
from qfsitl.sim import placement, setup
from qfsitl.sim.telemetry import add_telemetry_args, open_telemetry
from sim_vehicle.app import (
    GCS_LISTEN_PORT,
    GCS_PEER_PORT,
    OFFBOARD_LISTEN_PORT,
    OFFBOARD_PEER_PORT,
    VehicleApp,
    VehicleOptions,
    install_signal_handlers,
)
from sim_vehicle.params import load_params
from sim_vehicle.sensors import SensorConfig


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``vehicle`` subcommand."""
    p = sub.add_parser("vehicle", help="run the simulated quadrotor as a MAVLink 2 vehicle")
    p.add_argument("--instance", type=int, default=0, help="adds N to every port (default 0)")
    p.add_argument("--mission", help="take vehicle, sensors, wind, rates, seed and start pose "
                                     "from this mission file")
    p.add_argument("--params", help="vehicle parameter YAML (default: Table I)")
    p.add_argument("--lockstep", action="store_true",
                   help="advance simulated time only when the offboard answers")
    p.add_argument("--lockstep-timeout", type=float, default=0.5, metavar="S",
                   help="wall seconds without an answer before running on in real time")
    p.add_argument("--speed", type=float, default=1.0,
                   help="real-time factor when not in lockstep (default 1)")
    p.add_argument("--rate", type=float, default=None, help="control rate, Hz (default 250)")
    p.add_argument("--physics-rate", type=float, default=None, help="physics rate, Hz")
    p.add_argument("--offboard-port", type=int, default=OFFBOARD_LISTEN_PORT,
                   help="offboard link: listen port (default %(default)s)")
    p.add_argument("--offboard-peer-port", type=int, default=OFFBOARD_PEER_PORT,
                   help="offboard link: send-to port (default %(default)s)")
    p.add_argument("--gcs-port", type=int, default=GCS_LISTEN_PORT,
                   help="ground-station link: listen port (default %(default)s)")
    p.add_argument("--gcs-peer-port", type=int, default=GCS_PEER_PORT,
                   help="ground-station link: send-to port (default %(default)s)")
    p.add_argument("--home", nargs=3, type=float, metavar=("LAT", "LON", "ALT"),
                   default=(DEFAULT_HOME.lat_deg, DEFAULT_HOME.lon_deg, DEFAULT_HOME.alt_amsl_m),
                   help="home position: degrees, degrees, m AMSL (default PX4's Zurich)")
    p.add_argument("--start", nargs=4, type=float, metavar=("X", "Y", "Z", "PSI_DEG"),
                   help="start pose in the paper's frame (z up); default: on the ground at home")
    p.add_argument("--failsafe-timeout", type=float, default=0.5, metavar="S",
                   help="simulated seconds without commands before the failsafe lands")
    p.add_argument("--seed", type=int, default=None, help="sensor noise seed")
    p.add_argument("--no-noise", action="store_true", help="sensors report the truth")
    p.add_argument("--hil-sensor", action="store_true",
                   help="also send HIL_SENSOR every period on the offboard link")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after this much simulated time")
    p.add_argument("--cpu", type=int, default=None, metavar="N",
                   help="run on CPU N only (lockstep: give vehicle and offboard a core each)")
    add_telemetry_args(p)
    p.set_defaults(func=run_vehicle)


def options_from_args(args: argparse.Namespace) -> VehicleOptions:
    """Vehicle options from the command line (a mission supplies the defaults)."""
    opts = VehicleOptions(
        instance=args.instance, offboard_listen_port=args.offboard_port,
        offboard_peer_port=args.offboard_peer_port, gcs_listen_port=args.gcs_port,
        gcs_peer_port=args.gcs_peer_port, home=Home(*args.home), lockstep=args.lockstep,
        lockstep_timeout_s=args.lockstep_timeout, speed=args.speed,
        failsafe_timeout_s=args.failsafe_timeout, duration_s=args.duration,
        hil_sensor=args.hil_sensor,
    )
    if args.mission:
        m = load_mission(args.mission)
        opts.params = setup.vehicle_params(m)
        opts.sensors = setup.sensor_config(m)
        opts.wind = setup.wind_config(m)
        opts.seed = m.seed
        opts.control_rate_hz = m.controller.rate_hz
        opts.physics_rate_hz = m.vehicle.physics_rate_hz
        opts.start_pos_m, opts.start_psi_rad = setup.start_pose(m)
    if args.params:
        opts.params = load_params(args.params)
    if args.rate:
        opts.control_rate_hz = args.rate
    if args.physics_rate:
        opts.physics_rate_hz = args.physics_rate
    if args.start:
        x, y, z, psi = args.start
        opts.start_pos_m, opts.start_psi_rad = (x, y, z), math.radians(psi)
    if args.seed is not None:
        opts.seed = args.seed
    if args.no_noise:
        opts.sensors = SensorConfig(noise=False)
    return opts


def run_vehicle(args: argparse.Namespace) -> int:
    """Run the vehicle until SIGINT/SIGTERM (or ``--duration``)."""
    try:
        opts = options_from_args(args)
        if args.cpu is not None:
            placement.pin_process(args.cpu)
    except (MissionError, ValueError) as exc:
        print(f"error: {exc}")
        return 2
    telemetry = open_telemetry(args, role="vehicle", source="vehicle")
    try:
        app = VehicleApp(opts, telemetry)
    except OSError as exc:
        telemetry.close()
        print(f"error: cannot open the vehicle's UDP ports: {exc}")
        return 2
    install_signal_handlers(app)
    print(f"qfsitl vehicle {opts.instance}: offboard link udp 127.0.0.1:"
          f"{opts.port(opts.offboard_listen_port)} -> {opts.port(opts.offboard_peer_port)}, "
          f"ground station udp 127.0.0.1:{opts.port(opts.gcs_listen_port)} -> "
          f"{opts.port(opts.gcs_peer_port)}, {'lockstep' if opts.lockstep else 'real time'}",
          flush=True)
    return app.run()
