"""The world a flight stack's estimator expects: Earth field, atmosphere, GPS, with noise.

- **Magnetic field** at the home location from the World Magnetic Model (``pygeomag``,
  WMM-2025 coefficients) for a fixed decimal year: PX4 compares the magnetometer's strength
  and inclination with its own WMM table (``src/lib/world_magnetic_model``;
  ``EKF2_MAG_CHK_STR`` 0.2 G, ``EKF2_MAG_CHK_INC`` 20°) and uses the table's declination for
  heading. At PX4's default home its table (WMM-2020 for 2024.41) gives declination 3.41°,
  inclination 63.16°, 0.4824 G; WMM-2025 for 2025.0 gives 3.42°, 63.50°, 0.4832 G. The
  field is evaluated once at home (a few km of flight change it by far less than the noise).
- **Barometer** from the ICAO standard atmosphere at home altitude + height: PX4 fuses baro
  and GPS heights, so they must agree (1013.25 hPa at 488 m gave "height estimate not
  stable"; 955.98 hPa did not).
- **GPS** from ``qfsitl.mavlink.frames.ned_to_geodetic`` (flat earth around home).
- **Noise**: seeded white noise on every channel, and every channel is guaranteed to change
  from one sample to the next at float32 (the wire format): PX4 marks a sensor whose value
  repeats bit for bit as stale (``BARO #0 failed: STALE!``). The standard deviations are the
  mission's ``sensors`` (:meth:`NoiseConfig.from_sensors`); this module has none of its own.

Frames: world NED / body FRD on the output side (what MAVLink carries); the state list comes
from ``sim_vehicle.vehicle.Vehicle.y`` (NWU / FLU) and is converted through
``qfsitl.mavlink.frames`` only.
"""

from __future__ import annotations

import functools
import math
import struct
from array import array
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from qfsitl.mavlink.frames import (
    DEFAULT_HOME,
    Home,
    ned_to_geodetic,
    rotate_world_to_body,
    vec_flu_to_frd,
    vec_ned_to_nwu,
    vec_nwu_to_ned,
)
from sim_vehicle.sensors import SensorConfig

Vec3 = tuple[float, float, float]

# ICAO standard atmosphere, troposphere
ISA_P0_PA = 101325.0
ISA_T0_K = 288.15
ISA_LAPSE_K_M = 0.0065
ISA_G0_M_S2 = 9.80665
ISA_R_J_KG_K = 287.05287
_ISA_EXP = ISA_G0_M_S2 / (ISA_R_J_KG_K * ISA_LAPSE_K_M)  # 5.25588

#: Decimal year at which the field is evaluated (fixed: runs are reproducible).
DEFAULT_DECIMAL_YEAR = 2025.0
PA_PER_HPA = 100.0


def isa_pressure_pa(alt_amsl_m: float) -> float:
    """Static pressure [Pa] of the standard atmosphere at geopotential altitude [m AMSL]."""
    return ISA_P0_PA * (1.0 - ISA_LAPSE_K_M * alt_amsl_m / ISA_T0_K) ** _ISA_EXP


def isa_temperature_c(alt_amsl_m: float) -> float:
    """Temperature [°C] of the standard atmosphere at altitude [m AMSL]."""
    return ISA_T0_K - ISA_LAPSE_K_M * alt_amsl_m - 273.15


def isa_altitude_m(pressure_pa: float) -> float:
    """Pressure altitude [m AMSL] of a static pressure [Pa] (inverse of ``isa_pressure_pa``)."""
    return ISA_T0_K / ISA_LAPSE_K_M * (1.0 - (pressure_pa / ISA_P0_PA) ** (1.0 / _ISA_EXP))


def earth_field_ned_gauss(lat_deg: float, lon_deg: float, alt_amsl_m: float,
                          decimal_year: float = DEFAULT_DECIMAL_YEAR) -> Vec3:
    """Earth's magnetic field (north, east, down) [gauss] from the WMM (``pygeomag``)."""
    r = _wmm().calculate(glat=lat_deg, glon=lon_deg, alt=alt_amsl_m / 1000.0,
                                  time=decimal_year, allow_date_outside_lifespan=True)
    nt_to_gauss = 1e-5
    return (r.x * nt_to_gauss, r.y * nt_to_gauss, r.z * nt_to_gauss)


@functools.cache
def _wmm() -> Any:
    """The WMM model, loaded once (reading the coefficients takes tens of ms)."""
    from pygeomag import GeoMag

    return GeoMag()


@dataclass(frozen=True)
class NoiseConfig:
    """Standard deviations of the white noise on each sensor (0 disables one); no defaults:
    a flight stack's sensors are the mission's (:meth:`from_sensors`)."""

    accel_std_m_s2: float
    gyro_std_rad_s: float
    mag_std_gauss: float
    baro_std_hpa: float
    gps_pos_std_m: float
    gps_alt_std_m: float
    gps_vel_std_m_s: float

    @classmethod
    def from_sensors(cls, sensors: SensorConfig) -> NoiseConfig | None:
        """The flight stack's sensors from the vehicle's (the mission's ``sensors``): the
        accelerometer, gyro (``rate_std_rad_s``), magnetometer and barometer (Pa -> hPa) as
        they are; the GPS, the stack's position sensor, with the position noise on
        horizontal position and altitude and the velocity noise on velocity. The attitude
        noise has no channel here (the stack estimates its attitude). None (the truth) when
        ``sensors.noise`` is off."""
        if not sensors.noise:
            return None
        return cls(accel_std_m_s2=sensors.accel_std_m_s2, gyro_std_rad_s=sensors.rate_std_rad_s,
                   mag_std_gauss=sensors.mag_std_gauss,
                   baro_std_hpa=sensors.baro_std_pa / PA_PER_HPA,
                   gps_pos_std_m=sensors.position_std_m, gps_alt_std_m=sensors.position_std_m,
                   gps_vel_std_m_s=sensors.velocity_std_m_s)


@dataclass(frozen=True)
class GpsConfig:
    """What the simulated receiver reports besides its fix."""

    satellites: int = 12
    eph_m: float = 1.0  # horizontal accuracy (HIL_GPS.eph = 100 cm)
    epv_m: float = 1.0
    fix_type: int = 3  # 3D fix


class ImuFrd(NamedTuple):
    """One HIL_SENSOR sample: body FRD, specific force, rates, field; baro."""

    accel_frd_m_s2: Vec3
    gyro_frd_rad_s: Vec3
    mag_frd_gauss: Vec3
    pressure_hpa: float
    pressure_alt_m: float
    temperature_c: float


class GpsFix(NamedTuple):
    """One GPS fix: geodetic position, NED velocity, accuracies."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    vel_ned_m_s: Vec3
    eph_m: float
    epv_m: float
    satellites: int
    fix_type: int


class PositionFix(NamedTuple):
    """One sample of the paper's position sensor (a motion-capture system): NED position
    [m] and velocity [m/s] from home, each with its noise's standard deviation."""

    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    pos_std_m: float
    vel_std_m_s: float


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


class _NeverRepeat:
    """Keeps each channel's last float32 value; nudges a new value that equals it by one ulp."""

    def __init__(self, n: int) -> None:
        self._last: list[float | None] = [None] * n
        self.nudged = 0

    def __call__(self, i: int, x: float) -> float:
        v = _f32(x)
        if v == self._last[i]:
            v = float(np.nextafter(np.float32(v), np.float32(math.inf)))
            self.nudged += 1
        self._last[i] = v
        return v

    def many(self, i0: int, xs: list[float]) -> list[float]:
        """``[self(i0 + k, x) for k, x in enumerate(xs)]``, the float32 rounding done at
        once in C (``array('f')``): the IMU's 12 channels at 250 Hz times the speed-up."""
        vs = array("f", xs).tolist()
        last = self._last
        for k, v in enumerate(vs):
            if v == last[i0 + k]:
                vs[k] = float(np.nextafter(np.float32(v), np.float32(math.inf)))
                self.nudged += 1
        last[i0:i0 + len(vs)] = vs
        return vs


class Environment:
    """Sensor models around one home: IMU/mag/baro and GPS samples from the true state.

    ``y`` is the state list of ``sim_vehicle.vehicle.Vehicle.y`` (NWU / FLU);
    ``accel_nwu_m_s2`` is the true kinematic acceleration (``Vehicle.accel_m_s2``).
    ``noise`` must be given: the mission's (``NoiseConfig.from_sensors``), or None for the
    truth (still never repeating bit for bit).
    """

    def __init__(
        self,
        home: Home = DEFAULT_HOME,
        *,
        noise: NoiseConfig | None,
        gps: GpsConfig = GpsConfig(),
        seed: int = 0,
        decimal_year: float = DEFAULT_DECIMAL_YEAR,
        gravity_m_s2: float = 9.81,
    ) -> None:
        self.home = home
        self.noise = noise or NoiseConfig(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self.gps_config = gps
        self.gravity_m_s2 = gravity_m_s2
        self.mag_ned_gauss: Vec3 = earth_field_ned_gauss(home.lat_deg, home.lon_deg,
                                                         home.alt_amsl_m, decimal_year)
        self._mag_nwu = vec_ned_to_nwu(self.mag_ned_gauss)
        self._rng = np.random.default_rng(seed)
        self._block: list[list[float]] = []
        self._row = 0
        self._fresh = _NeverRepeat(18)

    def _normals(self) -> list[float]:
        if self._row >= len(self._block):
            self._block = self._rng.standard_normal((1024, 18)).tolist()
            self._row = 0
        row = self._block[self._row]
        self._row += 1
        return row

    @property
    def nudged(self) -> int:
        """How many values were nudged by one float32 ulp to avoid a bit-for-bit repeat."""
        return self._fresh.nudged

    def imu(self, y: list[float], accel_nwu_m_s2: Vec3) -> ImuFrd:
        """Accelerometer (specific force), gyro, magnetometer in body FRD; baro at the height."""
        c = self.noise
        n = self._normals()
        q = (y[6], y[7], y[8], y[9])
        ax, ay, az = accel_nwu_m_s2
        f_flu = rotate_world_to_body(q, (ax, ay, az + self.gravity_m_s2))
        f = vec_flu_to_frd(f_flu)
        w = vec_flu_to_frd((y[10], y[11], y[12]))
        m = vec_flu_to_frd(rotate_world_to_body(q, self._mag_nwu))
        alt = self.home.alt_amsl_m + y[2]
        p_hpa = isa_pressure_pa(alt) / PA_PER_HPA + c.baro_std_hpa * n[9]
        v = self._fresh.many(0, [
            f[0] + c.accel_std_m_s2 * n[0], f[1] + c.accel_std_m_s2 * n[1],
            f[2] + c.accel_std_m_s2 * n[2],
            w[0] + c.gyro_std_rad_s * n[3], w[1] + c.gyro_std_rad_s * n[4],
            w[2] + c.gyro_std_rad_s * n[5],
            m[0] + c.mag_std_gauss * n[6], m[1] + c.mag_std_gauss * n[7],
            m[2] + c.mag_std_gauss * n[8],
            p_hpa])
        p32 = v[9]
        v += self._fresh.many(10, [isa_altitude_m(p32 * PA_PER_HPA), isa_temperature_c(alt)])
        return ImuFrd((v[0], v[1], v[2]), (v[3], v[4], v[5]), (v[6], v[7], v[8]), v[9], v[10],
                      v[11])

    def gps(self, y: list[float]) -> GpsFix:
        """A 3D fix at the true position and velocity plus noise."""
        c = self.noise
        n = self._normals()
        pn, pe, pd = vec_nwu_to_ned((y[0], y[1], y[2]))
        vn, ve, vd = vec_nwu_to_ned((y[3], y[4], y[5]))
        lat, lon, alt = ned_to_geodetic(
            (pn + c.gps_pos_std_m * n[12], pe + c.gps_pos_std_m * n[13],
             pd + c.gps_alt_std_m * n[14]), self.home)
        g = self.gps_config
        return GpsFix(
            lat, lon, alt,
            (vn + c.gps_vel_std_m_s * n[15], ve + c.gps_vel_std_m_s * n[16],
             vd + c.gps_vel_std_m_s * n[17]),
            g.eph_m, g.epv_m, g.satellites, g.fix_type,
        )

    def position(self, y: list[float]) -> PositionFix:
        """The paper's position sensor: the true NED position and velocity plus the
        mission's position and velocity noise (the GPS's, ``NoiseConfig.from_sensors``)."""
        c = self.noise
        n = self._normals()
        pn, pe, pd = vec_nwu_to_ned((y[0], y[1], y[2]))
        vn, ve, vd = vec_nwu_to_ned((y[3], y[4], y[5]))
        return PositionFix(
            (pn + c.gps_pos_std_m * n[12], pe + c.gps_pos_std_m * n[13],
             pd + c.gps_alt_std_m * n[14]),
            (vn + c.gps_vel_std_m_s * n[15], ve + c.gps_vel_std_m_s * n[16],
             vd + c.gps_vel_std_m_s * n[17]),
            c.gps_pos_std_m, c.gps_vel_std_m_s)


__all__ = [
    "DEFAULT_DECIMAL_YEAR",
    "Environment",
    "GpsConfig",
    "GpsFix",
    "ImuFrd",
    "NoiseConfig",
    "PositionFix",
    "earth_field_ned_gauss",
    "isa_altitude_m",
    "isa_pressure_pa",
    "isa_temperature_c",
]
