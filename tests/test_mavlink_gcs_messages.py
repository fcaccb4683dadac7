"""Outgoing message builders: frames, units, and that everything packs."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink import gcs_messages as gm
from qfsitl.mavlink.codec import MavCodec
from qfsitl.mavlink.frames import DEFAULT_HOME, euler_zyx_to_quat
from qfsitl.mavlink.ids import GCS_COMPID, GCS_SYSID
from sim_vehicle.flightstack.commander import Commander

VEHICLE = MavCodec()
GCS = MavCodec(GCS_SYSID, GCS_COMPID)


def over_the_wire(msg: mavlink.MAVLink_message) -> mavlink.MAVLink_message:
    (out,) = GCS.decode(VEHICLE.pack(msg))
    return out


HOVER_10M = gm.VehicleSnapshot(t_s=12.5, pos_nwu_m=(0.0, 0.0, 10.0), on_ground=False)


def test_ten_metres_up() -> None:
    lp = over_the_wire(gm.local_position_ned(HOVER_10M))
    assert lp.z == -10.0 and lp.x == 0.0 and lp.time_boot_ms == 12500
    gp = over_the_wire(gm.global_position_int(HOVER_10M))
    assert gp.relative_alt == 10000 and gp.alt == 498000
    assert gp.lat == round(DEFAULT_HOME.lat_deg * 1e7)
    assert gp.lon == round(DEFAULT_HOME.lon_deg * 1e7)
    gps = over_the_wire(gm.gps_raw_int(HOVER_10M))
    assert gps.alt == 498000 and gps.fix_type == mavlink.GPS_FIX_TYPE_3D_FIX
    hil = over_the_wire(gm.hil_state_quaternion(HOVER_10M))
    assert hil.alt == 498000 and hil.time_usec == 12_500_000


def test_velocity_and_position_signs() -> None:
    snap = gm.VehicleSnapshot(
        t_s=1.0, pos_nwu_m=(5.0, 2.0, 3.0), vel_nwu_m_s=(1.0, 2.0, 0.5), on_ground=False
    )
    lp = gm.local_position_ned(snap)
    assert (lp.x, lp.y, lp.z) == (5.0, -2.0, -3.0)
    assert (lp.vx, lp.vy, lp.vz) == (1.0, -2.0, -0.5)
    gp = gm.global_position_int(snap)
    assert (gp.vx, gp.vy, gp.vz) == (100, -200, -50)
    assert gp.lon < round(DEFAULT_HOME.lon_deg * 1e7)  # west of home
    hil = gm.hil_state_quaternion(snap)
    assert (hil.vx, hil.vy, hil.vz) == (100, -200, -50)
    assert hil.true_airspeed == round(math.sqrt(1 + 4 + 0.25) * 100)


def test_yaw_and_rates() -> None:
    snap = gm.VehicleSnapshot(
        t_s=0.0,
        quat_nwu_flu_wxyz=euler_zyx_to_quat((0.1, 0.2, math.pi / 2)),
        omega_flu_rad_s=(0.1, 0.2, 0.3),
    )
    att = gm.attitude(snap)
    assert (att.roll, att.pitch, att.yaw) == pytest.approx((0.1, -0.2, -math.pi / 2))
    assert (att.rollspeed, att.pitchspeed, att.yawspeed) == pytest.approx((0.1, -0.2, -0.3))
    assert gm.global_position_int(snap).hdg == 27000  # nose west = heading 270 deg
    aq = gm.attitude_quaternion(snap)
    w, x, y, z = snap.quat_nwu_flu_wxyz
    assert (aq.q1, aq.q2, aq.q3, aq.q4) == pytest.approx((w, x, -y, -z))
    hil = gm.hil_state_quaternion(snap)
    assert list(hil.attitude_quaternion) == pytest.approx([w, x, -y, -z])
    assert hil.pitchspeed == pytest.approx(-0.2)


def test_hil_state_accelerometer_in_mg_frd() -> None:
    rest = gm.hil_state_quaternion(gm.VehicleSnapshot(t_s=0.0))
    assert (rest.xacc, rest.yacc) == (0, 0)
    assert rest.zacc == round(-9.81 / gm.ONE_G_M_S2 * 1000)  # -1000 mG: -g on FRD z
    free_fall = gm.VehicleSnapshot(t_s=0.0, accel_nwu_m_s2=(0.0, 0.0, -9.81))
    assert gm.hil_state_quaternion(free_fall).zacc == 0
    # accelerating north while level: +x in FRD
    fwd = gm.VehicleSnapshot(t_s=0.0, accel_nwu_m_s2=(gm.ONE_G_M_S2, 0.0, 0.0))
    assert gm.hil_state_quaternion(fwd).xacc == 1000


def test_hil_sensor_is_frd() -> None:
    s = gm.SensorSample(
        t_s=2.0, accel_flu_m_s2=(0.1, 0.2, 9.8), gyro_flu_rad_s=(0.01, 0.02, 0.03),
        mag_flu_gauss=(0.2, 0.05, -0.4), pressure_hpa=955.5, pressure_alt_m=490.0,
        temperature_c=21.0,
    )  # fmt: skip
    m = over_the_wire(gm.hil_sensor(s))
    assert m.time_usec == 2_000_000
    assert (m.xacc, m.yacc, m.zacc) == pytest.approx((0.1, -0.2, -9.8), rel=1e-6)
    assert (m.xgyro, m.ygyro, m.zgyro) == pytest.approx((0.01, -0.02, -0.03), rel=1e-6)
    assert (m.xmag, m.ymag, m.zmag) == pytest.approx((0.2, -0.05, 0.4), rel=1e-6)
    assert m.abs_pressure == pytest.approx(955.5) and m.pressure_alt == pytest.approx(490.0)
    assert m.fields_updated == gm.HIL_SENSOR_ALL_FIELDS


def test_autopilot_version_capabilities() -> None:
    av = over_the_wire(gm.autopilot_version())
    for cap in (
        mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
        mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT,
        mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
        mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
        mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET,
        mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
    ):
        assert av.capabilities & cap
    assert av.flight_sw_version == gm.encode_sw_version(1, 15, 0)
    assert av.flight_sw_version >> 24 == 1


def test_heartbeat_sys_status_extended_home() -> None:
    fs = Commander()
    hb = over_the_wire(gm.heartbeat(fs.heartbeat_fields()))
    assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4)
    assert hb.custom_mode == fs.custom_mode and hb.mavlink_version == 3
    ss = over_the_wire(gm.sys_status(gm.VehicleSnapshot(t_s=0.0, battery_current_a=3.2)))
    assert ss.voltage_battery == 12600 and ss.current_battery == 320
    assert ss.battery_remaining == 100
    # healthy idle vehicle: everything present is healthy, and the (absent) fence is not breached
    assert ss.onboard_control_sensors_health == (ss.onboard_control_sensors_present
                                                 | mavlink.MAV_SYS_STATUS_GEOFENCE)
    es = gm.extended_sys_state(fs.landed_state(True))
    assert es.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    home = over_the_wire(gm.home_position())
    assert home.altitude == 488000 and home.latitude == 473977420


def test_builder_covers_every_buildable_id_and_all_pack() -> None:
    fs = Commander()
    b = gm.GcsMessageBuilder()
    snap = gm.VehicleSnapshot(
        t_s=3.0, pos_nwu_m=(1.0, -2.0, 4.0), vel_nwu_m_s=(100.0, -400.0, 50.0),  # saturates
        quat_nwu_flu_wxyz=euler_zyx_to_quat((0.3, -0.2, 2.0)), on_ground=False,
        battery_current_a=None, battery_remaining_frac=None,
    )  # fmt: skip
    sensor = gm.SensorSample(t_s=3.0)
    for mid in sorted(gm.BUILDABLE_MSG_IDS):
        msg = b.build(mid, snap, fs.heartbeat_fields(), fs.landed_state(False), sensor)
        assert msg is not None and msg.get_msgId() == mid
        assert over_the_wire(msg).get_msgId() == mid
    assert b.build(mavlink.MAVLINK_MSG_ID_HIL_SENSOR, snap, fs.heartbeat_fields(), 1) is None
    assert b.build(9999, snap, fs.heartbeat_fields(), 1) is None
    many = b.build_many([0, 30, 9999], snap, fs.heartbeat_fields(), 1)
    assert [m.get_msgId() for m in many] == [0, 30]


def test_statustext_is_cut_to_50_bytes() -> None:
    st = over_the_wire(gm.statustext("x" * 80, mavlink.MAV_SEVERITY_WARNING))
    assert st.text == "x" * 50 and st.severity == mavlink.MAV_SEVERITY_WARNING


def test_gcs_connection_sequence_through_all_services() -> None:
    """What QGroundControl/MAVSDK do on connect, dispatched the way the vehicle app will."""
    from sim_vehicle.flightstack.missions import PlanServer
    from sim_vehicle.flightstack.parameters import ParameterServer
    from sim_vehicle.flightstack.stream_commands import StreamCommands
    from sim_vehicle.flightstack.streams import StreamScheduler

    streams = StreamScheduler()
    fs, sc = Commander(), StreamCommands(streams)
    params, missions, builder = ParameterServer(), PlanServer(), gm.GcsMessageBuilder()
    snap = gm.VehicleSnapshot(t_s=1.0)

    def vehicle_rx(datagram: bytes) -> list[mavlink.MAVLink_message]:
        out: list[mavlink.MAVLink_message] = []
        for msg in VEHICLE.decode(datagram):
            res = sc.handle(msg, fs.config)
            if res is None:
                res = fs.handle(msg, snap.t_s)
            if res is not None:
                out += res.replies()
                out += builder.build_many(
                    res.send_now, snap, fs.heartbeat_fields(), fs.landed_state()
                )
            elif (replies := params.handle(msg)) is not None:
                out += replies
            elif (replies := missions.handle(msg)) is not None:
                out += replies
        return GCS.decode(VEHICLE.pack_many(out)) if out else []

    def req(command: int, p1: float = 0.0, p2: float = 0.0) -> bytes:
        return GCS.pack(
            mavlink.MAVLink_command_long_message(1, 1, command, 0, p1, p2, 0, 0, 0, 0, 0)
        )

    assert vehicle_rx(GCS.pack(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))) == []
    got = vehicle_rx(req(mavlink.MAV_CMD_REQUEST_MESSAGE, 148.0))
    assert [m.get_type() for m in got] == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
    got = vehicle_rx(GCS.pack(mavlink.MAVLink_param_request_list_message(1, 1)))
    assert len(got) == len(params) and got[-1].param_index == len(params) - 1
    for mission_type in (0, 1, 2):
        (count,) = vehicle_rx(
            GCS.pack(mavlink.MAVLink_mission_request_list_message(1, 1, mission_type))
        )
        assert (count.count, count.mission_type) == (0, mission_type)
    got = vehicle_rx(req(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 32.0, 20_000.0))
    assert got[0].result == mavlink.MAV_RESULT_ACCEPTED and streams.active()[32] == 50.0
    assert GCS.error_count() == 0 and VEHICLE.error_count() == 0


M = mavlink
PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK
FENCE = mavlink.MAV_SYS_STATUS_GEOFENCE
AHRS = mavlink.MAV_SYS_STATUS_AHRS


def _sys_status(**health: bool) -> mavlink.MAVLink_message:
    return over_the_wire(gm.sys_status(gm.VehicleSnapshot(t_s=0.0, **health)))


def test_sys_status_prearm_bit_is_what_mavsdk_reads_as_armable() -> None:
    """MAVSDK's is_armable is the PREARM_CHECK health bit (telemetry_impl.cpp,
    process_sys_status); PX4 reports it present and enabled."""
    ok, refused = _sys_status(prearm_ok=True), _sys_status(prearm_ok=False)
    for ss in (ok, refused):
        assert ss.onboard_control_sensors_present & PREARM
        assert ss.onboard_control_sensors_enabled & PREARM
    assert ok.onboard_control_sensors_health & PREARM
    assert not refused.onboard_control_sensors_health & PREARM


def test_sys_status_fence_never_breached_and_not_present() -> None:
    """MAVProxy prints "fence breach" when the GEOFENCE health bit is clear
    (mavproxy_fence.py handle_sys_status), present or not: no fence here, never breached."""
    for health in ({}, {"prearm_ok": False}, {"estimate_ok": False}):
        ss = _sys_status(**health)
        assert ss.onboard_control_sensors_health & FENCE
        assert not ss.onboard_control_sensors_present & FENCE
        assert not ss.onboard_control_sensors_enabled & FENCE


def test_sys_status_estimate_bits_unhealthy_in_emergency() -> None:
    ss = _sys_status(estimate_ok=False, prearm_ok=False)
    assert ss.onboard_control_sensors_present & AHRS
    assert not ss.onboard_control_sensors_health & AHRS
    assert not ss.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    assert ss.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO  # sensors ok
