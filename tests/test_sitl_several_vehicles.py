"""Several vehicles and honest states, seen by real clients over real UDP on 127.0.0.1.

- MAVSDK (PyPI ``mavsdk``, asyncio, as a user writes it) on one port hears two vehicles as
  two systems with distinct ids (instance + 1 each), both healthy and armable;
- pymavlink sets MAV_SYS_ID: acknowledged at once, applied at the reboot (as PX4 does), after
  which the vehicle speaks and answers as the new system;
- MAVProxy (headless) connects and never reports a fence breach;
- a ground station switches the vehicle out of OFFBOARD mid-mission: the offboard says so,
  leaves the vehicle to it, exits EXIT_MODE_LOST with ``complete`` false and the check
  "not checked";
- ``qfsitl vehicle`` ends cleanly on SIGINT (exit 0, counters printed);
- the offboard flies a vehicle whose system id is not 1, and waits in vain for a wrong one.

Each vehicle streams to the test's own ground-station port (``gcs_port(instance)`` of the first
vehicle): tests running side by side never hear each other.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import sys
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

import qfsitl.mavlink  # noqa: F401 - MAVLink 2 for mavutil
from qfsitl.mavlink.ids import SYSID_RANGE
from qfsitl.mavlink.param_codec import INT32, decode_param_value, encode_param_value
from qfsitl.mavlink.ports import LOOPBACK, gcs_port
from qfsitl.mavlink.px4_modes import AutoSubMode, MainMode, encode_custom_mode
from qfsitl.runtime.exit_codes import EXIT_MODE_LOST, EXIT_VEHICLE_LOST
from qfsitl.runtime.output import CHECK_NOT_CHECKED
from tests.gcs import GroundStation, offboard
from tests.sitl import (
    free_instance,
    long_mission,
    process,
    run_offboard,
    stop,
    vehicle,
)

#: tier (see pyproject.toml): real processes on loopback
pytestmark = pytest.mark.sitl

M = mavlink
DISCOVERY_TIMEOUT_S = 30.0  # wall time for a client to hear a vehicle (start-up included)
LOITER = encode_custom_mode(MainMode.AUTO, AutoSubMode.LOITER)
OFFBOARD = encode_custom_mode(MainMode.OFFBOARD, 0)
ARMED = M.MAV_MODE_FLAG_SAFETY_ARMED


# --- MAVSDK: two vehicles, one port ------------------------------------------------------


async def _mavsdk_systems(port: int, want: int) -> dict[int, object]:
    """Listen as a ground station on ``port`` until ``want`` autopilots are heard; then
    each one's telemetry health once SYS_STATUS and HOME_POSITION made it whole."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"udpin://{LOOPBACK}:{port}")
        limit = time.monotonic() + DISCOVERY_TIMEOUT_S
        systems: list = []
        while time.monotonic() < limit:
            systems = [s for s in await sdk.get_systems() if await s.has_autopilot()]
            if len(systems) >= want:
                break
            await asyncio.sleep(0.2)
        health: dict[int, object] = {}
        for s in systems:
            sysid = await s.get_system_id()
            telemetry = TelemetryAsync(s)
            h = await telemetry.health()
            while not (h.is_home_position_ok and h.is_armable) and time.monotonic() < limit:
                await asyncio.sleep(0.2)  # SYS_STATUS comes at 1 Hz, HOME_POSITION on request
                h = await telemetry.health()
            health[sysid] = h
        return health


def test_mavsdk_hears_two_vehicles_on_one_port_as_two_armable_systems(tmp_path: Path) -> None:
    a, b = free_instance(), free_instance()
    port = gcs_port(a)
    with (vehicle(tmp_path, a, sysid=None, gcs_peer_port=port, lockstep=False, name="veh_a"),
          vehicle(tmp_path, b, sysid=None, gcs_peer_port=port, lockstep=False, name="veh_b")):
        health = asyncio.run(_mavsdk_systems(port, want=2))
    assert sorted(health) == [a + 1, b + 1]  # two systems, PX4's instance + 1 ids
    for sysid, h in health.items():
        assert h.is_armable, (sysid, h)  # idle in AUTO.LOITER: it does arm
        assert h.is_gyrometer_calibration_ok and h.is_accelerometer_calibration_ok, h
        assert h.is_local_position_ok and h.is_global_position_ok, h
        assert h.is_home_position_ok, h


# --- pymavlink: MAV_SYS_ID -----------------------------------------------------------------


def test_mav_sys_id_is_applied_at_reboot_and_the_gcs_sees_the_new_id(tmp_path: Path) -> None:
    n = free_instance()
    old = n + 1
    lo, hi = SYSID_RANGE  # MAV_SYS_ID's range
    new = lo + (n + 100) % (hi - lo + 1)  # in it, and never the old id
    with (vehicle(tmp_path, n, sysid=None, lockstep=False),
          GroundStation(n, heartbeat_hz=None, vehicle_sysid=None) as gcs):
        gcs.wait_for("HEARTBEAT", lambda m: m.get_srcSystem() == old, DISCOVERY_TIMEOUT_S)
        gcs.mav.param_set_send(old, 1, b"MAV_SYS_ID", encode_param_value(new, INT32, True),
                               INT32)
        echo = gcs.wait_for("PARAM_VALUE", lambda m: m.param_id == "MAV_SYS_ID")
        assert decode_param_value(echo.param_value, INT32, True) == new
        assert gcs.heartbeat_sources(1.5) == {old}  # PX4: @reboot_required true
        gcs.mav.command_long_send(old, 1, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 0,
                                  1, 0, 0, 0, 0, 0, 0)
        ack = gcs.wait_for("COMMAND_ACK",
                           lambda m: m.command == M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN)
        assert ack.result == M.MAV_RESULT_ACCEPTED and ack.get_srcSystem() == old
        gcs.wait_for("HEARTBEAT", lambda m: m.get_srcSystem() == new)
        assert gcs.heartbeat_sources(1.5) == {new}
        gcs.mav.param_request_read_send(new, 1, b"MAV_SYS_ID", -1)
        value = gcs.wait_for("PARAM_VALUE", lambda m: m.param_id == "MAV_SYS_ID")
        assert value.get_srcSystem() == new
        assert decode_param_value(value.param_value, INT32, True) == new


# --- MAVProxy: no fence breach -------------------------------------------------------------


def test_mavproxy_connects_without_a_fence_breach(tmp_path: Path) -> None:
    n = free_instance()
    port = gcs_port(n)
    mavproxy = Path(sys.executable).with_name("mavproxy.py")
    assert mavproxy.exists(), "MAVProxy is a dev dependency (pyproject.toml)"
    args = [sys.executable, str(mavproxy), f"--master=udpin:{LOOPBACK}:{port}",
            "--non-interactive", f"--state-basedir={tmp_path}"]
    log = tmp_path / "mavproxy.log"
    with (vehicle(tmp_path, n, sysid=None, lockstep=False),
          process(args, log, ready=f"online system {n + 1}", ready_timeout_s=60.0)):
        # MAVProxy's fence module judges every SYS_STATUS (1 Hz): several of them
        conn_limit = time.monotonic() + 4.0
        while time.monotonic() < conn_limit:
            time.sleep(0.1)
    text = log.read_text(errors="replace")
    assert "Mode LOITER" in text, text  # it decoded the vehicle's heartbeats
    assert "fence breach" not in text, text


# --- the offboard notices it lost OFFBOARD -------------------------------------------------


def test_offboard_notices_a_ground_station_taking_the_vehicle_out_of_offboard(
        tmp_path: Path) -> None:
    n = free_instance()
    mission = long_mission(tmp_path)
    with (vehicle(tmp_path, n) as veh, GroundStation(n) as gcs,
          offboard(tmp_path, n, str(mission), "--check") as (offb, out, log)):
        gcs.wait_for("HEARTBEAT", lambda m: m.custom_mode == OFFBOARD and m.base_mode & ARMED,
                     timeout_s=120.0)
        ack = gcs.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                          MainMode.AUTO, AutoSubMode.LOITER)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        rc = offb.wait(60.0)
        # the vehicle stays where the ground station put it: the offboard did not land it
        hb = gcs.wait_for("HEARTBEAT", timeout_s=5.0)
        gcs.collect(1.5)
        hbs = [m for _, m in gcs.received if m.get_type() == "HEARTBEAT"][-2:]
        assert veh.poll() is None
    output = log.read_text(errors="replace")
    assert rc == EXIT_MODE_LOST, output
    assert "offboard control lost" in output and "AUTO.LOITER" in output, output
    for m in (hb, *hbs):
        assert m.custom_mode == LOITER and m.base_mode & ARMED, m
    assert "Mode: AUTO.LAND" not in gcs.texts()
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["complete"] is False
    assert metrics["check"]["status"] == CHECK_NOT_CHECKED
    assert metrics["check"]["failures"] is None
    assert "flight incomplete: the tolerances were not checked" in output
    assert (out / "timeseries.csv").exists()


# --- SIGINT ------------------------------------------------------------------------------


def test_vehicle_ends_cleanly_on_sigint(tmp_path: Path) -> None:
    n = free_instance()
    with vehicle(tmp_path, n, lockstep=False) as veh:
        os.kill(veh.pid, signal.SIGINT)
        rc = veh.wait(30.0)
        stop(veh)
    text = (tmp_path / "vehicle.log").read_text(errors="replace")
    assert rc == 0, text  # a vehicle runs until stopped: that is its normal end
    assert f"qfsitl vehicle {n} counters: " in text, text
    assert "Traceback" not in text and "KeyboardInterrupt" not in text, text


# --- the offboard targets the vehicle's system ---------------------------------------------


def test_offboard_flies_a_vehicle_of_another_system_id_and_refuses_a_wrong_one(
        tmp_path: Path) -> None:
    """The vehicle ignores commands to other systems, so an offboard that addressed system 1
    would never get OFFBOARD nor arm: the flight completing shows it targeted system 7."""
    n = free_instance()
    with vehicle(tmp_path, n, sysid=7):
        rc, output, out = run_offboard(tmp_path, n, "steps_short.yaml", "--sysid", "9",
                                       "--connect-timeout", "3", name="wrong")
        assert rc == EXIT_VEHICLE_LOST, output
        assert "no vehicle with system id 9" in output and "heard system 7" in output, output
        rc, output, out = run_offboard(tmp_path, n, "steps_short.yaml", "--check")
    assert rc == 0, output
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["complete"] and metrics["check"]["status"] == "passed", metrics["check"]
