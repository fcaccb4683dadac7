"""Attitude loop: the MRP PD law of Theorem 1, u = -Kp σ - Kd σ̇ (eqs. 14-15).

σ is the MRP of the attitude error q_e = q_ref* ⊗ q (body relative to the reference), kept in
|σ| ≤ 1 by shadow-set switching so the vehicle always turns the short way; σ̇ = G(σ) ω_e
(eq. 14) with ω_e the body-rate error. Output u = (U2, U3, U4), N m, body FLU.
"""

from __future__ import annotations

from qfsitl.math.rotations import Quat, Vec3, mrp_rate, quat_conj, quat_mul, quat_to_mrp


class MrpAttitudeController:
    """Pure PD on MRPs; gains per body axis (see ``qfsitl.control.gains.attitude_gains``)."""

    def __init__(self, kp: Vec3, kd: Vec3) -> None:
        self.kp = kp
        self.kd = kd

    def update(self, q_wxyz: Quat, omega_body_rad_s: Vec3, q_ref_wxyz: Quat,
               omega_ref_body_rad_s: Vec3 = (0.0, 0.0, 0.0)) -> Vec3:
        """Torques (U2, U3, U4) that drive ``q`` to ``q_ref``."""
        sigma = quat_to_mrp(quat_mul(quat_conj(q_ref_wxyz), q_wxyz))  # shadow set inside
        we = (
            omega_body_rad_s[0] - omega_ref_body_rad_s[0],
            omega_body_rad_s[1] - omega_ref_body_rad_s[1],
            omega_body_rad_s[2] - omega_ref_body_rad_s[2],
        )
        sd = mrp_rate(sigma, we)  # eq. 14
        kp, kd = self.kp, self.kd
        return (
            -kp[0] * sigma[0] - kd[0] * sd[0],
            -kp[1] * sigma[1] - kd[1] * sd[1],
            -kp[2] * sigma[2] - kd[2] * sd[2],
        )
