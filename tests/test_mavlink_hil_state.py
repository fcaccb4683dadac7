"""The per-period state encoder (HIL_STATE_QUATERNION) against the frame definitions.

``fill_hil_state_quaternion`` is what the vehicle sends every control period (and PX4 reads
as ground truth). A known state, described in words (nose west and 10° down, flying north
and up, accelerating north, yawing left), must give the fields MAVLink's conventions say:
world NED, body FRD, quaternion body -> world, cm/s, mG, degE7, mm AMSL. The expectations are
derived by hand or from geometry (where the nose points), never from the conversion
functions under test; ``qfsitl/mavlink/frames.py`` only supplies the home, the Earth
radius of its local projection and g.
"""

from __future__ import annotations

import math

import pytest

from qfsitl.math.rotations import euler_to_quat, quat_rotate, specific_force_body
from qfsitl.mavlink import gcs_messages as gm
from qfsitl.mavlink.codec import MavCodec
from qfsitl.mavlink.frames import DEFAULT_HOME, EARTH_RADIUS_M, ONE_G_M_S2
from qfsitl.mavlink.ids import GCS_SYSID

G = ONE_G_M_S2
PITCH_DOWN_RAD = math.radians(10.0)
T_US = 12_345_678
# The paper's frames: world NWU (x north, y west, z up), body FLU. Nose west = yaw +90°
# (counter-clockwise seen from above); a positive pitch about the left axis (y) turns the
# nose down (right-hand rule: x -> -z).
Q_NOSE_WEST_10_DOWN = euler_to_quat(0.0, PITCH_DOWN_RAD, math.pi / 2)
POS_NWU_M = (100.0, 50.0, 10.0)  # 100 m north, 50 m west, 10 m up
VEL_NWU_M_S = (1.0, 2.0, 0.5)  # 1 m/s north, 2 m/s west, 0.5 m/s up
OMEGA_FLU_RAD_S = (0.1, 0.2, 0.3)  # about the nose, the left wing, the up axis


def _encode(quat, accel_nwu_m_s2=(0.0, 0.0, 0.0), omega=OMEGA_FLU_RAD_S):
    msg = gm.empty_hil_state_quaternion()
    gm.fill_hil_state_quaternion(
        msg, T_US, POS_NWU_M, VEL_NWU_M_S, quat, omega,
        specific_force_body(quat, accel_nwu_m_s2, G))
    (wire,) = MavCodec(GCS_SYSID).decode(MavCodec().pack(msg))  # and it survives the wire
    assert wire.get_type() == "HIL_STATE_QUATERNION"
    return wire


def test_the_quaternion_points_the_nose_west_and_down_in_ned():
    m = _encode(Q_NOSE_WEST_10_DOWN)
    q_ned_frd = tuple(m.attitude_quaternion)
    assert sum(c * c for c in q_ned_frd) == pytest.approx(1.0, abs=1e-6)
    # body FRD x (the nose) in world NED: west is -east, down is +down
    nose = quat_rotate(q_ned_frd, (1.0, 0.0, 0.0))
    assert nose == pytest.approx((0.0, -math.cos(PITCH_DOWN_RAD), math.sin(PITCH_DOWN_RAD)),
                                 abs=1e-6)
    # body FRD y (the right wing) points north when facing west, level
    right = quat_rotate(q_ned_frd, (0.0, 1.0, 0.0))
    assert right == pytest.approx((1.0, 0.0, 0.0), abs=1e-6)
    # body FRD z (down through the belly) points down, tipped forward (west) with the nose
    belly = quat_rotate(q_ned_frd, (0.0, 0.0, 1.0))
    assert belly == pytest.approx((0.0, math.sin(PITCH_DOWN_RAD), math.cos(PITCH_DOWN_RAD)),
                                  abs=1e-6)


def test_rates_are_frd_in_rad_s():
    m = _encode(Q_NOSE_WEST_10_DOWN)
    # p about the nose: the same axis in FLU and FRD; q about the left wing = -(about the
    # right wing); r yawing left (counter-clockwise from above) = -(about the belly)
    assert (m.rollspeed, m.pitchspeed, m.yawspeed) == pytest.approx((0.1, -0.2, -0.3),
                                                                    rel=1e-6)


def test_velocity_is_ned_in_cm_s_and_airspeed_is_the_ground_speed():
    m = _encode(Q_NOSE_WEST_10_DOWN)
    assert (m.vx, m.vy, m.vz) == (100, -200, -50)  # north, east = -west, down = -up
    speed_cm_s = round(math.sqrt(1.0 + 4.0 + 0.25) * 100)
    assert m.true_airspeed == m.ind_airspeed == speed_cm_s


def test_position_is_dege7_and_mm_amsl_around_home():
    m = _encode(Q_NOSE_WEST_10_DOWN)
    lat0 = math.radians(DEFAULT_HOME.lat_deg)
    dlat_deg = math.degrees(100.0 / EARTH_RADIUS_M)  # 100 m north
    dlon_deg = -math.degrees(50.0 / (EARTH_RADIUS_M * math.cos(lat0)))  # 50 m west
    assert m.lat == pytest.approx((DEFAULT_HOME.lat_deg + dlat_deg) * 1e7, abs=1)
    assert m.lon == pytest.approx((DEFAULT_HOME.lon_deg + dlon_deg) * 1e7, abs=1)
    assert m.lon < round(DEFAULT_HOME.lon_deg * 1e7)  # west of home
    assert m.alt == round((DEFAULT_HOME.alt_amsl_m + 10.0) * 1000)  # 10 m up, mm AMSL
    assert m.time_usec == T_US


def test_accelerometer_is_specific_force_frd_in_mg():
    # level, nose west, accelerating north at 1 g: the right wing points north, so the
    # accelerometer reads +1 g on FRD y, and -1 g on FRD z (the thrust holding it up)
    level_west = euler_to_quat(0.0, 0.0, math.pi / 2)
    m = _encode(level_west, accel_nwu_m_s2=(G, 0.0, 0.0))
    assert (m.xacc, m.yacc, m.zacc) == (0, 1000, -1000)
    # nose 10° down, hovering (no acceleration): the reading is gravity's reaction, 1 g up
    # in the world; the nose points 10° below the horizon, so "up" is -sin 10° along it,
    # and -cos 10° along the belly (FRD z)
    m = _encode(Q_NOSE_WEST_10_DOWN)
    assert m.zacc == round(-math.cos(PITCH_DOWN_RAD) * 1000)
    assert m.xacc == round(-math.sin(PITCH_DOWN_RAD) * 1000)
    assert m.yacc == 0
    # free fall reads zero whatever the attitude
    m = _encode(Q_NOSE_WEST_10_DOWN, accel_nwu_m_s2=(0.0, 0.0, -G))
    assert (m.xacc, m.yacc, m.zacc) == (0, 0, 0)


def test_out_of_range_values_saturate_instead_of_raising():
    m = _encode(Q_NOSE_WEST_10_DOWN, accel_nwu_m_s2=(1e6, 0.0, 0.0))
    assert m.yacc == 2**15 - 1  # int16 field, mG
