"""Frame conversions NWU/FLU <-> NED/FRD and local <-> geodetic."""

from __future__ import annotations

import math
import random

import pytest

from qfsitl.mavlink import frames as fr


def _rotmat(q: fr.Quat) -> list[list[float]]:
    w, x, y, z = q
    return [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]


def _random_euler(rng: random.Random) -> fr.Vec3:
    return (rng.uniform(-3.1, 3.1), rng.uniform(-1.4, 1.4), rng.uniform(-3.1, 3.1))


def _angles_close(a: fr.Vec3, b: fr.Vec3, tol: float = 1e-9) -> bool:
    return all(abs(fr.wrap_pi(x - y)) < tol for x, y in zip(a, b, strict=True))


def test_ten_metres_up_is_ned_minus_ten() -> None:
    assert fr.pos_nwu_to_ned((0.0, 0.0, 10.0)) == (0.0, 0.0, -10.0)
    assert fr.pos_ned_to_nwu((0.0, 0.0, -10.0)) == (0.0, 0.0, 10.0)


def test_west_is_negative_east() -> None:
    assert fr.vel_nwu_to_ned((1.0, 2.0, 3.0)) == (1.0, -2.0, -3.0)


def test_yaw_plus_90_nwu_is_minus_90_ned() -> None:
    e_ned = fr.euler_nwu_flu_to_ned_frd((0.0, 0.0, math.radians(90.0)))
    assert e_ned[2] == pytest.approx(math.radians(-90.0))
    q_ned = fr.quat_nwu_flu_to_ned_frd(fr.euler_zyx_to_quat((0.0, 0.0, math.radians(90.0))))
    assert fr.quat_to_euler_zyx(q_ned)[2] == pytest.approx(math.radians(-90.0))


def test_nose_west_points_along_minus_east() -> None:
    # body x axis in NED for a vehicle yawed +90 deg in NWU (nose west)
    q_ned = fr.quat_nwu_flu_to_ned_frd(fr.euler_zyx_to_quat((0.0, 0.0, math.pi / 2)))
    r = _rotmat(q_ned)
    assert [r[0][0], r[1][0], r[2][0]] == pytest.approx([0.0, -1.0, 0.0], abs=1e-12)


def test_vector_round_trips() -> None:
    rng = random.Random(3)
    for _ in range(200):
        v = (rng.uniform(-9, 9), rng.uniform(-9, 9), rng.uniform(-9, 9))
        assert fr.vec_ned_to_nwu(fr.vec_nwu_to_ned(v)) == v
        assert fr.vec_frd_to_flu(fr.vec_flu_to_frd(v)) == v
        assert fr.rates_frd_to_flu(fr.rates_flu_to_frd(v)) == v
        assert fr.accel_ned_to_nwu(fr.accel_nwu_to_ned(v)) == v


def test_quat_and_euler_round_trips() -> None:
    rng = random.Random(4)
    for _ in range(200):
        e = _random_euler(rng)
        q = fr.euler_zyx_to_quat(e)
        assert fr.quat_ned_frd_to_nwu_flu(fr.quat_nwu_flu_to_ned_frd(q)) == q
        assert _angles_close(fr.euler_ned_frd_to_nwu_flu(fr.euler_nwu_flu_to_ned_frd(e)), e)
        assert _angles_close(fr.quat_to_euler_zyx(q), e)


def test_quaternion_conversion_agrees_with_euler_conversion() -> None:
    rng = random.Random(5)
    for _ in range(200):
        e_nwu = _random_euler(rng)
        q_ned = fr.quat_nwu_flu_to_ned_frd(fr.euler_zyx_to_quat(e_nwu))
        assert _angles_close(fr.quat_to_euler_zyx(q_ned), fr.euler_nwu_flu_to_ned_frd(e_nwu))


def test_quaternion_conversion_is_t_r_t() -> None:
    rng = random.Random(6)
    t = [1.0, -1.0, -1.0]
    for _ in range(50):
        q = fr.euler_zyx_to_quat(_random_euler(rng))
        r = _rotmat(q)
        r_ned = _rotmat(fr.quat_nwu_flu_to_ned_frd(q))
        for i in range(3):
            for j in range(3):
                assert r_ned[i][j] == pytest.approx(t[i] * r[i][j] * t[j], abs=1e-12)


def test_rotate_world_to_body_is_rt() -> None:
    rng = random.Random(7)
    for _ in range(50):
        q = fr.euler_zyx_to_quat(_random_euler(rng))
        v = (rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-5, 5))
        r = _rotmat(q)
        expect = [sum(r[k][i] * v[k] for k in range(3)) for i in range(3)]
        assert list(fr.rotate_world_to_body(q, v)) == pytest.approx(expect, abs=1e-12)


def test_geodetic_home_and_offsets() -> None:
    home = fr.DEFAULT_HOME
    assert (home.lat_deg, home.lon_deg, home.alt_amsl_m) == (47.397742, 8.545594, 488.0)
    assert fr.ned_to_geodetic((0.0, 0.0, 0.0)) == (home.lat_deg, home.lon_deg, 488.0)
    lat, lon, alt = fr.ned_to_geodetic((1000.0, 0.0, -10.0))
    assert lat - home.lat_deg == pytest.approx(1000.0 / 111194.93, rel=1e-5)
    assert lon == home.lon_deg and alt == 498.0
    lat, lon, _ = fr.ned_to_geodetic((0.0, 1000.0, 0.0))
    assert lon - home.lon_deg == pytest.approx(
        1000.0 / (111194.93 * math.cos(math.radians(home.lat_deg))), rel=1e-5
    )
    assert fr.nwu_to_geodetic((0.0, 0.0, 10.0))[2] == 498.0
    # west in NWU is decreasing longitude
    assert fr.nwu_to_geodetic((0.0, 100.0, 0.0))[1] < home.lon_deg


def test_geodetic_round_trip() -> None:
    rng = random.Random(8)
    home = fr.Home(-33.9, 151.2, 20.0)
    for _ in range(200):
        ned = (rng.uniform(-3000, 3000), rng.uniform(-3000, 3000), rng.uniform(-500, 50))
        back = fr.geodetic_to_ned(*fr.ned_to_geodetic(ned, home), home)
        assert back == pytest.approx(ned, abs=1e-6)
