"""Outgoing MAVLink messages built from a vehicle snapshot (pure functions, no I/O).

``VehicleSnapshot`` is the vehicle state in the paper's frames (NWU world, FLU body), filled
by the vehicle app from the physics. Every builder converts to MAVLink's NED/FRD here, through
``frames``, and returns a pymavlink message object; pack it with ``codec.MavCodec.pack``.

Time stamps are simulated time: ``time_boot_ms = t_s * 1e3``, ``time_usec = t_s * 1e6``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.math.rotations import specific_force_body
from qfsitl.mavlink.frames import (
    DEFAULT_HOME,
    ONE_G_M_S2,
    Home,
    Quat,
    Vec3,
    ned_to_geodetic_at,
    nwu_to_geodetic,
    quat_nwu_flu_to_ned_frd,
    quat_to_euler_zyx,
    vec_flu_to_frd,
    vec_nwu_to_ned,
)
from qfsitl.mavlink.ids import DEFAULT_SYSID
from qfsitl.mavlink.message import MAVLinkMessage

#: AUTOPILOT_VERSION.capabilities: what this vehicle actually implements.
CAPABILITIES: int = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
)

#: PX4 release whose behaviour we mimic; reported so ground stations enable PX4 features.
PX4_COMPAT_VERSION: tuple[int, int, int] = (1, 15, 0)

_SENSORS: int = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
)
#: SYS_STATUS bits that depend on a finite state estimate (unhealthy during an emergency).
_ESTIMATE_BITS: int = (
    mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_AHRS
)
#: Present and enabled: the simulated sensors, the loops and the pre-arm check (as PX4).
SYS_STATUS_PRESENT: int = _SENSORS | _ESTIMATE_BITS | mavlink.MAV_SYS_STATUS_PREARM_CHECK
#: No geofence is implemented, so it is neither present nor enabled, and never breached:
#: its health bit is set, as ArduPilot does (MAVProxy says "fence breach" whenever the bit
#: is clear, present or not: ``mavproxy_fence.py`` ``handle_sys_status``).
_FENCE_OK: int = mavlink.MAV_SYS_STATUS_GEOFENCE

#: HIL_SENSOR.fields_updated: accel, gyro, mag, abs/diff pressure, pressure alt, temperature.
HIL_SENSOR_ALL_FIELDS = 0x1FFF

_ZERO3: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class VehicleSnapshot:
    """Vehicle state at simulated time ``t_s`` [s], paper frames (NWU world, FLU body).

    ``accel_nwu_m_s2`` is the kinematic acceleration (second derivative of position), not
    the specific force; builders derive the accelerometer reading from it and gravity.
    Battery: voltage [V], current [A] (None = not measured), remaining fraction 0..1 (None =
    unknown).
    """

    t_s: float
    pos_nwu_m: Vec3 = _ZERO3
    vel_nwu_m_s: Vec3 = _ZERO3
    quat_nwu_flu_wxyz: Quat = (1.0, 0.0, 0.0, 0.0)
    omega_flu_rad_s: Vec3 = _ZERO3
    accel_nwu_m_s2: Vec3 = _ZERO3
    on_ground: bool = True
    battery_voltage_v: float = 12.6
    battery_current_a: float | None = None
    battery_remaining_frac: float | None = 1.0
    gravity_m_s2: float = 9.81
    prearm_ok: bool = True  # the flight stack would arm now (MAV_SYS_STATUS_PREARM_CHECK)
    estimate_ok: bool = True  # the state estimate is finite (False: emergency)


class ImuSampleLike(Protocol):
    """Raw sensor sample, body FLU (``sim_vehicle.sensors.ImuSample`` has these fields)."""

    @property
    def t_s(self) -> float: ...
    @property
    def accel_flu_m_s2(self) -> Vec3: ...
    @property
    def gyro_flu_rad_s(self) -> Vec3: ...
    @property
    def mag_flu_gauss(self) -> Vec3: ...
    @property
    def pressure_hpa(self) -> float: ...
    @property
    def pressure_alt_m(self) -> float: ...
    @property
    def temperature_c(self) -> float: ...


@dataclass(frozen=True)
class SensorSample:
    """A concrete ``ImuSampleLike`` (tests, or apps without ``sim_vehicle``)."""

    t_s: float
    accel_flu_m_s2: Vec3 = (0.0, 0.0, 9.81)
    gyro_flu_rad_s: Vec3 = _ZERO3
    mag_flu_gauss: Vec3 = (0.21, 0.0, -0.43)
    pressure_hpa: float = 955.0
    pressure_alt_m: float = 488.0
    temperature_c: float = 20.0


class HeartbeatLike(Protocol):
    """What HEARTBEAT needs (``flightstack.HeartbeatFields`` has these fields)."""

    @property
    def type(self) -> int: ...
    @property
    def autopilot(self) -> int: ...
    @property
    def base_mode(self) -> int: ...
    @property
    def custom_mode(self) -> int: ...
    @property
    def system_status(self) -> int: ...
    @property
    def mavlink_version(self) -> int: ...


# --- scalar helpers ----------------------------------------------------------------------


def clamp_i16(x: float) -> int:
    """Round to the nearest int16 (saturating)."""
    return -32768 if x < -32768 else 32767 if x > 32767 else round(x)


def _u16(x: float) -> int:
    return max(0, min(65535, round(x)))


def _i32(x: float) -> int:
    return max(-(2**31), min(2**31 - 1, round(x)))




def time_boot_ms(t_s: float) -> int:
    """Simulated time [s] -> MAVLink time_boot_ms (uint32, wraps)."""
    return int(t_s * 1000.0) & 0xFFFFFFFF


def time_usec(t_s: float) -> int:
    """Simulated time [s] -> MAVLink time_usec (uint64)."""
    return max(0, round(t_s * 1e6))


def _cdeg_0_360(angle_rad: float) -> int:
    """Heading [rad] -> centidegrees in 0..35999."""
    return round(math.degrees(angle_rad) * 100.0) % 36000


def specific_force_frd_m_s2(snap: VehicleSnapshot) -> Vec3:
    """Accelerometer reading (specific force) in body FRD [m/s^2]: R^T (a - g), g down."""
    return vec_flu_to_frd(specific_force_body(snap.quat_nwu_flu_wxyz, snap.accel_nwu_m_s2,
                                              snap.gravity_m_s2))


# --- builders ----------------------------------------------------------------------------


def heartbeat(hb: HeartbeatLike) -> MAVLinkMessage:
    """HEARTBEAT from the flight stack's fields (``Commander.heartbeat_fields()``)."""
    return mavlink.MAVLink_heartbeat_message(
        hb.type, hb.autopilot, hb.base_mode, hb.custom_mode, hb.system_status, hb.mavlink_version
    )


def sys_status_health(snap: VehicleSnapshot) -> int:
    """``onboard_control_sensors_health``: the sensors always; the loops and the AHRS while
    the estimate is finite; the pre-arm check while arming would be accepted (MAVSDK's
    ``is_armable``); the (absent) geofence never breached."""
    health = _SENSORS | _FENCE_OK
    if snap.estimate_ok:
        health |= _ESTIMATE_BITS
    if snap.prearm_ok:
        health |= mavlink.MAV_SYS_STATUS_PREARM_CHECK
    return health


def sys_status(snap: VehicleSnapshot, load_frac: float = 0.0) -> MAVLinkMessage:
    """SYS_STATUS: sensors, loops and pre-arm check present and enabled, health as
    ``sys_status_health``; battery."""
    current_ca = -1 if snap.battery_current_a is None else clamp_i16(snap.battery_current_a * 100.0)
    remaining = (
        -1
        if snap.battery_remaining_frac is None
        else max(0, min(100, round(snap.battery_remaining_frac * 100.0)))
    )
    return mavlink.MAVLink_sys_status_message(
        SYS_STATUS_PRESENT, SYS_STATUS_PRESENT, sys_status_health(snap),
        _u16(load_frac * 1000.0), _u16(snap.battery_voltage_v * 1000.0), current_ca, remaining,
        0, 0, 0, 0, 0, 0,
    )  # fmt: skip


def attitude(snap: VehicleSnapshot) -> MAVLinkMessage:
    """ATTITUDE: Euler ZYX roll/pitch/yaw [rad] of FRD in NED and FRD body rates [rad/s]."""
    roll, pitch, yaw = quat_to_euler_zyx(quat_nwu_flu_to_ned_frd(snap.quat_nwu_flu_wxyz))
    p, q, r = vec_flu_to_frd(snap.omega_flu_rad_s)
    return mavlink.MAVLink_attitude_message(time_boot_ms(snap.t_s), roll, pitch, yaw, p, q, r)


def attitude_quaternion(snap: VehicleSnapshot) -> MAVLinkMessage:
    """ATTITUDE_QUATERNION: q (w, x, y, z) FRD -> NED and FRD body rates [rad/s]."""
    w, x, y, z = quat_nwu_flu_to_ned_frd(snap.quat_nwu_flu_wxyz)
    p, q, r = vec_flu_to_frd(snap.omega_flu_rad_s)
    return mavlink.MAVLink_attitude_quaternion_message(
        time_boot_ms(snap.t_s), w, x, y, z, p, q, r, [0.0, 0.0, 0.0, 0.0]
    )


def local_position_ned(snap: VehicleSnapshot) -> MAVLinkMessage:
    """LOCAL_POSITION_NED: position [m] and velocity [m/s] in NED about home."""
    x, y, z = vec_nwu_to_ned(snap.pos_nwu_m)
    vx, vy, vz = vec_nwu_to_ned(snap.vel_nwu_m_s)
    return mavlink.MAVLink_local_position_ned_message(time_boot_ms(snap.t_s), x, y, z, vx, vy, vz)


def global_position_int(snap: VehicleSnapshot, home: Home = DEFAULT_HOME) -> MAVLinkMessage:
    """GLOBAL_POSITION_INT: degE7, alt AMSL [mm], relative_alt above home [mm], NED cm/s."""
    lat, lon, alt = nwu_to_geodetic(snap.pos_nwu_m, home)
    vn, ve, vd = vec_nwu_to_ned(snap.vel_nwu_m_s)
    yaw_ned = quat_to_euler_zyx(quat_nwu_flu_to_ned_frd(snap.quat_nwu_flu_wxyz))[2]
    return mavlink.MAVLink_global_position_int_message(
        time_boot_ms(snap.t_s),
        _i32(lat * 1e7), _i32(lon * 1e7), _i32(alt * 1000.0),
        _i32(snap.pos_nwu_m[2] * 1000.0),
        clamp_i16(vn * 100.0), clamp_i16(ve * 100.0), clamp_i16(vd * 100.0),
        _cdeg_0_360(yaw_ned),
    )  # fmt: skip


def gps_raw_int(
    snap: VehicleSnapshot,
    home: Home = DEFAULT_HOME,
    *,
    satellites: int = 10,
    hdop: float = 0.8,
    vdop: float = 1.2,
    h_acc_m: float = 0.5,
    v_acc_m: float = 0.8,
    vel_acc_m_s: float = 0.2,
) -> MAVLinkMessage:
    """GPS_RAW_INT: a perfect 3D fix at the true position (noise belongs to the sensors)."""
    lat, lon, alt = nwu_to_geodetic(snap.pos_nwu_m, home)
    vn, ve, _ = vec_nwu_to_ned(snap.vel_nwu_m_s)
    ground_speed = math.hypot(vn, ve)
    cog = _cdeg_0_360(math.atan2(ve, vn)) if ground_speed > 0.1 else 65535
    alt_mm = _i32(alt * 1000.0)
    return mavlink.MAVLink_gps_raw_int_message(
        time_usec(snap.t_s), mavlink.GPS_FIX_TYPE_3D_FIX,
        _i32(lat * 1e7), _i32(lon * 1e7), alt_mm,
        _u16(hdop * 100.0), _u16(vdop * 100.0), _u16(ground_speed * 100.0), cog, satellites,
        alt_mm, round(h_acc_m * 1000.0), round(v_acc_m * 1000.0),
        round(vel_acc_m_s * 1000.0), 0, 0,
    )  # fmt: skip


def home_position(home: Home = DEFAULT_HOME, t_s: float = 0.0) -> MAVLinkMessage:
    """HOME_POSITION: home geodetic (degE7, mm AMSL); local position 0 (home is the origin)."""
    return mavlink.MAVLink_home_position_message(
        _i32(home.lat_deg * 1e7), _i32(home.lon_deg * 1e7), _i32(home.alt_amsl_m * 1000.0),
        0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, time_usec(t_s),
    )  # fmt: skip


def extended_sys_state(landed_state: int) -> MAVLinkMessage:
    """EXTENDED_SYS_STATE: not a VTOL; landed state (MAV_LANDED_STATE_*)."""
    return mavlink.MAVLink_extended_sys_state_message(
        mavlink.MAV_VTOL_STATE_UNDEFINED, landed_state
    )


def encode_sw_version(major: int, minor: int, patch: int, fw_type: int = 255) -> int:
    """PX4's flight_sw_version layout: major<<24 | minor<<16 | patch<<8 | type (255 official)."""
    return (major << 24) | (minor << 16) | (patch << 8) | fw_type


def autopilot_version(
    sysid: int = DEFAULT_SYSID, version: tuple[int, int, int] = PX4_COMPAT_VERSION
) -> MAVLinkMessage:
    """AUTOPILOT_VERSION: capabilities (MAVLINK2, PARAM_FLOAT/BYTEWISE, MISSION_INT, ...)."""
    sw = encode_sw_version(*version)
    custom = list(b"qfsitl\x00\x00")
    return mavlink.MAVLink_autopilot_version_message(
        CAPABILITIES, sw, sw, 0, 0, custom, [0] * 8, [0] * 8, 0, 0,
        0x5146_5349_0000_0000 | sysid, [0] * 18,
    )  # fmt: skip


def hil_state_quaternion_values(
    t_us: int, pos_nwu_m: Vec3, vel_nwu_m_s: Vec3, quat_nwu_flu_wxyz: Quat,
    omega_flu_rad_s: Vec3, specific_force_flu_m_s2: Vec3, home: Home = DEFAULT_HOME,
) -> tuple[float, ...]:
    """HIL_STATE_QUATERNION's fields in wire order, the quaternion expanded (the one
    encoder: ``fill_hil_state_quaternion`` and the lockstep's lean frame both take these).

    time_usec = simulated time [us]; q FRD -> NED; FRD rates [rad/s]; degE7 and alt AMSL [mm];
    NED velocity [cm/s]; airspeeds = ground speed (no wind) [cm/s]; specific force in body
    FRD [mG] (what PX4 reads as the accelerometer: about -1000 on z at rest).
    """
    return hil_state_quaternion_wire(t_us, pos_nwu_m, vel_nwu_m_s, quat_nwu_flu_wxyz,
                                     omega_flu_rad_s, specific_force_flu_m_s2, home.lat_deg,
                                     home.lon_deg, home.alt_amsl_m)


def hil_state_quaternion_wire(
    t_us: int, pos_nwu_m: Vec3, vel_nwu_m_s: Vec3, quat_nwu_flu_wxyz: Quat,
    omega_flu_rad_s: Vec3, specific_force_flu_m_s2: Vec3, lat0_deg: float, lon0_deg: float,
    alt0_amsl_m: float,
) -> tuple[float, ...]:
    """``hil_state_quaternion_values`` with the home as numbers (lat0, lon0 [deg], alt0 AMSL
    [m]): the one body, also compiled (``sim_vehicle.lockstep_period``, ``kernel_with``)."""
    qw, qx, qy, qz = quat_nwu_flu_to_ned_frd(quat_nwu_flu_wxyz)
    p, q, r = vec_flu_to_frd(omega_flu_rad_s)
    lat, lon, alt = ned_to_geodetic_at(vec_nwu_to_ned(pos_nwu_m), lat0_deg, lon0_deg,
                                       alt0_amsl_m)
    vn, ve, vd = vec_nwu_to_ned(vel_nwu_m_s)
    speed = _u16(math.sqrt(vn * vn + ve * ve + vd * vd) * 100.0)
    fx, fy, fz = vec_flu_to_frd(specific_force_flu_m_s2)
    k = 1000.0 / ONE_G_M_S2
    return (t_us, qw, qx, qy, qz, p, q, r, _i32(lat * 1e7), _i32(lon * 1e7), _i32(alt * 1000.0),
            clamp_i16(vn * 100.0), clamp_i16(ve * 100.0), clamp_i16(vd * 100.0), speed, speed,
            clamp_i16(fx * k), clamp_i16(fy * k), clamp_i16(fz * k))


def fill_hil_state_quaternion(
    msg: mavlink.MAVLink_hil_state_quaternion_message, t_us: int, pos_nwu_m: Vec3,
    vel_nwu_m_s: Vec3, quat_nwu_flu_wxyz: Quat, omega_flu_rad_s: Vec3,
    specific_force_flu_m_s2: Vec3, home: Home = DEFAULT_HOME,
) -> None:
    """Fill HIL_STATE_QUATERNION in place with ``hil_state_quaternion_values``."""
    v = hil_state_quaternion_values(t_us, pos_nwu_m, vel_nwu_m_s, quat_nwu_flu_wxyz,
                                    omega_flu_rad_s, specific_force_flu_m_s2, home)
    msg.time_usec = v[0]
    msg.attitude_quaternion = list(v[1:5])
    (msg.rollspeed, msg.pitchspeed, msg.yawspeed, msg.lat, msg.lon, msg.alt, msg.vx, msg.vy,
     msg.vz, msg.ind_airspeed, msg.true_airspeed, msg.xacc, msg.yacc, msg.zacc) = v[5:]


def empty_hil_state_quaternion() -> mavlink.MAVLink_hil_state_quaternion_message:
    """A HIL_STATE_QUATERNION to fill with ``fill_hil_state_quaternion``."""
    return mavlink.MAVLink_hil_state_quaternion_message(
        0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)


def hil_state_quaternion(snap: VehicleSnapshot, home: Home = DEFAULT_HOME) -> MAVLinkMessage:
    """HIL_STATE_QUATERNION: the true state (see ``fill_hil_state_quaternion``)."""
    msg = empty_hil_state_quaternion()
    fill_hil_state_quaternion(
        msg, time_usec(snap.t_s), snap.pos_nwu_m, snap.vel_nwu_m_s, snap.quat_nwu_flu_wxyz,
        snap.omega_flu_rad_s, specific_force_body(snap.quat_nwu_flu_wxyz, snap.accel_nwu_m_s2,
                                                  snap.gravity_m_s2), home)
    return msg


def hil_sensor_frd(t_us: int, accel_frd_m_s2: Vec3, gyro_frd_rad_s: Vec3,
                   mag_frd_gauss: Vec3, pressure_hpa: float, pressure_alt_m: float,
                   temperature_c: float, fields_updated: int = HIL_SENSOR_ALL_FIELDS,
                   sensor_id: int = 0) -> MAVLinkMessage:
    """HIL_SENSOR (the one encoder): raw IMU in body FRD (m/s^2, rad/s, gauss), baro [hPa],
    pressure altitude [m], temperature [°C]; no differential pressure."""
    ax, ay, az = accel_frd_m_s2
    gx, gy, gz = gyro_frd_rad_s
    mx, my, mz = mag_frd_gauss
    return mavlink.MAVLink_hil_sensor_message(
        t_us, ax, ay, az, gx, gy, gz, mx, my, mz, pressure_hpa, 0.0, pressure_alt_m,
        temperature_c, fields_updated, sensor_id,
    )  # fmt: skip


def hil_sensor(sample: ImuSampleLike, sensor_id: int = 0) -> MAVLinkMessage:
    """HIL_SENSOR from a body-FLU sample (``sim_vehicle.sensors.ImuSample``)."""
    return hil_sensor_frd(
        time_usec(sample.t_s), vec_flu_to_frd(sample.accel_flu_m_s2),
        vec_flu_to_frd(sample.gyro_flu_rad_s), vec_flu_to_frd(sample.mag_flu_gauss),
        sample.pressure_hpa, sample.pressure_alt_m, sample.temperature_c,
        HIL_SENSOR_ALL_FIELDS, sensor_id)


def statustext(text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> MAVLinkMessage:
    """STATUSTEXT: ASCII text, cut to the 50-byte field."""
    return mavlink.MAVLink_statustext_message(severity, text.encode("ascii", errors="replace")[:50])


def command_ack(
    command: int,
    result: int,
    target_system: int = 0,
    target_component: int = 0,
    progress: int = 0,
    result_param2: int = 0,
) -> MAVLinkMessage:
    """COMMAND_ACK for ``command`` (MAV_CMD) with ``result`` (MAV_RESULT) to the sender."""
    return mavlink.MAVLink_command_ack_message(
        command, result, progress, result_param2, target_system, target_component
    )


def message_interval(msg_id: int, interval_us: int) -> MAVLinkMessage:
    """MESSAGE_INTERVAL: -1 disabled, 0 not available, > 0 interval [us] (saturated to the
    int32 field; ``msg_id`` must be a uint16)."""
    return mavlink.MAVLink_message_interval_message(msg_id, _i32(interval_us))


#: Message ids ``GcsMessageBuilder.build`` can produce (for REQUEST_MESSAGE / intervals).
BUILDABLE_MSG_IDS: frozenset[int] = frozenset(
    {
        mavlink.MAVLINK_MSG_ID_HEARTBEAT,
        mavlink.MAVLINK_MSG_ID_SYS_STATUS,
        mavlink.MAVLINK_MSG_ID_ATTITUDE,
        mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
        mavlink.MAVLINK_MSG_ID_HOME_POSITION,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
        mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION,
        mavlink.MAVLINK_MSG_ID_HIL_SENSOR,
    }
)


class GcsMessageBuilder:
    """Builds any id of ``BUILDABLE_MSG_IDS`` for one vehicle (home, system id)."""

    def __init__(self, home: Home = DEFAULT_HOME, sysid: int = DEFAULT_SYSID) -> None:
        self.home = home
        self.sysid = sysid

    def build(
        self,
        msg_id: int,
        snap: VehicleSnapshot,
        hb: HeartbeatLike,
        landed_state: int,
        sensor: ImuSampleLike | None = None,
    ) -> MAVLinkMessage | None:
        """The message ``msg_id`` for this snapshot, or None if unknown/no sensor sample."""
        m = mavlink
        if msg_id == m.MAVLINK_MSG_ID_HEARTBEAT:
            return heartbeat(hb)
        if msg_id == m.MAVLINK_MSG_ID_ATTITUDE:
            return attitude(snap)
        if msg_id == m.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            return attitude_quaternion(snap)
        if msg_id == m.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return local_position_ned(snap)
        if msg_id == m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            return global_position_int(snap, self.home)
        if msg_id == m.MAVLINK_MSG_ID_GPS_RAW_INT:
            return gps_raw_int(snap, self.home)
        if msg_id == m.MAVLINK_MSG_ID_SYS_STATUS:
            return sys_status(snap)
        if msg_id == m.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return extended_sys_state(landed_state)
        if msg_id == m.MAVLINK_MSG_ID_HOME_POSITION:
            return home_position(self.home, snap.t_s)
        if msg_id == m.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return autopilot_version(self.sysid)
        if msg_id == m.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
            return hil_state_quaternion(snap, self.home)
        if msg_id == m.MAVLINK_MSG_ID_HIL_SENSOR:
            return None if sensor is None else hil_sensor(sensor)
        return None

    def build_many(
        self,
        msg_ids: Sequence[int],
        snap: VehicleSnapshot,
        hb: HeartbeatLike,
        landed_state: int,
        sensor: ImuSampleLike | None = None,
    ) -> list[MAVLinkMessage]:
        """Build each id (e.g. ``StreamScheduler.due(t)``), skipping those that yield None."""
        out = []
        for mid in msg_ids:
            msg = self.build(mid, snap, hb, landed_state, sensor)
            if msg is not None:
                out.append(msg)
        return out
