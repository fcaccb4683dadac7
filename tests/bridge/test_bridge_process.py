"""``qfsitl vehicle --bridge`` is the vehicle process with the bridge as its partner: its
loop ends at ``--duration``, its signal handler stops it cleanly, its lockstep timeout is the
process's counter, and it prints the process's counters with the bridge's. A fake PX4 and a
fake ArduPilot SITL on loopback are the other side."""

from __future__ import annotations

import json
import math
import socket
import subprocess
import time
from pathlib import Path

import pytest

from qfsitl.mavlink.ports import LOOPBACK, ardupilot_json_port, px4_sim_port
from qfsitl.runtime.flightstacks import ARDUPILOT_FRAME_RATE_HZ
from sim_vehicle.bridge import ardupilot_json as apj
from sim_vehicle.lockstep import PX4_TIMEOUT_S
from tests.bridge.test_bridge_px4 import Px4Side, read_sensors
from tests.sitl import free_instance, process, qfsitl, spawn, wait_for_text

#: tier (see pyproject.toml): starts ``qfsitl vehicle`` processes
pytestmark = pytest.mark.sitl

READY_S = 60.0
#: the frame rate qfsitl run gives SITL (--rate) and the bridge's physics rate: one step a frame
FRAME_RATE_HZ = ARDUPILOT_FRAME_RATE_HZ


def counters_of(log: Path) -> dict:
    """The counters line the process prints when it ends."""
    lines = [ln for ln in log.read_text().splitlines() if " counters: " in ln]
    assert lines, log.read_text()
    return json.loads(lines[-1].split(" counters: ", 1)[1])


def test_ardupilot_bridge_ends_at_its_duration(tmp_path: Path) -> None:
    """``--duration`` is the process loop's: SITL's frames step it to the duration, then it
    exits by itself (0), having taken one period per frame."""
    n = free_instance()
    duration_s = 0.05
    log = tmp_path / "bridge.log"
    proc = spawn(qfsitl("vehicle", "--bridge", "ardupilot", "--instance", str(n),
                        "--no-telemetry", "--duration", f"{duration_s:g}"), log)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(0.2)
    try:
        wait_for_text(log, "ArduPilot bridge", READY_S, proc)
        frame = 0
        end = time.monotonic() + READY_S
        while proc.poll() is None and time.monotonic() < end:
            sock.sendto(apj.encode_servo_packet(FRAME_RATE_HZ, frame, [1000] * 4),
                        (LOOPBACK, ardupilot_json_port(n)))
            try:
                sock.recv(4096)
                frame += 1
            except OSError:
                pass  # lost, or it has ended: the same frame again
        assert proc.wait(10.0) == 0
    finally:
        sock.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    c = counters_of(log)
    steps = math.ceil(duration_s * FRAME_RATE_HZ)
    # the sum of 1/FRAME_RATE_HZ steps may fall a rounding short of the duration: one more
    assert steps <= c["steps"] <= steps + 1
    assert c["replies"] == c["steps"] - 1  # no state goes out at the duration (the loop ends)
    assert c["periods"] == c["steps"] and c["lockstep_timeouts"] == 0


def test_px4_bridge_counts_its_lockstep_timeout_and_stops_on_sigterm(tmp_path: Path) -> None:
    """PX4 answers once (lockstep), then falls silent: after the lockstep timeout the
    process steps once anyway, counted as its ``lockstep_timeouts``; SIGTERM ends it (0)
    with the counters of the process and the bridge."""
    n = free_instance()
    log = tmp_path / "bridge.log"
    with process(qfsitl("vehicle", "--bridge", "px4", "--instance", str(n), "--no-telemetry"),
                 log, ready="PX4 bridge", ready_timeout_s=READY_S) as proc:
        px4 = Px4Side()
        sock = socket.create_connection((LOOPBACK, px4_sim_port(n)), timeout=5.0)
        try:
            free = read_sensors(sock, px4, 0.2)
            assert free
            sock.sendall(px4.actuators(free[-1].time_usec, [0.0] * 4, armed=False))
            # the answer's step at once, then silence; one timeout step within the timeout
            # and as much again (a loaded machine), none before it
            got = read_sensors(sock, px4, 2 * PX4_TIMEOUT_S)
            assert got, "no timeout step"
        finally:
            sock.close()
        proc.terminate()
        assert proc.wait(10.0) == 0
    c = counters_of(log)
    assert c["connections"] == 1 and c["lockstep_steps"] >= 1
    assert c["lockstep_timeouts"] >= 1 and c["lockstep_timeouts"] == c["timeout_steps"]
    assert c["periods"] >= c["steps"]


def test_a_bridge_whose_port_is_taken_exits_with_bad_input(tmp_path: Path) -> None:
    """The ArduPilot bridge's port held by another socket: the process is not built, exit 2
    with the reason (no traceback)."""
    n = free_instance()
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind((LOOPBACK, ardupilot_json_port(n)))
    try:
        r = subprocess.run(qfsitl("vehicle", "--bridge", "ardupilot", "--instance", str(n),
                                  "--no-telemetry"), capture_output=True, text=True,
                           timeout=READY_S)
    finally:
        holder.close()
    assert r.returncode == 2, r.stdout + r.stderr
    assert "cannot open the bridge's ports" in r.stdout and "Traceback" not in r.stderr
    assert f"udp {LOOPBACK}:{ardupilot_json_port(n)}" in r.stdout, r.stdout  # which one
