"""MAVProxy flies the vehicle as a user types at its prompt, no offboard: connect, parameter
download and set, mission list, arm, takeoff, go to ("guided"), return to launch, disarm.

Three parties on 127.0.0.1: ``qfsitl vehicle`` (real time), ``mavproxy.py`` (PyPI
``MAVProxy``, its default modules, commands written to its stdin as typed, no state saved)
as the ground station on ``gcs_port(N)``, and this test listening on MAVProxy's ``--out`` (a
pymavlink socket on a free port) for the numbers. Both processes are stopped by their pids at
the end, whatever happens (tests/sitl.py).

MAVProxy's commands for a PX4 vehicle: ``takeoff ALT`` sends NAV_TAKEOFF with param7 = ALT,
which PX4 reads as AMSL, so below home + MIS_TAKEOFF_ALT it takes MIS_TAKEOFF_ALT ("Using
minimum takeoff altitude"): a MAVProxy user sets the altitude with ``param set
MIS_TAKEOFF_ALT``. ``guided LAT LON ALT`` sends DO_REPOSITION as COMMAND_INT, frame
GLOBAL_RELATIVE_ALT, param1 -1 (default speed), param2 CHANGE_MODE, param4 0 (yaw north).
``mode NAME`` is broken for PX4 in MAVProxy 1.8.75 with pymavlink 2.4.50 (it sends pymavlink's
px4_map tuple as a float: "required argument is not a float"), so modes go as ``long
DO_SET_MODE 1 MAIN SUB`` and RTL as ``long NAV_RETURN_TO_LAUNCH``.
"""

from __future__ import annotations

import contextlib
import math
import re
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

import qfsitl.mavlink  # noqa: F401  (MAVLink 2 for mavutil)
from qfsitl.mavlink.frames import DEFAULT_HOME, geodetic_to_nwu
from qfsitl.mavlink.ports import LOOPBACK, gcs_port
from qfsitl.mavlink.px4_modes import AutoSubMode, MainMode, decode_custom_mode
from sim_vehicle.flightstack.parameters import vehicle_param_specs
from tests.flight_tolerances import GOTO_TOL_M, HOLD_TOL_M, REPORTED_TOL_M, SETTLE_S
from tests.sitl import free_instance, process, vehicle, wait_for_text

#: tier (see pyproject.toml): real processes on loopback
pytestmark = pytest.mark.sitl

MAVPROXY = Path(sys.executable).with_name("mavproxy.py")
FLIGHT_S = 60.0  # wall-clock limits: only a hung test reaches them
ARMED = mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED


class Watcher:
    """Listens on MAVProxy's ``--out`` and keeps the vehicle's latest messages."""

    def __init__(self) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:{LOOPBACK}:0", dialect="common")
        self.port = self.conn.port.getsockname()[1]
        self.last: dict[str, Any] = {}

    def drain(self) -> None:
        """Take in everything queued (MAVProxy forwards hundreds of messages a second)."""
        while (m := self.conn.recv_match(blocking=False)) is not None:
            if m.get_type() != "BAD_DATA" and m.get_srcSystem() == 1:
                self.last[m.get_type()] = m

    def pump(self, duration_s: float) -> None:
        """Listen for ``duration_s``, then take in what is still queued."""
        limit = time.monotonic() + duration_s
        while (left := limit - time.monotonic()) > 0.0:
            m = self.conn.recv_match(blocking=True, timeout=min(left, 0.1))
            if m is not None and m.get_type() != "BAD_DATA" and m.get_srcSystem() == 1:
                self.last[m.get_type()] = m
        self.drain()

    def until(self, what: str, ok: Any, timeout_s: float = FLIGHT_S) -> None:
        limit = time.monotonic() + timeout_s
        while time.monotonic() < limit:
            self.pump(0.1)
            with contextlib.suppress(KeyError):
                if ok(self):
                    return
        raise AssertionError(f"{what}: not within {timeout_s} s; last {self.last}")

    def position_nwu_m(self) -> tuple[float, float, float]:
        """GLOBAL_POSITION_INT in the paper's frame (z above home)."""
        g = self.last["GLOBAL_POSITION_INT"]
        x, y, _ = geodetic_to_nwu(g.lat * 1e-7, g.lon * 1e-7, DEFAULT_HOME.alt_amsl_m)
        return (x, y, g.relative_alt * 1e-3)

    def mode(self) -> tuple[int, int]:
        return decode_custom_mode(self.last["HEARTBEAT"].custom_mode)

    def armed(self) -> bool:
        return bool(self.last["HEARTBEAT"].base_mode & ARMED)

    def close(self) -> None:
        self.conn.close()


@contextlib.contextmanager
def mavproxy(tmp_path: Path, instance: int, out_port: int) -> Iterator[Any]:
    """``mavproxy.py`` on the vehicle's ground-station port, its stdin ours; stopped by pid."""
    log = tmp_path / "mavproxy.log"
    args = [sys.executable, str(MAVPROXY), f"--master=udpin:{LOOPBACK}:{gcs_port(instance)}",
            f"--out=udp:{LOOPBACK}:{out_port}", "--no-state", f"--state-basedir={tmp_path}"]
    with process(args, log, ready="online system 1", cwd=tmp_path, stdin=subprocess.PIPE,
                 text=True, stop_timeout_s=3.0) as proc:

        def type_(line: str, expect: str | None = None) -> None:
            assert proc.stdin is not None
            proc.stdin.write(line + "\n")
            proc.stdin.flush()
            if expect is not None:
                wait_for_text(log, expect, 30.0, proc)

        type_.log = log  # type: ignore[attr-defined]
        yield type_


def test_mavproxy_takes_off_goes_to_and_returns(tmp_path: Path) -> None:
    assert MAVPROXY.exists(), f"{MAVPROXY}: pip install MAVProxy"
    n = free_instance()
    watcher = Watcher()
    try:
        with (vehicle(tmp_path, n, mission=None, lockstep=False),
              mavproxy(tmp_path, n, watcher.port) as type_):
            wait_for_text(type_.log, " parameters", 60.0)  # "Received N parameters"
            got_n = re.search(r"Received (\d+) parameters", type_.log.read_text())
            assert got_n and int(got_n.group(1)) == len(vehicle_param_specs())
            # the settings show in the flight: takeoff to 4 m (default 2.5), RTL at 6 m (60)
            type_("param set MIS_TAKEOFF_ALT 4")
            type_("param set RTL_RETURN_ALT 6")
            watcher.pump(1.0)
            type_("wp list", "Requesting 0 waypoints")  # the mission list: empty
            type_("arm throttle", "COMPONENT_ARM_DISARM: ACCEPTED")
            type_("takeoff 4", "NAV_TAKEOFF: ACCEPTED")
            wait_for_text(type_.log, "Using minimum takeoff altitude: 4.00 m", 10.0)
            watcher.until("AUTO.TAKEOFF",
                          lambda w: w.mode() == (MainMode.AUTO, AutoSubMode.TAKEOFF))
            watcher.until("Hold after the takeoff",
                          lambda w: w.mode() == (MainMode.AUTO, AutoSubMode.LOITER))
            watcher.pump(SETTLE_S)
            z = watcher.position_nwu_m()[2]
            assert abs(z - 4.0) <= HOLD_TOL_M + REPORTED_TOL_M, z
            # guided: 8 m north, 3 m above home
            lat = DEFAULT_HOME.lat_deg + math.degrees(8.0 / 6_371_000.0)
            type_(f"guided {lat:.7f} {DEFAULT_HOME.lon_deg:.7f} 3", "DO_REPOSITION: ACCEPTED")
            target = (8.0, 0.0, 3.0)
            watcher.until("at the guided target",
                          lambda w: math.dist(w.position_nwu_m(), target) < 0.05)
            watcher.pump(SETTLE_S)
            got = watcher.position_nwu_m()
            # "%.7f" of the latitude rounds once more: half a degE7 more
            assert math.dist(got, target) <= GOTO_TOL_M + 2 * REPORTED_TOL_M, got
            type_("long NAV_RETURN_TO_LAUNCH", "NAV_RETURN_TO_LAUNCH: ACCEPTED")
            watcher.until("AUTO.RTL", lambda w: w.mode() == (MainMode.AUTO, AutoSubMode.RTL))
            watcher.until("at the return altitude", lambda w: w.position_nwu_m()[2] > 5.9)
            watcher.until("disarmed after landing", lambda w: not w.armed())
            final = watcher.position_nwu_m()
            assert math.hypot(final[0], final[1]) <= GOTO_TOL_M + REPORTED_TOL_M, final
            assert abs(final[2]) <= REPORTED_TOL_M
            # a mode by number, as a MAVProxy user must for PX4 (see the docstring)
            type_(f"long DO_SET_MODE 1 {int(MainMode.AUTO)} {int(AutoSubMode.LOITER)}",
                  "DO_SET_MODE: ACCEPTED")
    finally:
        watcher.close()
