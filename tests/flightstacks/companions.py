"""Companions flying real stacks, driven from inside one loopback-only network namespace
(``tests/flightstacks/test_companion_honest.py`` starts this module with
``flightstacks.netns_prefix()``; ``qfsitl run`` then starts its stack, bridge and companion
in that same namespace, where this module's ground station reaches the stack too).

- ``lost``: one ``qfsitl run --stack S``; once the companion's log reaches mission time
  ``--switch-at``, a ground station (PX4: UDP ``ports.gcs_port()``, where PX4's GCS link of every
  instance streams, answering on ``ports.vehicle_gcs_port(N)``; ArduCopter: its SERIAL1,
  TCP 5762 + 10·N) switches the stack's mode (PX4 AUTO.LOITER, ArduCopter LAND) with
  MAV_CMD_DO_SET_MODE until the stack's HEARTBEAT shows it.
- ``pair``: two ``qfsitl run --stack S`` at once, instances N and N + 1 (the second with
  ``--sysid`` when ``--second-sysid`` is given).

Prints one line ``RESULT {json}``: each run's exit status and output tail, and for ``lost``
the mission time at the switch (the companion log's last row then) and the stack's mode seen.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from pymavlink import mavutil

from qfsitl.mavlink.ardupilot_modes import CopterMode
from qfsitl.mavlink.ids import GCS_COMPID, GCS_SYSID
from qfsitl.mavlink.ports import LOOPBACK, ardupilot_mavlink_port, gcs_port
from qfsitl.mavlink.px4_modes import AutoSubMode, MainMode, encode_custom_mode
from tests.sitl import MISSIONS, NO_PLOTS, qfsitl

RESULT_PREFIX = "RESULT "
#: ``lost``'s speed cap: the test wants the switch seen before mission time 15 s, switched
#: from 6 s on: 9 s of stack time, 4.5 s of wall time at 2x for a poll of the log (0.2 s), a
#: DO_SET_MODE (every 0.5 s) and a HEARTBEAT (1 Hz of stack time). At 3x PX4's companion
#: stopped at 9.1 s (1 s of wall time after the switch began, beside another session's
#: flights), ArduCopter's at 6.4 s; at real time the ArduCopter test took 62 s (39 s of it
#: its boot), 25 s at 3x
LOST_SPEED = 2.0
M = mavutil.mavlink
#: the mode the ground station switches to: (DO_SET_MODE params 2, 3; HEARTBEAT custom_mode)
SWITCH = {"px4": ((MainMode.AUTO, AutoSubMode.LOITER),
                  encode_custom_mode(MainMode.AUTO, AutoSubMode.LOITER)),
          "ardupilot": ((CopterMode.LAND, 0), CopterMode.LAND)}


def run_command(stack: str, instance: int, out: Path, sysid: int | None = None,
                speed: float | None = None) -> list[str]:
    """``qfsitl run --stack`` of the short Fig. 2 steps, its files in ``out``; ``speed``
    caps the stack's speed (``--stack-speed``; None: as fast as it goes)."""
    extra = [] if sysid is None else ["--sysid", str(sysid)]
    extra += [] if speed is None else ["--stack-speed", f"{speed:g}"]
    return qfsitl("run", "--stack", stack, "--instance", str(instance), "--mission",
                  str(MISSIONS / "steps_short.yaml"), "--out", str(out), "--name",
                  f"{stack}-{instance}", "--quiet", *NO_PLOTS, *extra)


def start(cmd: list[str], out: Path) -> subprocess.Popen:
    """``cmd`` with its output in ``out/run.out``."""
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "run.out", "wb") as fh:
        return subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL)


def finish(proc: subprocess.Popen, out: Path, deadline: float) -> dict[str, Any]:
    """Wait (SIGTERM at the deadline: ``run`` stops what it started); status and tail."""
    try:
        proc.wait(max(1.0, deadline - time.monotonic()))
    except subprocess.TimeoutExpired:
        proc.terminate()
        proc.wait(60)
    text = (out / "run.out").read_text(errors="replace")
    return {"returncode": proc.returncode, "output": text[-4000:], "out": str(out)}


def last_mission_time(out: Path) -> float:
    """The mission time [s] of the companion log's last complete row, or -1."""
    path = out / "timeseries.csv"
    if not path.exists():
        return -1.0
    lines = path.read_text().splitlines()
    for line in reversed(lines[1:]):
        try:
            return float(line.split(",", 1)[0])
        except ValueError:
            continue
    return -1.0


def ground_station(stack: str, instance: int) -> Any:
    """A pymavlink ground station on the stack's GCS side (see the module's docstring)."""
    url = (f"udpin:{LOOPBACK}:{gcs_port()}" if stack == "px4"
           else f"tcp:{LOOPBACK}:{ardupilot_mavlink_port(instance, serial=1)}")
    return mavutil.mavlink_connection(url, source_system=GCS_SYSID,
                                      source_component=GCS_COMPID, autoreconnect=True)


def switch_mode(stack: str, instance: int, sysid: int, deadline: float,
                run: subprocess.Popen) -> dict[str, Any]:
    """DO_SET_MODE until the stack's HEARTBEAT (system ``sysid``) shows the new mode, or the
    ``run`` has ended (its companion saw the mode first and left, and ``run`` stopped the
    stack before its next heartbeat on this link: ci80, where the companion drew no plots
    before it exited); the stack's COMMAND_ACK of the switch is kept too."""
    (p2, p3), want = SWITCH[stack]
    gcs = ground_station(stack, instance)
    sent = 0
    seen: int | None = None
    ack: int | None = None
    next_send = 0.0
    try:
        while time.monotonic() < deadline and run.poll() is None:
            if time.monotonic() >= next_send:
                gcs.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                gcs.mav.command_long_send(sysid, 1, M.MAV_CMD_DO_SET_MODE, 0,
                                          M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, p2, p3,
                                          0, 0, 0, 0)
                sent += 1
                next_send = time.monotonic() + 0.5
            m = gcs.recv_match(type=["HEARTBEAT", "COMMAND_ACK"], blocking=True, timeout=0.1)
            if m is None or m.get_srcSystem() != sysid:
                continue
            if m.get_type() == "COMMAND_ACK":
                if m.command == M.MAV_CMD_DO_SET_MODE:
                    ack = m.result
            elif m.autopilot != M.MAV_AUTOPILOT_INVALID:
                seen = m.custom_mode
                if seen == want:
                    break
    finally:
        gcs.close()
    return {"commands_sent": sent, "mode_seen": seen, "mode_wanted": int(want), "ack": ack}


def lost(args: argparse.Namespace) -> dict[str, Any]:
    """One flight; its stack's mode switched mid-mission by a ground station."""
    out = Path(args.workdir) / "lost"
    deadline = time.monotonic() + args.timeout
    # capped: the ground station is a wall-clock operator (its DO_SET_MODE repeated every
    # 0.5 s until the stack's 1 Hz HEARTBEAT shows the mode; it polls the companion's log
    # every 0.2 s); uncapped, the 20 s mission could end within the seconds that takes
    proc = start(run_command(args.stack, args.instance, out, speed=LOST_SPEED), out)
    result: dict[str, Any] = {"switched": False}
    while proc.poll() is None and time.monotonic() < deadline:
        t = last_mission_time(out)
        if t >= args.switch_at:
            result.update(switch_mode(args.stack, args.instance, args.sysid, deadline, proc),
                          switched=True, t_switch_s=last_mission_time(out))
            break
        time.sleep(0.2)
    result.update(finish(proc, out, deadline))
    return result


def pair(args: argparse.Namespace) -> dict[str, Any]:
    """Two flights at once, instances N and N + 1."""
    deadline = time.monotonic() + args.timeout
    runs = []
    for n, sysid in ((args.instance, None), (args.instance + 1, args.second_sysid)):
        out = Path(args.workdir) / f"instance{n}"
        runs.append((start(run_command(args.stack, n, out, sysid), out), out))
    return {"runs": [finish(p, out, deadline) for p, out in runs]}


def main() -> None:
    """Parse, drive, print the result line."""
    p = argparse.ArgumentParser()
    p.add_argument("what", choices=("lost", "pair"))
    p.add_argument("--stack", required=True)
    p.add_argument("--instance", type=int, required=True)
    p.add_argument("--sysid", type=int, default=1, help="lost: the stack's system id")
    p.add_argument("--second-sysid", type=int, default=None,
                   help="pair: the second stack's system id (run --sysid; default its own)")
    p.add_argument("--switch-at", type=float, default=6.0, help="lost: mission time [s]")
    p.add_argument("--workdir", required=True)
    p.add_argument("--timeout", type=float, default=400.0, help="wall s for the whole drive")
    args = p.parse_args()
    result = lost(args) if args.what == "lost" else pair(args)
    print(RESULT_PREFIX + json.dumps(result), flush=True)


if __name__ == "__main__":
    sys.exit(main())
