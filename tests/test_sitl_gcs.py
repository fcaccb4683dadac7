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

One flight for the module (``flight``: the vehicle, the ground station, the offboard flying
the hover) and one test per behaviour, each asking the flying vehicle what it checks, in
the order QGC does; the last ones end the flight (``ended``) and read the exit statuses and
the vehicle's counters.
"""

from __future__ import annotations

import math
import struct
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.frames import DEFAULT_HOME
from qfsitl.mavlink.ids import GCS_COMPID, GCS_SYSID
from tests.gcs import (
    GroundStation,
    flying,
    mission_path,
    offboard,
    vehicle_counters,
)
from tests.sitl import STOP_TIMEOUT_S, free_instance, stop, vehicle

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
#: wall time since arming the last checks span at least: >= 5 s of positions, >= 5 heartbeats
#: (1 Hz) after the first flying one
SPAN_S = 6.5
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


@dataclass
class Flight:
    """The module's flight: processes, the ground station, what it saw first."""

    veh: subprocess.Popen
    offb: subprocess.Popen
    offb_log: Path
    gcs: GroundStation
    first_heartbeat: Any  # before the offboard started
    flying_from: int  # index in gcs.received of the first message once flying
    tmp: Path


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Flight]:
    """``qfsitl vehicle`` (real time, hover_10m.yaml) seen by the ground station, then the
    offboard flying it: yielded once the vehicle is armed in OFFBOARD."""
    tmp_path = tmp_path_factory.mktemp("gcs")
    n = free_instance()
    with (vehicle(tmp_path, n, mission=mission_path("hover_10m.yaml"), lockstep=False) as veh,
          GroundStation(n) as gcs):
        hb = gcs.wait_for("HEARTBEAT", timeout_s=30.0)
        with offboard(tmp_path, n, "hover_10m.yaml") as (offb, _, offb_log):
            gcs.wait_for("HEARTBEAT", flying, timeout_s=60.0)
            yield Flight(veh, offb, offb_log, gcs, hb, len(gcs.received), tmp_path)


@pytest.fixture(scope="module")
def hover(flight: Flight) -> dict[str, list]:
    """3 s of the hover's telemetry once the yaw step is done, by message type (the slow
    streams waited for: HOME_POSITION comes at 0.5 Hz)."""
    gcs = flight.gcs
    gcs.wait_for("ATTITUDE", lambda m: abs(m.yaw + math.radians(30)) < YAW_TOL_RAD,
                 timeout_s=30.0)  # the yaw step (30 deg in NWU is -30 deg in NED)
    by_type: dict[str, list] = {}
    for m in gcs.collect(3.0):
        by_type.setdefault(m.get_type(), []).append(m)
    for mtype in ("HOME_POSITION", "SYS_STATUS", "EXTENDED_SYS_STATE", "GPS_RAW_INT"):
        if mtype not in by_type:  # slow streams (HOME_POSITION 0.5 Hz)
            by_type[mtype] = [gcs.wait_for(mtype, timeout_s=5.0)]
    return by_type


def _since_flying(flight: Flight, mtype: str, wall_s: float) -> list[tuple[float, Any]]:
    """(arrival, message) of ``mtype`` since the offboard armed, listening on until that
    span covers at least ``wall_s`` seconds of wall time (alone, the test waits for it)."""
    armed_at = flight.gcs.received[flight.flying_from - 1][0]  # the first flying HEARTBEAT
    flight.gcs.collect(max(0.0, armed_at + wall_s - time.monotonic()))
    return [(w, m) for w, m in flight.gcs.received[flight.flying_from:]
            if m.get_type() == mtype]


# --- QGC's initial connection, while the vehicle flies -----------------------------------


def test_the_first_heartbeat_is_a_px4_quadrotor_in_a_custom_mode(flight: Flight) -> None:
    hb = flight.first_heartbeat
    assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def test_autopilot_version_is_sent_on_request_with_px4s_capabilities(flight: Flight) -> None:
    gcs = flight.gcs
    ack = gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert (ack.target_system, ack.target_component) == (GCS_SYSID, GCS_COMPID)
    ver = gcs.wait_for("AUTOPILOT_VERSION", timeout_s=5.0)
    assert ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert ver.flight_sw_version >> 24 == 1  # PX4 v1.x: QGC enables its PX4 plugin


def test_component_metadata_is_not_provided_and_said_so(flight: Flight) -> None:
    ack = flight.gcs.command(M.MAV_CMD_REQUEST_MESSAGE, COMPONENT_METADATA_ID)
    assert ack.result != M.MAV_RESULT_ACCEPTED  # not provided, and said so


def test_the_parameter_download_has_every_index_once_and_table_i_values(
        flight: Flight) -> None:
    params = _download_params(flight.gcs)
    assert {"COM_OF_LOSS_T", "SIM_MASS", "MAV_SYS_ID", "SYS_AUTOSTART"} <= set(params)
    assert params["COM_OF_LOSS_T"][0] == 0.5
    assert params["SIM_MASS"][0] == 0.5  # Table I: the vehicle's true mass, kg


def test_a_parameter_set_is_echoed_and_read_back_by_name_and_index(flight: Flight) -> None:
    gcs = flight.gcs
    params = _download_params(gcs)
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


def test_mission_fence_and_rally_lists_are_empty(flight: Flight) -> None:
    gcs = flight.gcs
    for mission_type in (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_FENCE,
                         M.MAV_MISSION_TYPE_RALLY):
        gcs.mav.mission_request_list_send(1, 1, mission_type)
        count = gcs.wait_for("MISSION_COUNT", lambda m, t=mission_type: m.mission_type == t)
        assert count.count == 0
        assert (count.target_system, count.target_component) == (GCS_SYSID, GCS_COMPID)
        gcs.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED, mission_type)


def test_an_unknown_command_is_unsupported(flight: Flight) -> None:
    ack = flight.gcs.command(31999)  # no such MAV_CMD
    assert ack.result == M.MAV_RESULT_UNSUPPORTED


# --- telemetry of the hover ---------------------------------------------------------------


def test_local_position_is_the_10m_hover(hover: dict[str, list]) -> None:
    for m in hover["LOCAL_POSITION_NED"]:
        assert abs(m.z + HOVER_Z_M) <= Z_TOL_M, m
        assert abs(m.x) <= Z_TOL_M and abs(m.y) <= Z_TOL_M, m


def test_home_position_is_the_default_home(hover: dict[str, list]) -> None:
    home = hover["HOME_POSITION"][-1]
    assert home.latitude == round(DEFAULT_HOME.lat_deg * 1e7)
    assert home.longitude == round(DEFAULT_HOME.lon_deg * 1e7)
    assert home.altitude == round(DEFAULT_HOME.alt_amsl_m * 1000)


def test_global_position_is_10m_above_home_heading_330(hover: dict[str, list]) -> None:
    home = hover["HOME_POSITION"][-1]
    for m in hover["GLOBAL_POSITION_INT"]:
        assert abs(m.relative_alt - 10_000) <= REL_ALT_TOL_MM, m
        assert abs(m.alt - home.altitude - 10_000) <= REL_ALT_TOL_MM, m
        assert abs(m.lat - home.latitude) <= 5 and abs(m.lon - home.longitude) <= 8, m
        assert abs(m.hdg - 33_000) <= 200, m  # 330 deg, centidegrees


def test_attitude_is_level_at_the_yaw_step(hover: dict[str, list]) -> None:
    for m in hover["ATTITUDE"]:
        assert abs(m.roll) <= LEVEL_TOL_RAD and abs(m.pitch) <= LEVEL_TOL_RAD, m
        assert abs(m.yaw + math.radians(30)) <= YAW_TOL_RAD, m


def test_gps_has_a_3d_fix_at_the_hover_height(hover: dict[str, list]) -> None:
    home = hover["HOME_POSITION"][-1]
    for m in hover["GPS_RAW_INT"]:
        assert m.fix_type == M.GPS_FIX_TYPE_3D_FIX and m.satellites_visible >= 6
        assert abs(m.alt - home.altitude - 10_000) <= REL_ALT_TOL_MM, m


def test_extended_sys_state_says_in_air(hover: dict[str, list]) -> None:
    for m in hover["EXTENDED_SYS_STATE"]:
        assert m.landed_state == M.MAV_LANDED_STATE_IN_AIR, m


def test_sys_status_has_gps_healthy_and_no_errors(hover: dict[str, list]) -> None:
    for m in hover["SYS_STATUS"]:
        assert m.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_GPS
        assert m.errors_comm == 0 and m.errors_count1 == 0, m  # no bad input here


# --- streams and clocks -------------------------------------------------------------------


def test_set_message_interval_changes_a_streams_rate(flight: Flight) -> None:
    gcs = flight.gcs
    default_hz = _rate_hz(gcs, "ATTITUDE")
    ack = gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 20_000)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    fast_hz = _rate_hz(gcs, "ATTITUDE")
    ack = gcs.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    iv = gcs.wait_for("MESSAGE_INTERVAL", lambda m: m.message_id == M.MAVLINK_MSG_ID_ATTITUDE)
    assert iv.interval_us == 20_000
    assert abs(default_hz - 20.0) <= RATE_TOL * 20.0, default_hz
    assert abs(fast_hz - 50.0) <= RATE_TOL * 50.0, fast_hz


def test_simulated_time_advances_as_the_wall_clock(flight: Flight) -> None:
    """Real time: time_boot_ms advanced as the wall clock did, over at least 5 s."""
    pos = [(w, m.time_boot_ms * 1e-3)
           for w, m in _since_flying(flight, "LOCAL_POSITION_NED", SPAN_S)]
    (w0, t0), (w1, t1) = pos[0], pos[-1]
    assert w1 - w0 >= 5.0
    assert abs((t1 - t0) / (w1 - w0) - 1.0) <= REAL_TIME_TOL, (t1 - t0, w1 - w0)


def test_every_heartbeat_since_arming_is_armed_offboard_active(flight: Flight) -> None:
    hbs = [m for _, m in _since_flying(flight, "HEARTBEAT", SPAN_S)]
    assert len(hbs) >= 5
    for m in hbs:
        assert flying(m) and m.system_status == M.MAV_STATE_ACTIVE, m


# --- the end of the flight ----------------------------------------------------------------


@pytest.fixture(scope="module")
def ended(flight: Flight) -> Flight:
    """The flight ended: the offboard interrupted (checked flying first), then the
    vehicle; the tests that read the flight itself come before these."""
    assert flight.offb.poll() is None, flight.offb_log.read_text()
    stop(flight.offb, timeout_s=STOP_TIMEOUT_S)
    stop(flight.veh, timeout_s=STOP_TIMEOUT_S)
    return flight


def test_the_offboard_exits_130_when_interrupted(ended: Flight) -> None:
    assert ended.offb.returncode == 130, ended.offb_log.read_text()  # as documented


def test_the_vehicle_exits_0_when_stopped(ended: Flight) -> None:
    assert ended.veh.returncode == 0


def test_the_vehicles_counters_show_no_refused_command_and_no_bad_datagram(
        ended: Flight) -> None:
    counters = vehicle_counters(ended.tmp / "vehicle.log")
    assert counters["refused_commands"] == 0
    for link in ("offboard_link", "gcs_link"):
        c = counters[link]
        assert c["decoded"] > 0 and c["received"] > 0
        errors = {k: c[k] for k in ("bad_crc", "malformed", "unknown", "truncated", "empty")}
        assert not any(errors.values()), (link, errors)
