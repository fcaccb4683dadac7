"""Frame conversions between the paper's frames and MAVLink's, in one place.

Conventions (fixed project-wide):

- the paper's E-frame is **NWU** (x north, y west, z up); body axes are **FLU**
  (x forward, y left, z up); quaternions are ``(w, x, y, z)`` and rotate body -> world;
- MAVLink uses **NED** (x north, y east, z down) and body **FRD** (x forward, y right, z down).

Both changes of frame are the same reflection-free flip ``T = diag(1, -1, -1)`` (a rotation by
pi about x), so:

- world vectors (position, velocity, acceleration): ``v_ned = (x, -y, -z)`` of ``v_nwu``;
- body vectors (rates, specific force, field): ``v_frd = (x, -y, -z)`` of ``v_flu``;
- attitude ``R_ned_frd = T R_nwu_flu T``: quaternion ``(w, x, -y, -z)``, Euler ZYX
  ``(phi, theta, psi) -> (phi, -theta, -psi)``.

Geodetic: local NED <-> latitude/longitude/altitude by a flat-earth (equirectangular)
approximation around the home position; good to centimetres within a few kilometres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from qfsitl.math.rotations import (
    euler_to_quat,
    quat_conj,
    quat_rotate,
    quat_to_euler,
    wrap_pi,
)

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

#: Standard gravity of MAVLink's milli-g fields [m/s^2] (PX4's CONSTANTS_ONE_G). Not the
#: simulated vehicle's gravity (``gravity_m_s2`` of its parameters, the paper's 9.81).
ONE_G_M_S2 = 9.80665

#: Mean earth radius used by the flat-earth projection [m] (PX4's CONSTANTS_RADIUS_OF_EARTH).
EARTH_RADIUS_M = 6371000.0


@dataclass(frozen=True)
class Home:
    """Origin of the local frame: geodetic position of NED/NWU (0, 0, 0).

    ``alt_amsl_m`` is the altitude above mean sea level [m]; latitude/longitude in degrees.
    """

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_amsl_m: float = 488.0


#: PX4 SITL's default home (Zurich, Irchel park).
DEFAULT_HOME = Home()


# --- vectors -----------------------------------------------------------------------------


def vec_nwu_to_ned(v_nwu: Vec3) -> Vec3:
    """World vector NWU -> NED (position [m], velocity [m/s], acceleration [m/s^2])."""
    return (v_nwu[0], -v_nwu[1], -v_nwu[2])


def vec_ned_to_nwu(v_ned: Vec3) -> Vec3:
    """World vector NED -> NWU (the flip is its own inverse)."""
    return (v_ned[0], -v_ned[1], -v_ned[2])


def vec_flu_to_frd(v_flu: Vec3) -> Vec3:
    """Body vector FLU -> FRD (rates [rad/s], specific force [m/s^2], field [gauss])."""
    return (v_flu[0], -v_flu[1], -v_flu[2])


def vec_frd_to_flu(v_frd: Vec3) -> Vec3:
    """Body vector FRD -> FLU."""
    return (v_frd[0], -v_frd[1], -v_frd[2])


# Named aliases, so call sites read as what they convert.
pos_nwu_to_ned = vec_nwu_to_ned
pos_ned_to_nwu = vec_ned_to_nwu
vel_nwu_to_ned = vec_nwu_to_ned
vel_ned_to_nwu = vec_ned_to_nwu
accel_nwu_to_ned = vec_nwu_to_ned
accel_ned_to_nwu = vec_ned_to_nwu
rates_flu_to_frd = vec_flu_to_frd
rates_frd_to_flu = vec_frd_to_flu


# --- attitude ----------------------------------------------------------------------------


def quat_nwu_flu_to_ned_frd(q_nwu_flu: Quat) -> Quat:
    """Attitude quaternion (w, x, y, z), body FLU -> world NWU, to body FRD -> world NED."""
    w, x, y, z = q_nwu_flu
    return (w, x, -y, -z)


def quat_ned_frd_to_nwu_flu(q_ned_frd: Quat) -> Quat:
    """Attitude quaternion FRD -> NED to FLU -> NWU (the same flip)."""
    w, x, y, z = q_ned_frd
    return (w, x, -y, -z)


def euler_nwu_flu_to_ned_frd(euler_rad: Vec3) -> Vec3:
    """Euler ZYX (roll phi, pitch theta, yaw psi) [rad] NWU/FLU -> NED/FRD, wrapped."""
    phi, theta, psi = euler_rad
    return (wrap_pi(phi), -theta, wrap_pi(-psi))


def euler_ned_frd_to_nwu_flu(euler_rad: Vec3) -> Vec3:
    """Euler ZYX [rad] NED/FRD -> NWU/FLU, wrapped."""
    phi, theta, psi = euler_rad
    return (wrap_pi(phi), -theta, wrap_pi(-psi))


def yaw_ned_to_nwu(yaw_ned_rad: float) -> float:
    """A MAVLink heading [rad] (NED: clockwise from north) -> the paper's yaw psi (NWU)."""
    return euler_ned_frd_to_nwu_flu((0.0, 0.0, yaw_ned_rad))[2]


quat_to_euler_zyx = quat_to_euler  # frame-agnostic: NWU/FLU in, paper angles out; NED/FRD too


def euler_zyx_to_quat(euler_rad: Vec3) -> Quat:
    """Euler ZYX (phi, theta, psi) [rad] to quaternion (w, x, y, z), body -> world."""
    return euler_to_quat(*euler_rad)


def rotate_world_to_body(q_wxyz: Quat, v_world: Vec3) -> Vec3:
    """Express a world vector in body axes: ``R(q)^T v`` (q rotates body -> world)."""
    return quat_rotate(quat_conj(q_wxyz), v_world)


# --- geodetic ----------------------------------------------------------------------------


def ned_to_geodetic(pos_ned_m: Vec3, home: Home = DEFAULT_HOME) -> tuple[float, float, float]:
    """Local NED [m] -> (lat [deg], lon [deg], alt AMSL [m]), equirectangular around home."""
    return ned_to_geodetic_at(pos_ned_m, home.lat_deg, home.lon_deg, home.alt_amsl_m)


def ned_to_geodetic_at(pos_ned_m: Vec3, lat0_deg: float, lon0_deg: float,
                       alt0_amsl_m: float) -> tuple[float, float, float]:
    """``ned_to_geodetic`` around the home (lat0 [deg], lon0 [deg], alt0 AMSL [m]) given as
    numbers (compiled callers have no ``Home``)."""
    n, e, d = pos_ned_m
    lat0 = math.radians(lat0_deg)
    lat_deg = lat0_deg + math.degrees(n / EARTH_RADIUS_M)
    lon_deg = lon0_deg + math.degrees(e / (EARTH_RADIUS_M * math.cos(lat0)))
    return (lat_deg, lon_deg, alt0_amsl_m - d)


def geodetic_to_ned(
    lat_deg: float, lon_deg: float, alt_amsl_m: float, home: Home = DEFAULT_HOME
) -> Vec3:
    """(lat [deg], lon [deg], alt AMSL [m]) -> local NED [m], inverse of ``ned_to_geodetic``."""
    lat0 = math.radians(home.lat_deg)
    n = math.radians(lat_deg - home.lat_deg) * EARTH_RADIUS_M
    e = math.radians(lon_deg - home.lon_deg) * EARTH_RADIUS_M * math.cos(lat0)
    return (n, e, home.alt_amsl_m - alt_amsl_m)


def geodetic_to_nwu(
    lat_deg: float, lon_deg: float, alt_amsl_m: float, home: Home = DEFAULT_HOME
) -> Vec3:
    """(lat [deg], lon [deg], alt AMSL [m]) -> paper-frame position NWU [m]."""
    return vec_ned_to_nwu(geodetic_to_ned(lat_deg, lon_deg, alt_amsl_m, home))


def nwu_to_geodetic(pos_nwu_m: Vec3, home: Home = DEFAULT_HOME) -> tuple[float, float, float]:
    """Paper-frame position NWU [m] -> (lat [deg], lon [deg], alt AMSL [m])."""
    return ned_to_geodetic(vec_nwu_to_ned(pos_nwu_m), home)


# --- Foxglove ----------------------------------------------------------------------------
# Foxglove's 3D panel works in right-handed frames with z up and bodies x forward, z up (ROS
# REP-103). The paper's E-frame NWU and body FLU are such frames, so Foxglove's "world" is
# the E-frame itself: positions pass unchanged, only the quaternion's order differs.


def quat_wxyz_to_foxglove_xyzw(q_wxyz: Quat) -> Quat:
    """Attitude (w, x, y, z), body FLU -> world NWU, as Foxglove's (x, y, z, w)."""
    w, x, y, z = q_wxyz
    return (x, y, z, w)

