"""``qfsitl run``: vehicle and offboard as two processes, like ArduPilot's sim_vehicle.py.

Starts ``qfsitl vehicle`` (lockstep by default, each process pinned to a core of its own:
:mod:`qfsitl.runtime.placement`) and, at once beside it, ``qfsitl offboard`` with
matching options, which waits for the vehicle's heartbeat (the two start up side by side; the
vehicle's output after its banner goes to ``<out>/vehicle.log``);
forwards Ctrl-C (SIGINT) and SIGTERM to the offboard, which hands the vehicle to its failsafe
and writes its files; always stops both by their process ids; returns the offboard's exit
status.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterable, Iterator
from pathlib import Path

from qfsitl.mavlink.ports import (
    FOXGLOVE_PORT,
    LOOPBACK,
    ardupilot_mavlink_port,
    gcs_port,
    vehicle_gcs_port,
    with_instance,
    ws_url,
)
from qfsitl.mission import MissionError, load_mission
from qfsitl.runtime import flightstacks, phases, placement
from qfsitl.runtime.exit_codes import EXIT_BAD_INPUT, EXIT_INTERRUPTED, EXIT_VEHICLE_LOST
from qfsitl.runtime.options import (
    STACK_RATE_HZ,
    add_gcs_arg,
    add_link_impairment_args,
    add_offboard_args,
    gcs_args,
    link_impairment,
    link_impairment_args,
    real_time_factor,
    signing_key,
    stack_instance_error,
)
from qfsitl.runtime.ports import port_free
from qfsitl.runtime.telemetry import vehicle_name
from sim_vehicle.bridge.rates import DEFAULT_STACK_RATES, STACK_RATE_PROFILES

READY_TIMEOUT_S = 60.0
#: ``--companion-gate``: the gate holds the clock, only watches, or is not there
GATE_MODES = ("hold", "watch", "off")


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``run`` subcommand."""
    p = sub.add_parser("run")
    add_offboard_args(p)
    p.add_argument("--realtime", action="store_true",
                   help="vehicle in real time instead of lockstep")
    p.add_argument("--speed", type=float, default=None, metavar="F",
                   help="real-time factor: with --realtime the vehicle's pace (default 1); "
                        "in lockstep at most F x real time (default: as fast as both go; "
                        "qfsitl vehicle --lockstep-speed)")
    p.add_argument("--no-pin", action="store_true",
                   help="lockstep: let the OS place vehicle and offboard (default: a core "
                        "each, see qfsitl.runtime.placement)")
    add_gcs_arg(p)
    add_link_impairment_args(p)
    p.add_argument("--vehicle-arg", action="append", default=[], metavar="ARG",
                   help="extra argument for qfsitl vehicle (repeatable), "
                        "e.g. --vehicle-arg=--hil-sensor")
    p.add_argument("--px4-dir", default=None, metavar="DIR",
                   help="--stack px4: the PX4 SITL build (bin/px4, etc/; default "
                        "$QFSITL_PX4_DIR or $QFSITL_FLIGHTSTACKS/px4)")
    p.add_argument("--ardupilot-bin", default=None, metavar="FILE",
                   help="--stack ardupilot: the ArduCopter SITL binary (default "
                        "$QFSITL_ARDUPILOT_BIN or $QFSITL_FLIGHTSTACKS/ardupilot/arducopter)")
    p.add_argument("--record", default=None, metavar="FILE.mcap",
                   help="also record the flight's telemetry (qfsitl record, started first and "
                        "stopped last, in the same network namespace with --stack)")
    p.add_argument("--foxglove", nargs="?", type=int, const=FOXGLOVE_PORT, default=None,
                   metavar="PORT",
                   help=f"also serve the flight live to Foxglove on ws://{LOOPBACK}:PORT "
                        f"(qfsitl foxglove, default port {FOXGLOVE_PORT}; its output in "
                        "<out>/foxglove.log)")
    p.add_argument("--stack-speed", type=float, default=None, metavar="F",
                   help="--stack: cap the flight at F x real time (ArduPilot --speedup, PX4 "
                        "the bridge's lockstep pace); default: as fast as the slowest of stack, "
                        "bridge and companion goes; 1 for a person watching")
    p.add_argument("--stack-rates", choices=tuple(STACK_RATE_PROFILES),
                   default=DEFAULT_STACK_RATES,
                   help="--stack: the stack's loop rates (sim_vehicle.bridge.rates."
                        f"STACK_RATE_PROFILES; default {DEFAULT_STACK_RATES}: the least CPU; "
                        "paper: faster loops, as qfsitl paper --stack flies)")
    p.add_argument("--companion-gate", choices=GATE_MODES, default="hold",
                   help="--stack: the companion in the lockstep (sim_vehicle.bridge."
                        "companion_gate): hold (default: the clock waits for the companion, "
                        "never more than 1.5 control periods ahead of its newest answer), watch "
                        "(only count its lags: the companion on the wall clock) or off")
    p.set_defaults(func=run_both)


def _pump(stream: Iterable[str], log_path: Path) -> None:
    with open(log_path, "a", encoding="utf-8") as log:
        for line in stream:
            log.write(line)
            log.flush()


def _telemetry_args(args: argparse.Namespace) -> list[str]:
    out = []
    if args.no_telemetry:
        out.append("--no-telemetry")
    if args.name:
        out += ["--name", args.name]
    if args.zenoh_config:
        out += ["--zenoh-config", args.zenoh_config]
    return out


def _sysid_args(args: argparse.Namespace) -> list[str]:
    """``--sysid N`` when one was given (default: the vehicle's instance + 1)."""
    return [] if args.sysid is None else ["--sysid", str(args.sysid)]


def _signing_args(args: argparse.Namespace) -> list[str]:
    """``--signing-key FILE`` for both processes when one was given."""
    return [] if args.signing_key is None else ["--signing-key", args.signing_key]


def _gate_args(args: argparse.Namespace) -> list[str]:
    """The vehicle's ``--companion-gate HZ`` (the companion's control rate) for
    ``--companion-gate hold|watch``."""
    if args.companion_gate == "off":
        return []
    rate = ["--companion-gate", str(args.rate or STACK_RATE_HZ)]
    return rate + (["--companion-gate-watch"] if args.companion_gate == "watch" else [])


def _cpu_args(args: argparse.Namespace, which: int) -> list[str]:
    """``--cpu N`` for the vehicle (``which`` 0) or the offboard (1) in lockstep."""
    if args.realtime or args.no_pin:
        return []
    return placement.cpu_options(args.instance)[which]


def vehicle_command(args: argparse.Namespace) -> list[str]:
    """The ``qfsitl vehicle`` command line for these options."""
    cmd = [sys.executable, "-m", "qfsitl", "vehicle", "--mission", args.mission,
           "--instance", str(args.instance)]
    if args.stack != "qfsitl":
        capped = args.stack_speed is not None
        pace = ["--lockstep-speed", str(args.stack_speed)] if capped and args.stack == "px4" \
            else []
        speed = ["--speed", str(args.stack_speed)] if capped else []
        return [*cmd, "--bridge", args.stack, "--stack-rates", args.stack_rates, *speed, *pace,
                *_gate_args(args), *_telemetry_args(args), *args.vehicle_arg]
    cmd += ["--offboard-port", str(args.vehicle_port), "--offboard-peer-port", str(args.port),
            *_sysid_args(args), *_signing_args(args)]
    if args.realtime:  # without --speed the vehicle's own default (real time)
        cmd += [] if args.speed is None else ["--speed", str(args.speed)]
    else:
        cmd += ["--lockstep"] + ([] if args.speed is None else
                                 ["--lockstep-speed", str(args.speed)])
    return (cmd + gcs_args(args.gcs) + link_impairment_args(args) + _cpu_args(args, 0)
            + _telemetry_args(args) + list(args.vehicle_arg))


def offboard_command(args: argparse.Namespace) -> list[str]:
    """The ``qfsitl offboard`` command line for these options."""
    cmd = [sys.executable, "-m", "qfsitl", "offboard", "--mission", args.mission,
           "--instance", str(args.instance), "--port", str(args.port),
           "--vehicle-port", str(args.vehicle_port), "--output", args.output,
           "--connect-timeout", str(args.connect_timeout),
           "--lost-timeout", str(args.lost_timeout)]
    if args.out:
        cmd += ["--out", args.out]
    cmd += ["--format", args.format]
    cmd += [] if args.plots else ["--no-plots"]
    cmd += _sysid_args(args)  # the vehicle's, or the stack's (a companion flies that one)
    if args.stack == "qfsitl":
        cmd += _signing_args(args)
    if args.check:
        cmd.append("--check")
    if args.quiet:
        cmd.append("--quiet")
    if args.stack != "qfsitl":
        cmd += ["--stack", args.stack] + (["--rate", str(args.rate)] if args.rate else [])
        cmd += ["--attitude-steps"] if args.attitude_steps else []
        cmd += [] if args.companion_gate == "off" else ["--companion-gate"]
        return cmd + _telemetry_args(args)
    lockstep = [] if args.realtime else ["--lockstep"]
    return cmd + lockstep + link_impairment_args(args) + _cpu_args(args, 1) + _telemetry_args(args)


def stop(proc: subprocess.Popen, sig: int = signal.SIGTERM, timeout_s: float = 5.0, *,
         group: bool = False) -> int:
    """Stop one child by its pid (``group``: its whole process group, for a child started
    in a session of its own that starts more): ``sig``, then SIGKILL after ``timeout_s``."""
    kill = os.killpg if group else os.kill
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            kill(proc.pid, sig)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                kill(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode


@contextlib.contextmanager
def _forwarding(target: list[subprocess.Popen]) -> Iterator[list[int]]:
    """While inside: SIGINT/SIGTERM go to ``target[0]`` (the offboard) instead of us."""
    received: list[int] = []

    def handler(signum: int, _frame: object) -> None:
        received.append(signum)
        if target and target[0].poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(target[0].pid, signal.SIGINT)

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield received
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _start_stack(args: argparse.Namespace, out_dir: Path) -> subprocess.Popen:
    """The real flight stack of ``--stack``, its files in ``<out>/<stack>/``."""
    workdir = (out_dir / args.stack).resolve()
    workdir.mkdir(parents=True, exist_ok=True)
    rates = STACK_RATE_PROFILES[args.stack_rates]
    if args.stack == "px4":
        params = flightstacks.px4_params()
        params.update(flightstacks.px4_rates_params(rates))
        if args.sysid is not None:
            params["MAV_SYS_ID"] = str(args.sysid)
        cmd = flightstacks.px4_command(workdir, args.instance, params,
                                       speed=flightstacks.px4_speed_factor(args.stack_speed),
                                       px4=args.px4_dir)
        where = (f"UDP {LOOPBACK}:{gcs_port()} (PX4 sends its GCS link there from "
                 f"{vehicle_gcs_port(args.instance)})")
    else:
        defaults = flightstacks.ardupilot_defaults(args.ardupilot_bin)
        defaults.append(flightstacks.ardupilot_rates_file(workdir, rates))
        if args.sysid is not None:
            defaults.append(flightstacks.ardupilot_sysid_file(workdir, args.sysid))
        cmd = flightstacks.ardupilot_command(workdir, args.instance, defaults,
                                             speedup=flightstacks.ardupilot_speedup(
                                                 args.stack_speed),
                                             ardupilot=args.ardupilot_bin,
                                             frame_rate_hz=rates.ardupilot_frame_rate_hz)
        where = f"TCP {LOOPBACK}:{ardupilot_mavlink_port(args.instance, serial=1)} (SERIAL1)"
    proc = cmd.start()
    print(f"{args.stack} started (pid {proc.pid}, log {cmd.log}); a ground station connects "
          f"inside this network namespace on {where}, e.g. nsenter --net=/proc/{proc.pid}"
          f"/ns/net mavproxy.py --master=...", flush=True)
    return proc


def _out_dir(args: argparse.Namespace) -> Path:
    """The run's output directory (``--out``, else ``out/<mission>``)."""
    return Path(args.out) if args.out else Path("out") / Path(args.mission).stem


def _place_px4_steps(args: argparse.Namespace) -> None:
    """The attitude steps' path through PX4 (``qfsitl.compose.px4_cascade``) from its ULog,
    into metrics.json, once PX4 has stopped (its logger writes as it goes; a SIGTERM may cut
    the log's last buffer, long after the steps at the flight's start)."""
    try:  # an afterword to a flight already written: it never costs the run its status
        from qfsitl.compose.px4_cascade import annotate_metrics

        out_dir = _out_dir(args)
        loop_hz = STACK_RATE_PROFILES[args.stack_rates].px4_imu_rate_hz
        lines = annotate_metrics(out_dir / "metrics.json", out_dir / args.stack, loop_hz)
    except Exception as exc:  # reported: the flight's files stand
        lines = [f"warning: the attitude steps not placed in PX4's log ({exc!r})"]
    for line in lines:
        print(line, flush=True)


def _port_in_use(args: argparse.Namespace) -> str | None:
    """The first of the ports the vehicle and the offboard of ``qfsitl run`` will bind that
    another process holds now (checked before either starts, so a second run on an instance
    in use says so in one line; the processes' own binds stay the authority), or None."""
    n = args.instance
    for what, port in (("the vehicle's offboard link", with_instance(args.vehicle_port, n)),
                       ("the vehicle's ground-station link", vehicle_gcs_port(n)),
                       ("the offboard's port", with_instance(args.port, n))):
        if not port_free(port):
            return f"udp {LOOPBACK}:{port} ({what})"
    return None


def run_both(args: argparse.Namespace) -> int:
    """Start both (and the flight stack of ``--stack``), wait for the offboard, stop them
    all; the offboard's exit status."""
    try:  # a bad mission or option stops before anything starts, with a one-line message
        load_mission(args.mission)
        link_impairment(args)
        signing_key(args)
        real_time_factor("--speed", args.speed)
        real_time_factor("--stack-speed", args.stack_speed)
        if args.stack != "qfsitl" and args.speed is not None:
            raise ValueError(f"--speed {args.speed}: for qfsitl's own vehicle; with --stack "
                             "the flight's cap is --stack-speed")
    except (MissionError, ValueError) as exc:
        print(f"error: {exc}")
        return EXIT_BAD_INPUT
    if args.stack == "qfsitl" and (busy := _port_in_use(args)):
        print(f"error: instance {args.instance} is in use: {busy} is bound by another process "
              "(another qfsitl vehicle or run? a free --instance)")
        return EXIT_BAD_INPUT
    stack: subprocess.Popen | None = None
    if args.stack != "qfsitl":
        why = (stack_instance_error(args.stack, args.instance)
               or flightstacks.missing(args.stack, args.px4_dir, args.ardupilot_bin))
        if why:
            print(f"error: {why}")
            return EXIT_BAD_INPUT
        if not flightstacks.in_loopback_netns():
            try:  # the stacks bind every interface: only ever in a loopback-only namespace
                flightstacks.reexec_in_netns([sys.executable, "-m", "qfsitl", *sys.argv[1:]])
            except (RuntimeError, OSError) as exc:
                print(f"error: {exc}")
                return EXIT_BAD_INPUT
        out_dir = _out_dir(args)
        stack = _start_stack(args, out_dir)
    recorder = _start_recorder(args) if args.record else None
    foxglove = _start_foxglove(args) if args.foxglove is not None else None
    try:
        if recorder is not None and not _wait_for(recorder, Path(f"{args.record}.log"),
                                                  "recording"):
            print(f"error: the recorder did not start (see {args.record}.log)")
            return EXIT_BAD_INPUT
        if foxglove is not None and not _wait_for(foxglove, _foxglove_log(args),
                                                  "foxglove server"):
            print(f"error: the Foxglove server did not start (see {_foxglove_log(args)})")
            return EXIT_BAD_INPUT
        if foxglove is not None:
            print(f"foxglove: {ws_url(args.foxglove)} (layout docs/foxglove-layout.json)")
        rc = _run_vehicle_and_offboard(args, stack)
        if stack is not None and args.stack == "px4" and args.attitude_steps:
            _place_px4_steps(args)
        return rc
    finally:
        if foxglove is not None:
            stop(foxglove, signal.SIGINT, 10.0)
        if stack is not None:  # stopped already, unless the vehicle never started
            stop(stack, group=True)
        if recorder is not None:
            stop(recorder, signal.SIGINT, 30.0)
            print(f"recording: {args.record}")


def _start_recorder(args: argparse.Namespace) -> subprocess.Popen:
    """``qfsitl record`` for this run's vehicle, its output in ``FILE.mcap.log``."""
    cmd = [sys.executable, "-m", "qfsitl", "record", "--out", args.record, "--vehicle",
           vehicle_name(args)]
    if args.zenoh_config:
        cmd += ["--zenoh-config", args.zenoh_config]
    with open(f"{args.record}.log", "w", encoding="utf-8") as log:
        return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)


def _foxglove_log(args: argparse.Namespace) -> Path:
    out_dir = _out_dir(args)
    return out_dir / "foxglove.log"


def _start_foxglove(args: argparse.Namespace) -> subprocess.Popen:
    """``qfsitl foxglove --port PORT``, its output in ``<out>/foxglove.log``."""
    cmd = [sys.executable, "-m", "qfsitl", "foxglove", "--port", str(args.foxglove)]
    if args.zenoh_config:
        cmd += ["--zenoh-config", args.zenoh_config]
    log_path = _foxglove_log(args)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "w", encoding="utf-8") as log:
        return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)


def _wait_for(proc: subprocess.Popen, log: Path, text: str,
              timeout_s: float = READY_TIMEOUT_S) -> bool:
    """Wait until ``text`` is in ``log``, the output of ``proc`` (False if it ends first)."""
    limit = time.monotonic() + timeout_s
    while time.monotonic() < limit and proc.poll() is None:
        if log.exists() and text in log.read_text(errors="replace"):
            return True
        time.sleep(0.1)
    return False


#: wall s between looks at the flight stack while the offboard flies
STACK_WATCH_S = 0.5


def wait_offboard(offboard: subprocess.Popen, stack: subprocess.Popen | None,
                  stack_dir: Path) -> int:
    """The offboard's exit status; a ``stack`` that ends first (it did not start, e.g. a
    PX4 of the same instance running already, or it died) leaves nothing to fly: the
    offboard is stopped at once, not left waiting out its timeouts, and the vehicle is
    reported lost."""
    while True:
        try:
            return offboard.wait(STACK_WATCH_S)
        except subprocess.TimeoutExpired:
            if stack is None or stack.poll() is None or offboard.poll() is not None:
                continue  # (an offboard that ended meanwhile gives its own status)
        print(f"error: the flight stack exited (status {stack.returncode}) while the offboard "
              f"was flying or waiting for it; its log is in {stack_dir}", flush=True)
        stop(offboard, signal.SIGINT, 15.0)
        return EXIT_VEHICLE_LOST


def _run_vehicle_and_offboard(args: argparse.Namespace,
                              stack: subprocess.Popen | None = None) -> int:
    """The vehicle and the offboard (beside ``stack``, started already); the offboard's
    exit status. They stop in order: the offboard, the stack, the vehicle. The stack goes
    before its physics: ArduCopter's SITL notes a SIGTERM in its main loop
    (``HAL_SITL::exit_signal_handler`` sets ``Scheduler::_should_exit``), which does not run
    while ``SIM_JSON::recv_fdm`` waits for a physics frame that a stopped bridge never sends:
    it would sit out ``stop``'s timeout and be killed."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    vehicle = subprocess.Popen(vehicle_command(args), stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True, env=env,
                               start_new_session=True)
    offboard_box: list[subprocess.Popen] = []
    pump: threading.Thread | None = None
    try:
        with _forwarding(offboard_box) as received:
            # the offboard starts now, not once the vehicle is up: the two start-ups (imports,
            # kernel loads) run side by side, a core each; it waits for the vehicle's heartbeat
            offboard = subprocess.Popen(offboard_command(args), env=env, start_new_session=True)
            offboard_box.append(offboard)
            ready = False
            limit = time.monotonic() + READY_TIMEOUT_S
            assert vehicle.stdout is not None
            while time.monotonic() < limit and not received:
                line = vehicle.stdout.readline()
                if not line:
                    break
                sys.stdout.write("[vehicle] " + line)
                if line.startswith("qfsitl vehicle"):
                    ready = True
                    break
            if not ready:
                print("error: the vehicle did not start" + (" (interrupted)" if received else ""))
                return EXIT_INTERRUPTED if received else EXIT_VEHICLE_LOST
            out_dir = _out_dir(args)
            out_dir.mkdir(parents=True, exist_ok=True)
            vehicle_log = out_dir / "vehicle.log"
            vehicle_log.write_text(line)
            pump = threading.Thread(target=_pump, args=(vehicle.stdout, vehicle_log),
                                    daemon=True)
            pump.start()
            return wait_offboard(offboard, stack, out_dir / args.stack)
    finally:
        for p in offboard_box:
            stop(p, signal.SIGINT, 15.0)
        if stack is not None:
            stop(stack, group=True)
        stop(vehicle)
        phases.mark("run", "shutdown")  # the offboard, the stack and the vehicle ended
        if pump is not None:
            pump.join(5.0)
            print(f"vehicle output: {vehicle_log}")
