"""A ground station sees the vehicle fly: QGroundControl's connection sequence over real UDP.

Three processes on 127.0.0.1: ``qfsitl vehicle`` in real time (its ground-station streams run
on the wall clock, so real time makes the rates and the flight share one clock), ``qfsitl
offboard`` hovering at 10 m (tests/missions/hover_10m.yaml), and this test as the ground
station (pymavlink's mavutil, system 255 / component 190 like QGC).

The sequence follows QGC's InitialConnectStateMachine (src/Vehicle/InitialConnectStateMachine.cc):
REQUEST_MESSAGE AUTOPILOT_VERSION, component information (which this vehicle does not
provide: an ack that is not ACCEPTED lets QGC move on), PARAM_REQUEST_LIST, then
MISSION_REQUEST_LIST for the mission, the geofence and the rally points; QGC heartbeats at
1 Hz throughout.
"""

from __future__ import annotations

import math
import struct

import pytest
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.frames import DEFAULT_HOME
from tests.gcs import (
    GCS_COMPID,
    GCS_SYSID,
    GroundStation,
    flying,
    mission_path,
    offboard,
    vehicle_counters,
)
from tests.sitl import free_instance, stop, vehicle

#: tier (see pyproject.toml): real processes on loopback
pytestmark = pytest.mark.sitl

M = mavlink
HOVER_Z_M = 10.0
# Tolerances. Position: the brief's +-5 cm (the in-process hover of hover_10m.yaml stays
# within 6 mm of 10 m, yaw step included). Attitude: the same run's |roll|, |pitch| stay
# below 1.6 mrad; 20 mrad leaves an order of magnitude. Rates: +-30 % of the set rate,
# counted over 2 s of wall time (the streams are scheduled on the wall clock, checked every
# 10 ms).
Z_TOL_M = 0.05
REL_ALT_TOL_MM = 50
LEVEL_TOL_RAD = 0.02
YAW_TOL_RAD = math.radians(2.0)
RATE_TOL = 0.30
RATE_WINDOW_S = 2.0
REAL_TIME_TOL = 0.2  # simulated / wall time over the flight's checks (~10 s), real time
COMPONENT_METADATA_ID = 397  # QGC's CompInfo request (not in pymavlink's common.xml yet)


def _f32(x: float) -> float:
    """``x`` rounded to float32, as PARAM_VALUE carries it."""
    return struct.unpack("<f", struct.pack("<f", x))[0]


def _rate_hz(gcs: GroundStation, mtype: str) -> float:
    msgs = gcs.collect(RATE_WINDOW_S)
    return sum(m.get_type() == mtype for m in msgs) / RATE_WINDOW_S


def _download_params(gcs: GroundStation) -> dict[str, tuple[float, int, int]]:
    """PARAM_REQUEST_LIST -> {name: (value, index, count)}; every index exactly once."""
    gcs.mav.param_request_list_send(1, 1)
    first = gcs.wait_for("PARAM_VALUE", timeout_s=10.0)
    count = first.param_count
    got = [first]
    while len(got) < count:
        got.append(gcs.wait_for("PARAM_VALUE", timeout_s=10.0))
    got += [m for m in gcs.collect(0.5) if m.get_type() == "PARAM_VALUE"]  # no extra ones
    assert {m.param_count for m in got} == {count}, "param_count changed during the download"
    indices = sorted(m.param_index for m in got)
    assert indices == list(range(count)), f"indices not 0..{count - 1} exactly once: {indices}"
    return {m.param_id: (m.param_value, m.param_index, m.param_count) for m in got}


def test_ground_station_connects_and_sees_the_vehicle_fly(tmp_path):
    n = free_instance()
    with (vehicle(tmp_path, n, mission=mission_path("hover_10m.yaml"), lockstep=False) as veh,
          GroundStation(n) as gcs):
        hb = gcs.wait_for("HEARTBEAT", timeout_s=30.0)
        assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4
        assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        with offboard(tmp_path, n, "hover_10m.yaml") as (offb, _, offb_log):
            gcs.wait_for("HEARTBEAT", flying, timeout_s=60.0)
            flying_from = len(gcs.received)

            # --- QGC's initial connection, while the vehicle flies -----------------------
            ack = gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            assert ack.result == M.MAV_RESULT_ACCEPTED
            assert (ack.target_system, ack.target_component) == (GCS_SYSID, GCS_COMPID)
            ver = gcs.wait_for("AUTOPILOT_VERSION", timeout_s=5.0)
            assert ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            assert ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            assert ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            assert ver.flight_sw_version >> 24 == 1  # PX4 v1.x: QGC enables its PX4 plugin
            ack = gcs.command(M.MAV_CMD_REQUEST_MESSAGE, COMPONENT_METADATA_ID)
            assert ack.result != M.MAV_RESULT_ACCEPTED  # not provided, and said so

            params = _download_params(gcs)
            assert {"COM_OF_LOSS_T", "SIM_MASS", "MAV_SYS_ID", "SYS_AUTOSTART"} <= set(params)
            assert params["COM_OF_LOSS_T"][0] == 0.5
            assert params["SIM_MASS"][0] == 0.5  # Table I: the vehicle's true mass, kg

            index = params["COM_OF_LOSS_T"][1]
            gcs.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 0.7, M.MAV_PARAM_TYPE_REAL32)
            echo = gcs.wait_for("PARAM_VALUE", lambda m: m.param_id == "COM_OF_LOSS_T")
            assert echo.param_value == _f32(0.7) and echo.param_index == index
            gcs.mav.param_request_read_send(1, 1, b"COM_OF_LOSS_T", -1)
            read = gcs.wait_for("PARAM_VALUE", lambda m: m.param_id == "COM_OF_LOSS_T")
            assert read.param_value == _f32(0.7)
            gcs.mav.param_request_read_send(1, 1, b"", index)
            read = gcs.wait_for("PARAM_VALUE", lambda m: m.param_index == index)
            assert read.param_id == "COM_OF_LOSS_T" and read.param_value == _f32(0.7)

            for mission_type in (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_FENCE,
                                 M.MAV_MISSION_TYPE_RALLY):
                gcs.mav.mission_request_list_send(1, 1, mission_type)
                count = gcs.wait_for("MISSION_COUNT",
                                     lambda m, t=mission_type: m.mission_type == t)
                assert count.count == 0
                assert (count.target_system, count.target_component) == (GCS_SYSID, GCS_COMPID)
                gcs.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED, mission_type)

            ack = gcs.command(31999)  # no such MAV_CMD
            assert ack.result == M.MAV_RESULT_UNSUPPORTED

            # --- telemetry of the hover ---------------------------------------------------
            gcs.wait_for("ATTITUDE", lambda m: abs(m.yaw + math.radians(30)) < YAW_TOL_RAD,
                         timeout_s=30.0)  # the yaw step (30 deg in NWU is -30 deg in NED)
            msgs = gcs.collect(3.0)
            by_type: dict[str, list] = {}
            for m in msgs:
                by_type.setdefault(m.get_type(), []).append(m)
            for mtype in ("HOME_POSITION", "SYS_STATUS", "EXTENDED_SYS_STATE", "GPS_RAW_INT"):
                if mtype not in by_type:  # slow streams (HOME_POSITION 0.5 Hz)
                    by_type[mtype] = [gcs.wait_for(mtype, timeout_s=5.0)]
            for m in by_type["LOCAL_POSITION_NED"]:
                assert abs(m.z + HOVER_Z_M) <= Z_TOL_M, m
                assert abs(m.x) <= Z_TOL_M and abs(m.y) <= Z_TOL_M, m
            home = by_type["HOME_POSITION"][-1]
            assert home.latitude == round(DEFAULT_HOME.lat_deg * 1e7)
            assert home.longitude == round(DEFAULT_HOME.lon_deg * 1e7)
            assert home.altitude == round(DEFAULT_HOME.alt_amsl_m * 1000)
            for m in by_type["GLOBAL_POSITION_INT"]:
                assert abs(m.relative_alt - 10_000) <= REL_ALT_TOL_MM, m
                assert abs(m.alt - home.altitude - 10_000) <= REL_ALT_TOL_MM, m
                assert abs(m.lat - home.latitude) <= 5 and abs(m.lon - home.longitude) <= 8, m
                assert abs(m.hdg - 33_000) <= 200, m  # 330 deg, centidegrees
            for m in by_type["ATTITUDE"]:
                assert abs(m.roll) <= LEVEL_TOL_RAD and abs(m.pitch) <= LEVEL_TOL_RAD, m
                assert abs(m.yaw + math.radians(30)) <= YAW_TOL_RAD, m
            for m in by_type["GPS_RAW_INT"]:
                assert m.fix_type == M.GPS_FIX_TYPE_3D_FIX and m.satellites_visible >= 6
                assert abs(m.alt - home.altitude - 10_000) <= REL_ALT_TOL_MM, m
            for m in by_type["EXTENDED_SYS_STATE"]:
                assert m.landed_state == M.MAV_LANDED_STATE_IN_AIR, m
            for m in by_type["SYS_STATUS"]:
                assert m.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_GPS
                assert m.errors_comm == 0 and m.errors_count1 == 0, m  # no bad input here

            # --- MAV_CMD_SET_MESSAGE_INTERVAL changes a stream's rate -----------------------
            default_hz = _rate_hz(gcs, "ATTITUDE")
            ack = gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 20_000)
            assert ack.result == M.MAV_RESULT_ACCEPTED
            fast_hz = _rate_hz(gcs, "ATTITUDE")
            ack = gcs.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE)
            assert ack.result == M.MAV_RESULT_ACCEPTED
            iv = gcs.wait_for("MESSAGE_INTERVAL",
                              lambda m: m.message_id == M.MAVLINK_MSG_ID_ATTITUDE)
            assert iv.interval_us == 20_000
            assert abs(default_hz - 20.0) <= RATE_TOL * 20.0, default_hz
            assert abs(fast_hz - 50.0) <= RATE_TOL * 50.0, fast_hz

            # real time: simulated time (time_boot_ms) advanced as the wall clock did
            pos = [(w, m.time_boot_ms * 1e-3) for w, m in gcs.received[flying_from:]
                   if m.get_type() == "LOCAL_POSITION_NED"]
            (w0, t0), (w1, t1) = pos[0], pos[-1]
            assert w1 - w0 >= 5.0
            assert abs((t1 - t0) / (w1 - w0) - 1.0) <= REAL_TIME_TOL, (t1 - t0, w1 - w0)

            # every heartbeat since the offboard armed: armed, OFFBOARD, ACTIVE
            hbs = [m for _, m in gcs.received[flying_from:] if m.get_type() == "HEARTBEAT"]
            assert len(hbs) >= 5
            for m in hbs:
                assert flying(m) and m.system_status == M.MAV_STATE_ACTIVE, m
            assert offb.poll() is None, offb_log.read_text()
            stop(offb)
            assert offb.returncode == 130, offb_log.read_text()  # interrupted, as documented
        stop(veh)
        assert veh.returncode == 0
    counters = vehicle_counters(tmp_path / "vehicle.log")
    assert counters["refused_commands"] == 0
    for link in ("offboard_link", "gcs_link"):
        c = counters[link]
        assert c["decoded"] > 0 and c["received"] > 0
        errors = {k: c[k] for k in ("bad_crc", "malformed", "unknown", "truncated", "empty")}
        assert not any(errors.values()), (link, errors)
