"""Attitude representations: Euler ZYX <-> quaternion <-> MRP, shadow set, MRP kinematics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qfsitl.math.rotations import (
    euler_to_quat,
    mrp_rate,
    mrp_shadow,
    mrp_to_quat,
    quat_conj,
    quat_mul,
    quat_rotate,
    quat_to_euler,
    quat_to_mrp,
)

rng = np.random.default_rng(7)
EULERS = [
    (rng.uniform(-math.pi, math.pi), rng.uniform(-1.5, 1.5), rng.uniform(-math.pi, math.pi))
    for _ in range(200)
]


def rot_zyx(phi: float, theta: float, psi: float) -> np.ndarray:
    """R = Rz(ψ) Ry(θ) Rx(φ), written out independently of the code under test."""
    cx, sx, cy, sy, cz, sz = (math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta),
                              math.cos(psi), math.sin(psi))
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def same_attitude(q1, q2, tol=1e-12) -> bool:
    return abs(abs(float(np.dot(q1, q2))) - 1.0) < tol


@pytest.mark.parametrize("e", EULERS)
def test_euler_quat_round_trip_and_matrix(e):
    q = euler_to_quat(*e)
    assert math.isclose(sum(c * c for c in q), 1.0, abs_tol=1e-12)
    assert np.allclose(quat_to_euler(q), e, atol=1e-9)
    r = rot_zyx(*e)
    for axis in np.eye(3):
        assert np.allclose(quat_rotate(q, tuple(axis)), r @ axis, atol=1e-12)


def test_third_column_is_eq1_thrust_direction():
    # eq. 1: ẍ ∝ cψ cφ sθ + sψ sφ, ÿ ∝ sψ cφ sθ - sφ cψ, z̈ ∝ cθ cφ
    for phi, theta, psi in EULERS[:50]:
        col = quat_rotate(euler_to_quat(phi, theta, psi), (0.0, 0.0, 1.0))
        expected = (
            math.cos(psi) * math.cos(phi) * math.sin(theta) + math.sin(psi) * math.sin(phi),
            math.sin(psi) * math.cos(phi) * math.sin(theta) - math.sin(phi) * math.cos(psi),
            math.cos(theta) * math.cos(phi),
        )
        assert np.allclose(col, expected, atol=1e-12)


@pytest.mark.parametrize("e", EULERS[:100])
def test_mrp_round_trip_and_shadow_set(e):
    q = euler_to_quat(*e)
    s = quat_to_mrp(q)
    assert np.linalg.norm(s) <= 1.0 + 1e-12  # the short-way set
    assert same_attitude(mrp_to_quat(s), q)
    shadow = mrp_shadow(s)
    assert np.linalg.norm(shadow) >= 1.0 - 1e-12
    assert same_attitude(mrp_to_quat(shadow), q)
    # -q is the same attitude and maps to the same (short) MRP
    assert np.allclose(quat_to_mrp(tuple(-c for c in q)), s, atol=1e-12)


def test_mrp_is_axis_times_tan_quarter_angle():
    axis = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    for angle in (0.1, 1.0, 3.0):
        q = (math.cos(angle / 2), *(axis * math.sin(angle / 2)))
        assert np.allclose(quat_to_mrp(q), axis * math.tan(angle / 4), atol=1e-12)
    # beyond 180 deg the shadow set takes over: 270 deg about +axis is 90 deg about -axis
    q = (math.cos(3 * math.pi / 4), *(axis * math.sin(3 * math.pi / 4)))
    assert np.allclose(quat_to_mrp(q), -axis * math.tan(math.pi / 8), atol=1e-12)


def test_mrp_kinematics_matches_quaternion_kinematics():
    # eq. 14: σ̇ = G(σ) ω, checked against a finite difference of q̇ = ½ q ⊗ (0, ω)
    for e in EULERS[:30]:
        q = euler_to_quat(*e)
        w = tuple(rng.normal(size=3))
        h = 1e-6
        dq = quat_mul(q, (0.0, *w))
        q2 = tuple(a + 0.5 * h * b for a, b in zip(q, dq, strict=True))
        q2 = tuple(np.array(q2) / np.linalg.norm(q2))
        s1, s2 = np.array(quat_to_mrp(q)), np.array(quat_to_mrp(q2))
        if np.linalg.norm(s1) > 0.95:  # a shadow switch inside the difference
            continue
        assert np.allclose((s2 - s1) / h, mrp_rate(tuple(s1), w), atol=1e-4)


def test_conjugate_is_inverse():
    q = euler_to_quat(0.3, -0.2, 1.0)
    assert np.allclose(quat_mul(q, quat_conj(q)), (1, 0, 0, 0), atol=1e-15)
