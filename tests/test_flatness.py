"""The flatness inverse (eq. 9) and the yaw compensator (eqs. 12-13) against eq. 1."""

from __future__ import annotations

import math

import numpy as np

from qfsitl.control.position import flatness_inverse, yaw_compensate
from qfsitl.math.rotations import euler_to_quat, quat_rotate

G = 9.81
M = 0.5


def eq1_accel(u1, phi, theta, psi):
    """Eq. 1 written out: the translational acceleration of the paper's model."""
    return np.array([
        u1 * (math.cos(psi) * math.cos(phi) * math.sin(theta) + math.sin(psi) * math.sin(phi)) / M,
        u1 * (math.sin(psi) * math.cos(phi) * math.sin(theta) - math.sin(phi) * math.cos(psi)) / M,
        u1 * (math.cos(theta) * math.cos(phi)) / M - G,
    ])


def test_random_v_and_yaw_round_trip_through_eq1():
    rng = np.random.default_rng(1)
    for _ in range(2000):
        w = rng.uniform(-8.0, 8.0, size=3)  # commanded acceleration v* (E-frame), m/s²
        w[2] = max(w[2], -0.8 * G)  # feasible: rotors only push
        psi = rng.uniform(-math.pi, math.pi)
        v = yaw_compensate(tuple(w), psi)  # eq. 13
        u1, phi, theta = flatness_inverse(v, M, G)  # eq. 9
        assert np.allclose(eq1_accel(u1, phi, theta, psi), w, atol=1e-9, rtol=0)


def test_without_compensation_the_acceleration_is_rotated_by_yaw():
    # eq. 11: with v = w (no compensator) the horizontal acceleration is Rz(ψ) w
    w, psi = np.array([1.0, 0.0, 0.0]), math.radians(60)
    u1, phi, theta = flatness_inverse(tuple(w), M, G)
    a = eq1_accel(u1, phi, theta, psi)
    assert np.allclose(a[:2], [math.cos(psi), math.sin(psi)], atol=1e-9)


def test_hover_is_level_with_weight_thrust():
    u1, phi, theta = flatness_inverse((0.0, 0.0, 0.0), M, G)
    assert math.isclose(u1, M * G) and phi == 0.0 and theta == 0.0


def test_downward_demand_beyond_free_fall_stays_upright():
    u1, phi, theta = flatness_inverse((0.5, 0.0, -3 * G), M, G)
    assert u1 > 0 and abs(theta) < math.pi / 2
    tilt_axis = quat_rotate(euler_to_quat(phi, theta, 0.0), (0.0, 0.0, 1.0))
    assert tilt_axis[2] > 0  # still pointing up
