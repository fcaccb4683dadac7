"""The ideal response: the designed linear closed loop driven by the reference.

Per axis (eq. 11 with the feedback of §IV-A): ẍ = r̈ + kd(ṙ - ẋ) + kp(r - x) + ki η, η̇ = r - x.
Discretized exactly (zero-order hold on r, ṙ, r̈ over one control period, matrix exponential)
so it advances in lockstep with the sampled controller.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from qfsitl.control.gains import AxisGains

Vec3 = tuple[float, float, float]


def _discretize(g: AxisGains, dt_s: float) -> tuple[list[list[float]], list[list[float]]]:
    # state s = [x, ẋ, η], input u = [r, ṙ, r̈]
    a = np.array([[0.0, 1.0, 0.0], [-g.kp, -g.kd, g.ki], [-1.0, 0.0, 0.0]])
    b = np.array([[0.0, 0.0, 0.0], [g.kp, g.kd, 1.0], [1.0, 0.0, 0.0]])
    m = np.zeros((6, 6))
    m[:3, :3], m[:3, 3:] = a * dt_s, b * dt_s
    e = expm(m)
    return e[:3, :3].tolist(), e[:3, 3:].tolist()


class IdealResponse:
    """Three decoupled designed loops (x, y, z), stepped once per control period."""

    def __init__(self, gains: tuple[AxisGains, AxisGains, AxisGains], dt_s: float,
                 pos0_m: Vec3) -> None:
        self._ab = [_discretize(g, dt_s) for g in gains]
        self._s = [[pos0_m[i], 0.0, 0.0] for i in range(3)]

    @property
    def pos_m(self) -> Vec3:
        """Ideal position now."""
        s = self._s
        return (s[0][0], s[1][0], s[2][0])

    def step(self, pos_ref_m: Vec3, vel_ref_m_s: Vec3, acc_ref_m_s2: Vec3) -> Vec3:
        """Advance one period with the reference held; returns the new ideal position."""
        for i in range(3):
            (a, b), s = self._ab[i], self._s[i]
            u0, u1, u2 = pos_ref_m[i], vel_ref_m_s[i], acc_ref_m_s2[i]
            s0, s1, s2 = s
            a0, a1, a2 = a
            b0, b1, b2 = b
            s[0] = a0[0] * s0 + a0[1] * s1 + a0[2] * s2 + b0[0] * u0 + b0[1] * u1 + b0[2] * u2
            s[1] = a1[0] * s0 + a1[1] * s1 + a1[2] * s2 + b1[0] * u0 + b1[1] * u1 + b1[2] * u2
            s[2] = a2[0] * s0 + a2[1] * s1 + a2[2] * s2 + b2[0] * u0 + b2[1] * u1 + b2[2] * u2
        return self.pos_m
