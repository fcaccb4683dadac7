"""Attitude representations: Euler ZYX (roll-pitch-yaw), unit quaternions and MRPs.

Plain-float functions (tuples, ``math``): they sit on the control loop's hot path, where
small numpy arrays cost more than the arithmetic. Conventions:

- quaternions are ``(w, x, y, z)``, body -> world (``v_world = q ⊗ v_body ⊗ q*``);
- Euler angles are the paper's roll-pitch-yaw, R = Rz(ψ) Ry(θ) Rx(φ) (the matrix of eq. 1);
- MRPs are σ = e tan(α/4) (§IV-C), kept in the set |σ| ≤ 1 by shadow-set switching.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]


def as_vec3(values: Iterable[float]) -> Vec3:
    """The three values of ``values`` as a ``Vec3`` (ValueError unless there are three)."""
    x, y, z = values
    return (x, y, z)


def as_quat(values: Iterable[float]) -> Quat:
    """The four values of ``values`` (w, x, y, z) as a ``Quat`` (ValueError unless four)."""
    w, x, y, z = values
    return (w, x, y, z)


def euler_to_quat(phi_rad: float, theta_rad: float, psi_rad: float) -> Quat:
    """Quaternion of R = Rz(ψ) Ry(θ) Rx(φ)."""
    cr, sr = math.cos(0.5 * phi_rad), math.sin(0.5 * phi_rad)
    cp, sp = math.cos(0.5 * theta_rad), math.sin(0.5 * theta_rad)
    cy, sy = math.cos(0.5 * psi_rad), math.sin(0.5 * psi_rad)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def quat_to_euler(q: Quat) -> Vec3:
    """Roll, pitch, yaw (rad) of a unit quaternion; pitch is clamped to [-π/2, π/2]."""
    w, x, y, z = q
    phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    theta = math.asin(1.0 if s > 1.0 else -1.0 if s < -1.0 else s)
    psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return phi, theta, psi


def quat_mul(a: Quat, b: Quat) -> Quat:
    """Hamilton product a ⊗ b."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_conj(q: Quat) -> Quat:
    """Conjugate (the inverse of a unit quaternion)."""
    return (q[0], -q[1], -q[2], -q[3])


def quat_normalize(q: Quat) -> Quat:
    """Unit quaternion along ``q``."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def quat_rotate(q: Quat, v: Vec3) -> Vec3:
    """Rotate body vector ``v`` into the world frame."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 (q_vec × v); v' = v + w t + q_vec × t
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def quat_to_mrp(q: Quat) -> Vec3:
    """MRP σ = e tan(α/4) of ``q``, taken in the set |σ| ≤ 1 (q and -q are the same attitude)."""
    w, x, y, z = q
    if w < 0.0:  # shadow set: -q gives σ_s = -σ/|σ|², the short way round
        w, x, y, z = -w, -x, -y, -z
    k = 1.0 / (1.0 + w)
    return (x * k, y * k, z * k)


def mrp_to_quat(sigma: Vec3) -> Quat:
    """Unit quaternion of an MRP (either set)."""
    sx, sy, sz = sigma
    s2 = sx * sx + sy * sy + sz * sz
    k = 1.0 / (1.0 + s2)
    return ((1.0 - s2) * k, 2.0 * sx * k, 2.0 * sy * k, 2.0 * sz * k)


def mrp_shadow(sigma: Vec3) -> Vec3:
    """The shadow MRP σ_s = -σ/|σ|²: same attitude, the other way round."""
    sx, sy, sz = sigma
    s2 = sx * sx + sy * sy + sz * sz
    return (-sx / s2, -sy / s2, -sz / s2)


def mrp_rate(sigma: Vec3, omega_rad_s: Vec3) -> Vec3:
    """σ̇ = G(σ) ω, with G(σ) = ½((1 - σᵀσ)/2 I - S(σ) + σσᵀ), S(σ) = -[σ×] (eq. 14)."""
    sx, sy, sz = sigma
    wx, wy, wz = omega_rad_s
    s2 = sx * sx + sy * sy + sz * sz
    dot = sx * wx + sy * wy + sz * wz
    a = 0.25 * (1.0 - s2)
    return (
        a * wx + 0.5 * (sy * wz - sz * wy) + 0.5 * sx * dot,
        a * wy + 0.5 * (sz * wx - sx * wz) + 0.5 * sy * dot,
        a * wz + 0.5 * (sx * wy - sy * wx) + 0.5 * sz * dot,
    )


def specific_force_body(q: Quat, accel_world_m_s2: Vec3, gravity_m_s2: float) -> Vec3:
    """What an accelerometer reads: R(q)ᵀ (a + g e_z), world z up (the paper's E-frame), in
    body axes. ``q`` rotates body -> world; at rest it is (0, 0, g) in body FLU."""
    ax, ay, az = accel_world_m_s2
    return quat_rotate(quat_conj(q), (ax, ay, az + gravity_m_s2))


def wrap_pi(angle_rad: float) -> float:
    """Angle wrapped to [-π, π)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi
