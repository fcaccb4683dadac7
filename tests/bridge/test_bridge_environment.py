"""Earth field, standard atmosphere, GPS and noise of the bridges' sensor models."""

from __future__ import annotations

import argparse
import dataclasses
import math
import statistics
import struct
from pathlib import Path

import pytest
import yaml

from qfsitl.apps import vehicle as vehicle_app
from qfsitl.compose.vehicle import sensor_config
from qfsitl.math.rotations import euler_to_quat
from qfsitl.mavlink.frames import DEFAULT_HOME, Home, geodetic_to_ned
from qfsitl.mission import Sensors, load_mission
from sim_vehicle.bridge import environment as env
from sim_vehicle.sensors import SensorConfig
from tests.sitl import MISSIONS

# PX4's own table (src/lib/world_magnetic_model/geo_magnetic_tables.hpp, WMM-2020 for
# 2024.41, bilinear lookup of geo_mag_declination.cpp) at its default home 47.397742,
# 8.545594: declination 3.406°, inclination 63.157°, strength 48 239 nT.
PX4_TABLE_HOME = (3.406, 63.157, 0.48239)
#: the noise a flight stack gets from the default mission's ``sensors``
MISSION_NOISE = env.NoiseConfig.from_sensors(sensor_config(Sensors()))


def rest_state(pos=(0.0, 0.0, 0.0), psi=0.0):
    y = [0.0] * 17
    y[0:3] = pos
    y[6:10] = euler_to_quat(0.0, 0.0, psi)
    return y


def test_field_agrees_with_px4_table_at_home():
    n, e, d = env.earth_field_ned_gauss(DEFAULT_HOME.lat_deg, DEFAULT_HOME.lon_deg,
                                        DEFAULT_HOME.alt_amsl_m)
    decl = math.degrees(math.atan2(e, n))
    incl = math.degrees(math.atan2(d, math.hypot(n, e)))
    strength = math.sqrt(n * n + e * e + d * d)
    # PX4's checks allow 20° and 0.2 G (EKF2_MAG_CHK_INC/STR); we are far closer
    assert decl == pytest.approx(PX4_TABLE_HOME[0], abs=0.5)
    assert incl == pytest.approx(PX4_TABLE_HOME[1], abs=1.0)
    assert strength == pytest.approx(PX4_TABLE_HOME[2], abs=0.005)


def test_mag_rotates_with_heading():
    e = env.Environment(noise=None)
    north = e.imu(rest_state(), (0.0, 0.0, 0.0)).mag_frd_gauss
    east = e.imu(rest_state(psi=-math.pi / 2), (0.0, 0.0, 0.0)).mag_frd_gauss  # NWU yaw -90° = east
    assert north[0] == pytest.approx(e.mag_ned_gauss[0], abs=1e-5)
    assert north[2] == pytest.approx(e.mag_ned_gauss[2], abs=1e-5)  # down = FRD z at level
    # nose east: the northern component appears on the body's left (−y FRD)
    assert east[1] == pytest.approx(-e.mag_ned_gauss[0], abs=1e-5)


def test_standard_atmosphere():
    assert env.isa_pressure_pa(0.0) == pytest.approx(101325.0)
    # the value that made PX4's baro and GPS agree at its home (shared/flightstacks README)
    assert env.isa_pressure_pa(488.0) / 100.0 == pytest.approx(955.98, abs=0.01)
    assert env.isa_temperature_c(488.0) == pytest.approx(11.828, abs=1e-3)
    assert env.isa_altitude_m(env.isa_pressure_pa(1234.5)) == pytest.approx(1234.5, abs=1e-6)


def test_baro_follows_height_and_accel_is_specific_force():
    e = env.Environment(noise=None)
    ground = e.imu(rest_state(), (0.0, 0.0, 0.0))
    up = e.imu(rest_state((0.0, 0.0, 10.0)), (0.0, 0.0, 0.0))
    assert ground.pressure_hpa == pytest.approx(955.98, abs=0.01)
    assert ground.pressure_alt_m == pytest.approx(488.0, abs=0.01)
    assert up.pressure_alt_m - ground.pressure_alt_m == pytest.approx(10.0, abs=0.01)
    assert ground.accel_frd_m_s2 == pytest.approx((0.0, 0.0, -9.81), abs=1e-5)
    climbing = e.imu(rest_state(), (0.0, 0.0, 2.0))  # accelerating up: reads more than g
    assert climbing.accel_frd_m_s2[2] == pytest.approx(-11.81, abs=1e-5)


def f32(x):
    return struct.pack("<f", x)


@pytest.mark.parametrize("noise", [None, MISSION_NOISE])
def test_values_never_repeat_bit_for_bit(noise):
    e = env.Environment(noise=noise, seed=3)
    y = rest_state()
    prev = None
    for _ in range(300):
        s = e.imu(y, (0.0, 0.0, 0.0))
        flat = [*s.accel_frd_m_s2, *s.gyro_frd_rad_s, *s.mag_frd_gauss, s.pressure_hpa,
                s.pressure_alt_m, s.temperature_c]
        if prev is not None:
            for a, b in zip(flat, prev, strict=True):
                assert f32(a) != f32(b)
        prev = flat
    if noise is None:
        assert e.nudged > 0  # the truth alone would have repeated


def test_noise_is_seeded():
    y = rest_state()
    a = env.Environment(seed=7, noise=MISSION_NOISE).imu(y, (0.0, 0.0, 0.0))
    b = env.Environment(seed=7, noise=MISSION_NOISE).imu(y, (0.0, 0.0, 0.0))
    c = env.Environment(seed=8, noise=MISSION_NOISE).imu(y, (0.0, 0.0, 0.0))
    assert a == b
    assert a != c
    assert a.accel_frd_m_s2[2] == pytest.approx(-9.81, abs=5 * MISSION_NOISE.accel_std_m_s2)


def test_gps_fix_at_the_true_position():
    home = Home(47.0, 8.0, 500.0)
    e = env.Environment(home, noise=None)
    y = rest_state((10.0, 5.0, 3.0))  # NWU: 10 m north, 5 m west, 3 m up
    y[3:6] = [1.0, 2.0, -0.5]
    fix = e.gps(y)
    n, e_, d = geodetic_to_ned(fix.lat_deg, fix.lon_deg, fix.alt_amsl_m, home)
    assert (n, e_, d) == pytest.approx((10.0, -5.0, -3.0), abs=1e-6)
    assert fix.vel_ned_m_s == pytest.approx((1.0, -2.0, 0.5))
    assert fix.fix_type == 3 and fix.satellites >= 10


def test_never_repeat_in_batches_is_the_same_as_one_by_one():
    """The IMU's channels go through ``_NeverRepeat.many`` (one float32 rounding in C): the
    same values and nudges as channel by channel."""
    from sim_vehicle.bridge.environment import _NeverRepeat

    rows = [[0.1, -9.81, 3.0, 1e-7], [0.1, -9.81, 3.0000001, 1e-7], [0.2, -9.81, 3.0, 2e-7]]
    one, many = _NeverRepeat(6), _NeverRepeat(6)
    for row in rows:
        assert many.many(2, row) == [one(2 + k, x) for k, x in enumerate(row)]
    assert many.nudged == one.nudged > 0 and many._last == one._last


# --- the noise is the mission's --------------------------------------------------------------


def test_each_channel_takes_its_noise_from_the_sensors():
    s = SensorConfig(True, position_std_m=0.11, velocity_std_m_s=0.22, attitude_std_rad=0.33,
                     rate_std_rad_s=0.44, accel_std_m_s2=0.55, baro_std_pa=66.0,
                     mag_std_gauss=0.77)
    assert env.NoiseConfig.from_sensors(s) == env.NoiseConfig(
        accel_std_m_s2=0.55, gyro_std_rad_s=0.44, mag_std_gauss=0.77,
        baro_std_hpa=66.0 / env.PA_PER_HPA, gps_pos_std_m=0.11, gps_alt_std_m=0.11,
        gps_vel_std_m_s=0.22)
    assert env.NoiseConfig.from_sensors(dataclasses.replace(s, noise=False)) is None


def _mission_with_sensors(tmp_path: Path, **sensors: float) -> Path:
    doc = yaml.safe_load((MISSIONS / "steps.yaml").read_text())
    doc["sensors"] = {**doc.get("sensors", {}), **sensors}
    path = tmp_path / "noisy.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def _bridge(*argv: str) -> env.Environment:
    parser = argparse.ArgumentParser()
    vehicle_app.register(parser.add_subparsers())
    opts, setup = vehicle_app.options_from_args(parser.parse_args(["vehicle", *argv]))
    return setup.bridge_environment(opts.home)


def test_vehicle_bridge_gets_the_missions_sensor_noise(tmp_path):
    path = _mission_with_sensors(tmp_path, accel_std_m_s2=0.07, rate_std_rad_s=0.003,
                                 mag_std_gauss=0.004, baro_std_pa=2.5, position_std_m=0.03,
                                 velocity_std_m_s=0.04)
    mission = load_mission(path)
    e = _bridge("--bridge", "px4", "--mission", str(path))
    assert e.noise == env.NoiseConfig.from_sensors(sensor_config(mission.sensors))
    assert e.noise.accel_std_m_s2 == mission.sensors.accel_std_m_s2
    quiet = _bridge("--bridge", "px4", "--mission", str(path), "--no-noise")
    assert quiet.noise == env.NoiseConfig(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # the truth


def test_the_bridges_samples_spread_as_the_mission_says(tmp_path):
    """The sample standard deviation of the accelerometer and gyro at rest is the mission's,
    within five standard errors (a sample std of N normal draws has a relative standard
    error of 1 / sqrt(2 (N - 1)))."""
    path = _mission_with_sensors(tmp_path, accel_std_m_s2=0.08, rate_std_rad_s=0.006)
    mission = load_mission(path)
    e = _bridge("--bridge", "px4", "--mission", str(path))
    n = 4000
    samples = [e.imu(rest_state(), (0.0, 0.0, 0.0)) for _ in range(n)]
    tolerance = 5.0 / math.sqrt(2 * (n - 1))
    for axis in range(3):
        accel = statistics.stdev(s.accel_frd_m_s2[axis] for s in samples)
        gyro = statistics.stdev(s.gyro_frd_rad_s[axis] for s in samples)
        assert accel == pytest.approx(mission.sensors.accel_std_m_s2, rel=tolerance)
        assert gyro == pytest.approx(mission.sensors.rate_std_rad_s, rel=tolerance)
