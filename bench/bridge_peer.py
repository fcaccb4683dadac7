"""Benchmark of the bridges' loop without a flight stack: ``qfsitl vehicle --bridge STACK``
against a fake peer over loopback, round trips per wall second.

- **ardupilot**: the peer sends a servo packet (16 channels, 1200 Hz, rotors at PWM_MIN) and
  waits for the JSON reply before the next frame count (a lost reply: the same frame again,
  as SITL does);
- **px4**: the peer connects to the bridge's TCP port and answers each HIL_SENSOR with a
  HIL_ACTUATOR_CONTROLS carrying its ``time_usec`` (disarmed), as PX4's simulator_mavlink
  does in lockstep.

Two figures: round trips per wall second (the bridge's loop and the peer together: the peer
runs here, in Python) and the bridge process's CPU µs per round trip (its user + system time
over the round trips, from /proc: on a loaded machine the steadier of the two). The same
peer before and after a change of the bridge compares the bridge. Nothing fails on time;
the bridge process is stopped by its pid.

Run: .venv/bin/python bench/bridge_peer.py [--seconds 5] [--stack px4] [--smoke]
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.ports import LOOPBACK, ardupilot_json_port, px4_sim_port
from sim_vehicle.bridge.ardupilot_json import encode_servo_packet
from sim_vehicle.bridge.tuning import ARDUPILOT_PWM_MIN_US

ROOT = Path(__file__).resolve().parents[1]
STACKS = ("ardupilot", "px4")
INSTANCE = 37  # far from the tests' and the stacks' instances
BIND_TIMEOUT_S = 60.0


def start_bridge(stack: str) -> subprocess.Popen:
    """``qfsitl vehicle --bridge STACK`` (telemetry off), its output discarded."""
    return subprocess.Popen(
        [sys.executable, "-m", "qfsitl", "vehicle", "--bridge", stack, "--instance",
         str(INSTANCE), "--no-telemetry"], cwd=ROOT, stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far (/proc/PID/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def stop_bridge(proc: subprocess.Popen) -> str:
    """SIGINT by pid, then its last stderr line (the counters)."""
    proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=10.0)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    lines = err.strip().splitlines()
    return lines[-1] if lines else ""


def ardupilot_peer(seconds: float, pid: int) -> tuple[float, float]:
    """Round trips per second of servo packet -> reply, and the bridge's CPU µs each."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(0.2)
    addr = (LOOPBACK, ardupilot_json_port(INSTANCE))
    pwm = [ARDUPILOT_PWM_MIN_US] * 4
    frame = 1
    deadline = time.monotonic() + BIND_TIMEOUT_S
    while True:  # until the bridge answers
        sock.sendto(encode_servo_packet(1200, frame, pwm), addr)
        try:
            sock.recv(4096)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise RuntimeError("the bridge never answered") from None
    n = 0
    cpu0 = cpu_s(pid)
    t0 = time.perf_counter()
    end = t0 + seconds
    while time.perf_counter() < end:
        frame += 1
        sock.sendto(encode_servo_packet(1200, frame, pwm), addr)
        try:
            sock.recv(4096)
            n += 1
        except OSError:
            frame -= 1  # lost: SITL sends the same frame again
    rate = n / (time.perf_counter() - t0)
    cpu = (cpu_s(pid) - cpu0) / max(n, 1) * 1e6
    sock.close()
    return rate, cpu


def px4_peer(seconds: float, pid: int) -> tuple[float, float]:
    """Round trips per second of HIL_SENSOR -> HIL_ACTUATOR_CONTROLS, and the bridge's CPU
    µs each."""
    deadline = time.monotonic() + BIND_TIMEOUT_S
    while True:
        try:
            sock = socket.create_connection((LOOPBACK, px4_sim_port(INSTANCE)), timeout=1.0)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise RuntimeError("the bridge never listened") from None
            time.sleep(0.05)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    sock.settimeout(2.0)
    rx = mavlink.MAVLink(None)
    rx.robust_parsing = True
    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    zeros = [0.0] * 16
    n = 0
    cpu0 = 0.0
    t0 = end = None
    while end is None or time.perf_counter() < end:
        data = sock.recv(65536)
        if not data:
            break
        out = []
        for m in rx.parse_buffer(data) or []:
            if m.get_msgId() == mavlink.MAVLINK_MSG_ID_HIL_SENSOR:
                out.append(mavlink.MAVLink_hil_actuator_controls_message(
                    m.time_usec, zeros, 0, 0).pack(tx))
        if out:
            sock.sendall(b"".join(out))
            if t0 is None:  # lockstep from the first answer on
                cpu0 = cpu_s(pid)
                t0 = time.perf_counter()
                end = t0 + seconds
            else:
                n += len(out)
    if t0 is None:
        return 0.0, 0.0
    rate = n / (time.perf_counter() - t0)
    cpu = (cpu_s(pid) - cpu0) / max(n, 1) * 1e6
    sock.close()
    return rate, cpu


def main(argv: list[str] | None = None) -> int:
    """Each stack's bridge against its fake peer; print round trips per second."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--stack", action="append", choices=STACKS, help="default: both")
    p.add_argument("--seconds", type=float, default=5.0, help="wall s of round trips")
    p.add_argument("--smoke", action="store_true", help="1 s per stack")
    args = p.parse_args(argv)
    seconds = 1.0 if args.smoke else args.seconds
    peers = {"ardupilot": ardupilot_peer, "px4": px4_peer}
    for stack in args.stack or STACKS:
        proc = start_bridge(stack)
        try:
            rate, cpu = peers[stack](seconds, proc.pid)
        finally:
            counters = stop_bridge(proc)
        print(f"{stack}: {rate:.0f} round trips/s with a fake peer ({seconds:g} s), "
              f"bridge CPU {cpu:.1f} us per round trip")
        print(f"  {counters[:300]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
