"""Fly a real flight stack on the bridged vehicle, as a ground station would, and measure it.

Runs **inside** a loopback-only network namespace (the stacks bind every interface); the
caller starts it as ``netns_prefix() + [python, -m, tests.flightstacks.scenario, ...]`` from
the repository root and reads the one JSON line it prints last on stdout.

What it does (``--stack ardupilot`` or ``px4``):

1. starts ``python -m qfsitl vehicle --bridge STACK --instance N --no-telemetry`` and waits
   until it holds its port (ArduPilot UDP 9002+10N, PX4 TCP 4560+N);
2. starts the stack (``qfsitl.runtime.flightstacks``): ArduCopter with copter.parm and
   ``sim_vehicle/data/ardupilot/qfsitl_plus.parm`` (``ardupilot_defaults``), home at sea
   level (``ARDUPILOT_HOME``), ``--speedup``; PX4 airframe none_iris with
   ``sim_vehicle/data/px4/qfsitl_plus.params`` + ``MIS_TAKEOFF_ALT``, lockstep,
   ``PX4_SIM_SPEED_FACTOR`` (which only stretches PX4's link-loss timeouts: in lockstep the
   pace is the bridge's and PX4's round trip);
3. connects with pymavlink (ArduPilot TCP 5760+10N, which it waits for before it starts;
   PX4's ground-station link, UDP ``gcs_port()`` from ``vehicle_gcs_port(N)``), sends a GCS
   HEARTBEAT every simulated second (and at least every wall second), asks for the streams
   it needs with SET_MESSAGE_INTERVAL;
4. waits for the stack to be ready (pre-arm checks passed, EKF with an absolute horizontal
   position), arms, takes off to ``--alt`` (ArduCopter: MAV_CMD_NAV_TAKEOFF in GUIDED;
   PX4: MAV_CMD_NAV_TAKEOFF with MIS_TAKEOFF_ALT, then its AUTO.LOITER), holds ``--hold``
   simulated seconds, optionally flies a ``--step`` m step north (``fly_step``), lands
   (ArduCopter LAND mode, PX4 MAV_CMD_NAV_LAND) and waits for the stack to disarm by
   itself. Readiness is the GCS's business: PX4 passes its pre-arm checks before its EKF
   fuses GPS, so the scenario also waits for ESTIMATOR_STATUS / EKF_STATUS_REPORT to show
   an absolute horizontal position (or ArduPilot's "is using GPS", PX4's
   GLOBAL_POSITION_INT).

Measurements, simulated time from the stack's own messages (``time_boot_ms`` /
``time_usec``; both stacks run on the bridge's clock):

- **truth**: the bridge's true state as the stack hands it back: PX4 streams its ground
  truth (HIL_STATE_QUATERNION, i.e. what the bridge sent it), ArduPilot its SITL state
  (SIM_STATE, lat/lon as degE7 and alt in m, i.e. the JSON state). Heights are relative to
  the ground (the first sample), horizontal positions relative to the point of take-off.
- **estimate**: the stack's EKF (LOCAL_POSITION_NED) relative to its value when armed.
- hold window: from the first sample whose true height is within ``--reach-tol`` (5 cm) of
  ``--alt`` for ``--hold`` s: max |dz| (true height − alt), max horizontal distance from the
  position at the window's start and from the take-off point; the same for the estimate;
  where the max comes from (first sample, overshoot, second half, RMS); the stack's
  attitude over the window (max tilt, RMS body rate); its hover-thrust estimate after it.

Diagnostics: ``--ap-model quad`` flies ArduCopter's own SITL quad (no bridge) through the
same scenario, a baseline; ``--bridge-profile FILE`` runs the bridge under cProfile;
``--bridge-speed`` sets the bridge's ``--speed``; ``changes`` lists the EKF flag and
home/origin altitude changes, ``track`` the true position at 5 Hz.

The result line has ``ok`` (every phase passed), ``phase`` (the last one reached),
``error``, the times (``t_*_s``, simulated), wall times, the stack's status texts (ArduPilot
STATUSTEXT; PX4 has none: its events protocol ids and ``px4-commander check`` /
``px4-ekf2 status`` output), the bridge's counters and the log paths. Every process started
here is stopped by its pid (process group), also on errors, timeouts and SIGTERM; children
also get SIGKILL if this process dies (PR_SET_PDEATHSIG).

The jobs, one module each: ``launch`` (the bridge and the stack as processes), ``stack_gcs``
(the ground station, in simulated time), ``seen`` (what it has seen), ``flight`` (the phases
and their measurements); this module starts them, reports and stops everything.

Run by hand (repository root)::

    unshare -n sh -c 'ip link set lo up && exec .venv/bin/python -m tests.flightstacks.scenario \
        --stack ardupilot --workdir /tmp/ap'
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from qfsitl.runtime import flightstacks as fs
from tests.flightstacks.flight import fly, px4_tool
from tests.flightstacks.launch import (
    bridge_counters,
    cpu_seconds,
    stack_command,
    start_bridge,
    start_stack,
    tail,
    wait_bridge_bound,
)
from tests.flightstacks.seen import Seen
from tests.flightstacks.stack_gcs import Gcs, ScenarioError, connect
from tests.sitl import stop_group

RESULT_PREFIX = "SCENARIO_RESULT "


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Start bridge and stack, fly, stop everything; the result dictionary."""
    wall0 = time.monotonic()
    deadline = wall0 + args.timeout
    work = Path(args.workdir).resolve()
    work.mkdir(parents=True, exist_ok=True)
    result: dict[str, Any] = {"stack": args.stack, "instance": args.instance, "ok": False,
                              "phase": "start", "error": None, "speedup": args.speedup,
                              "workdir": str(work)}
    if not fs.in_loopback_netns():
        result["error"] = "not inside a loopback-only network namespace: refusing to start"
        return result
    reason = fs.missing(args.stack)
    if reason:
        result["error"] = reason
        result["skipped"] = True
        return result
    seen = Seen()
    bridge = stack = None
    bridge_log, stack_log = work / "bridge.log", work / "stack.log"
    conn = None
    try:
        bridge = start_bridge(args, bridge_log)
        wait_bridge_bound(args, bridge, bridge_log, wall0)
        result["bridge_start_wall_s"] = round(time.monotonic() - wall0, 2)
        cmd = stack_command(args, work)
        stack_log = cmd.log
        stack = start_stack(cmd)
        conn = connect(args.stack, args.instance, deadline)
        gcs = Gcs(conn, args.stack, seen, deadline,
                  target_sys=1 if args.stack == "ardupilot" else args.instance + 1)
        t_fly = time.monotonic()
        fly(gcs, args, result)
        result["ok"] = True
        result["flight_wall_s"] = round(time.monotonic() - t_fly, 2)
    except ScenarioError as exc:
        result["error"] = str(exc)
    except Exception as exc:  # report, never leave processes behind
        result["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)  # stop everything, uninterrupted
        result["sim_s"] = round(seen.t_s, 3)
        result["wall_s"] = round(time.monotonic() - wall0, 2)
        if conn is not None:
            with contextlib.suppress(Exception):
                conn.close()
        stop_all(args, result, stack, bridge)
        report(result, seen, bridge_log, stack_log)
    return result


def stop_all(args: argparse.Namespace, result: dict[str, Any], stack: subprocess.Popen | None,
             bridge: subprocess.Popen | None) -> None:
    """What PX4 says of a failed flight, where the CPU went, then stack and bridge stopped
    (their process groups) and their exit statuses."""
    if stack is not None and args.stack == "px4" and not result["ok"] and \
            stack.poll() is None:
        result["px4_check_at_failure"] = px4_tool(args, "commander", "check")
        result["px4_ekf2_status_at_failure"] = px4_tool(args, "ekf2", "status")
    cpu = {"scenario": round(time.process_time(), 2)}
    for name, proc in (("stack", stack), ("bridge", bridge)):
        if proc is not None and proc.poll() is None:
            cpu[name] = cpu_seconds(proc.pid)
    result["cpu_s"] = cpu  # where the CPU went (the stack's children not counted)
    result["stack_exit"] = stop_group(stack, 5.0)
    result["bridge_exit"] = stop_group(bridge, 5.0)


def report(result: dict[str, Any], seen: Seen, bridge_log: Path, stack_log: Path) -> None:
    """What the ground station saw, the bridge's counters and the logs, into ``result``."""
    result["firsts_s"] = seen.firsts
    result["texts"] = [f"{t:.2f} [{sev}] {txt}" for t, sev, txt in seen.texts][-80:]
    result["events"] = seen.events[-80:]
    result["acks"] = seen.acks[-40:]
    result["message_counts"] = seen.counts
    result["track"] = seen.track
    result["changes"] = seen.changes
    result["bridge_counters"] = bridge_counters(bridge_log)
    result["rtf"] = round(seen.t_s / result["wall_s"], 2) if result["wall_s"] else None
    result["logs"] = {"bridge": str(bridge_log), "stack": str(stack_log)}
    if not result["ok"]:
        result["stack_log_tail"] = tail(stack_log, 60)
        result["bridge_log_tail"] = tail(bridge_log, 20)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command line."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--stack", choices=("ardupilot", "px4"), required=True)
    p.add_argument("--instance", type=int, default=0)
    p.add_argument("--workdir", required=True)
    p.add_argument("--speedup", type=float, default=1.0,
                   help="ArduPilot --speedup / PX4_SIM_SPEED_FACTOR (and the bridge's --speed)")
    p.add_argument("--alt", type=float, default=2.0, help="take-off altitude, m")
    p.add_argument("--hold", type=float, default=10.0, help="hold window, simulated s")
    p.add_argument("--reach-tol", type=float, default=0.05,
                   help="the hold starts when the true height is this close to --alt, m")
    p.add_argument("--step", type=float, default=0.0,
                   help="after the hold, a step of this many m north (0: none)")
    p.add_argument("--step-time", type=float, default=10.0, help="its window, simulated s")
    p.add_argument("--ready-timeout", type=float, default=120.0, help="simulated s")
    p.add_argument("--climb-timeout", type=float, default=30.0, help="simulated s")
    p.add_argument("--land-timeout", type=float, default=30.0, help="simulated s")
    p.add_argument("--timeout", type=float, default=240.0, help="wall s for everything")
    p.add_argument("--ap-model", default=None,
                   help="ArduPilot: fly this built-in SITL model (e.g. quad) with copter.parm "
                        "only, no bridge: the stack's own baseline for the same scenario")
    p.add_argument("--parm", default=None, help="ArduCopter parameter file instead of ours")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="extra PX4 parameter (repeatable)")
    p.add_argument("--bridge-speed", type=float, default=None,
                   help="the bridge's --speed (PX4: freewheel pace before lockstep); default "
                        "--speedup")
    p.add_argument("--bridge-profile", default=None, metavar="FILE",
                   help="run the bridge under cProfile, statistics to FILE")
    p.add_argument("--bridge-arg", action="append", default=[],
                   help="extra argument for qfsitl vehicle (repeatable)")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """Run the scenario; print the result line; 0 if every phase passed."""
    args = parse_args(argv)

    def on_term(signum: int, _frame: object) -> None:
        raise ScenarioError(f"signal {signum}")

    signal.signal(signal.SIGTERM, on_term)
    result = run(args)
    print(RESULT_PREFIX + json.dumps(result), flush=True)
    return 0 if result["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
