"""Attitude loop: the MRP PD law of Theorem 1, u = -Kp σ - Kd σ̇ (eqs. 14-15).

σ is the MRP of the attitude error q_e = q_ref* ⊗ q (body relative to the reference), kept in
|σ| ≤ 1 by shadow-set switching so the vehicle always turns the short way; σ̇ = G(σ) ω_e
(eq. 14) with ω_e the body-rate error. Output u = (U2, U3, U4), N m, body FLU.
"""

from __future__ import annotations

from qfsitl.math import jit
from qfsitl.math.jit import kernel
from qfsitl.math.rotations import (
    Quat,
    Vec3,
    mrp_rate,
    quat_conj,
    quat_mul,
    quat_rotate,
    quat_to_mrp,
)


def _cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@kernel
def mrp_pd(kp, kd, q_wxyz, omega_body_rad_s, q_ref_wxyz, omega_ref_body_rad_s):  # noqa: ANN001, ANN201
    """Theorem 1's PD: torques (U2, U3, U4) that drive ``q`` to ``q_ref``."""
    sigma = jit.quat_to_mrp(jit.quat_mul(jit.quat_conj(q_ref_wxyz), q_wxyz))  # shadow set
    we = (
        omega_body_rad_s[0] - omega_ref_body_rad_s[0],
        omega_body_rad_s[1] - omega_ref_body_rad_s[1],
        omega_body_rad_s[2] - omega_ref_body_rad_s[2],
    )
    sd = jit.mrp_rate(sigma, we)  # eq. 14
    return (
        -kp[0] * sigma[0] - kd[0] * sd[0],
        -kp[1] * sigma[1] - kd[1] * sd[1],
        -kp[2] * sigma[2] - kd[2] * sd[2],
    )


_NO_RATE = (0.0, 0.0, 0.0)


class MrpAttitudeController:
    """Pure PD on MRPs; gains per body axis (see ``qfsitl.control.gains.attitude_gains``)."""

    def __init__(self, kp: Vec3, kd: Vec3) -> None:
        self.kp = kp
        self.kd = kd

    def update(self, q_wxyz: Quat, omega_body_rad_s: Vec3, q_ref_wxyz: Quat,
               omega_ref_body_rad_s: Vec3 = _NO_RATE) -> Vec3:
        """Torques (U2, U3, U4) that drive ``q`` to ``q_ref``."""
        return mrp_pd(self.kp, self.kd, q_wxyz, omega_body_rad_s, q_ref_wxyz,
                      omega_ref_body_rad_s)

    def update_feedforward(self, q_wxyz: Quat, omega_body_rad_s: Vec3, q_ref_wxyz: Quat,
                           omega_ref_rad_s: Vec3, omega_dot_ref_rad_s2: Vec3,
                           inertia_kg_m2: Vec3) -> Vec3:
        """Theorem 1's PD with the reference's motion fed forward (eqs. 14-15):

            u = -Kp σ - Kd G(σ) (ω - ω°_b) + Ĵ (ω̇°_b - ω × ω°_b) + ω × Ĵ ω,

        ω°_b = R_eᵀ ω° the reference's body rates (given in the reference's body frame) seen
        from the body, R_e the rotation of q_e = q_ref* ⊗ q; the last term cancels the
        S(ω) J ω of eq. 15 with the estimated inertia Ĵ. With ω° = ω̇° = 0 this is ``update``
        plus the gyroscopic compensation.
        """
        qe = quat_mul(quat_conj(q_ref_wxyz), q_wxyz)
        sigma = quat_to_mrp(qe)  # shadow set inside
        w = omega_body_rad_s
        wr = quat_rotate(quat_conj(qe), omega_ref_rad_s)  # ω°_b = R_eᵀ ω°
        wrd = quat_rotate(quat_conj(qe), omega_dot_ref_rad_s2)
        we = (w[0] - wr[0], w[1] - wr[1], w[2] - wr[2])
        sd = mrp_rate(sigma, we)  # eq. 14
        tr = _cross(w, wr)
        jx, jy, jz = inertia_kg_m2
        gyro = _cross(w, (jx * w[0], jy * w[1], jz * w[2]))  # ω × Ĵω (eq. 15)
        kp, kd = self.kp, self.kd
        return (
            -kp[0] * sigma[0] - kd[0] * sd[0] + jx * (wrd[0] - tr[0]) + gyro[0],
            -kp[1] * sigma[1] - kd[1] * sd[1] + jy * (wrd[1] - tr[1]) + gyro[1],
            -kp[2] * sigma[2] - kd[2] * sd[2] + jz * (wrd[2] - tr[2]) + gyro[2],
        )
