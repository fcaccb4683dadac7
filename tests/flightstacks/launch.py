"""The scenario's processes: the bridged vehicle and the flight stack, started with
``tests.sitl.spawn`` (own session, SIGKILL if the scenario dies) and stopped with
``tests.sitl.stop_group`` (the whole process group: PX4's helpers too); what they left (log
tails, the bridge's counters, CPU seconds).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

from qfsitl.mavlink.ports import LOOPBACK, ardupilot_json_port, px4_sim_port
from qfsitl.runtime import flightstacks as fs
from tests.flightstacks.stack_gcs import ScenarioError
from tests.sitl import ROOT, spawn

BRIDGE_BIND_WALL_S = 60.0  # wall time for the bridge to hold its port


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU time of a live process [s] (/proc/PID/stat), or None."""
    try:
        fields_ = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields_[11]) + int(fields_[12])) / os.sysconf("SC_CLK_TCK")


def port_taken(kind: int, port: int) -> bool:
    """True if 127.0.0.1:``port`` (SOCK_STREAM or SOCK_DGRAM) is bound by someone else."""
    s = socket.socket(socket.AF_INET, kind)
    try:
        s.bind((LOOPBACK, port))
    except OSError:
        return True
    finally:
        s.close()
    return False


def tail(path: Path, n: int = 40) -> list[str]:
    """The last ``n`` lines of a log (empty if missing)."""
    try:
        return path.read_text(errors="replace").splitlines()[-n:]
    except OSError:
        return []


def bridge_counters(log: Path) -> dict[str, int] | None:
    """The counters ``qfsitl vehicle --bridge`` prints when it stops."""
    for line in reversed(tail(log, 20)):
        if " counters: " in line:
            with contextlib.suppress(ValueError):
                return json.loads(line.split(" counters: ", 1)[1])
    return None


def px4_params(alt_m: float) -> dict[str, str]:
    """The shipped PX4 parameter file, plus the take-off altitude of this scenario."""
    return {**fs.px4_params(), "MIS_TAKEOFF_ALT": f"{alt_m:g}"}


def start_bridge(args: argparse.Namespace, log: Path) -> subprocess.Popen | None:
    """``qfsitl vehicle --bridge STACK`` (None with ``--ap-model``: ArduPilot's own physics,
    a baseline, no bridge)."""
    if args.ap_model:
        return None
    profile = ["-m", "cProfile", "-o", args.bridge_profile] if args.bridge_profile else []
    argv = [sys.executable, *profile, "-m", "qfsitl", "vehicle", "--bridge", args.stack,
            "--instance", str(args.instance), "--no-telemetry",
            "--speed", f"{args.bridge_speed or args.speedup:g}", *args.bridge_arg]
    return spawn(argv, log, cwd=ROOT, stdin=subprocess.DEVNULL, die_with_parent=True)


def wait_bridge_bound(args: argparse.Namespace, bridge: subprocess.Popen | None, log: Path,
                      wall0: float) -> None:
    """Until the bridge holds its port (ArduPilot UDP 9002 + 10·N, PX4 TCP 4560 + N);
    ScenarioError if it exits or ``BRIDGE_BIND_WALL_S`` after ``wall0`` passes."""
    kind, port = ((socket.SOCK_DGRAM, ardupilot_json_port(args.instance))
                  if args.stack == "ardupilot"
                  else (socket.SOCK_STREAM, px4_sim_port(args.instance)))
    while bridge is not None and not port_taken(kind, port):
        if bridge.poll() is not None or time.monotonic() > wall0 + BRIDGE_BIND_WALL_S:
            raise ScenarioError(f"bridge did not bind port {port}: " + "\n".join(tail(log)))
        time.sleep(0.05)


def stack_command(args: argparse.Namespace, work: Path) -> fs.StackCommand:
    """The stack's command line (``qfsitl.runtime.flightstacks``): ArduCopter with our
    defaults (or ``--parm``; ``--ap-model`` its own SITL model), PX4 with our parameters
    and ``--param``s."""
    if args.stack == "ardupilot":
        defaults = fs.ardupilot_defaults()  # copter.parm + the shipped one
        if args.parm:
            defaults = [*defaults[:-1], Path(args.parm)]
        cmd = fs.ardupilot_command(work / "ap", args.instance, defaults, speedup=args.speedup)
        if args.ap_model:  # e.g. "quad": ArduPilot's built-in SITL quad and copter.parm
            cmd.argv[cmd.argv.index(f"JSON:{LOOPBACK}")] = args.ap_model
            cmd.argv[cmd.argv.index("--defaults") + 1] = str(defaults[0])
        return cmd
    params = px4_params(args.alt)
    for kv in args.param:
        k, v = kv.split("=", 1)
        params[k] = v
    return fs.px4_command(work / "px4", args.instance, params, speed=args.speedup)


def start_stack(cmd: fs.StackCommand) -> subprocess.Popen:
    """The stack's SITL build, in its own directory, output to its log."""
    cmd.cwd.mkdir(parents=True, exist_ok=True)
    return spawn(cmd.argv, cmd.log, cwd=cmd.cwd, env=cmd.env, stdin=subprocess.DEVNULL,
                 die_with_parent=True)
