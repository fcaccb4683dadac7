"""Position loop: feedforward linearization (eqs. 8-9), extended PID, yaw compensator (12-13).

Paper E-frame (z up). Per axis i the PID output is

    w_i = ξ̇°_{i,2} + kp e_{i,1} + kd e_{i,2} + ki e_{i,0}      (v_i = ξ̇° + Λ_i(e), §IV-A)

with e_{i,1} = ξ°_{i,1} - ξ_{i,1} (position), e_{i,2} the velocity error and e_{i,0} = ∫e_{i,1}.
The yaw compensator rotates it into the yaw frame, v = Rz(-ψ) w (eq. 13; the paper's w is
the v* of eq. 12), and eq. 9 gives U1, φ°, θ°.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from qfsitl.control.gains import AxisGains
from qfsitl.math.jit import kernel

Vec3 = tuple[float, float, float]


class PositionOutput(NamedTuple):
    """Thrust and the attitude reference, plus the virtual inputs for logging."""

    u1_n: float
    phi_ref_rad: float
    theta_ref_rad: float
    v_m_s2: Vec3  # after the yaw compensator (eq. 13)
    w_m_s2: Vec3  # PID output v* in the E-frame (eq. 12)


MIN_LIFT_FRACTION = 0.1  # rotors only push: the vertical demand v3 + g is kept >= 0.1 g


def flatness_inverse(v: Vec3, mass_kg: float, g_m_s2: float) -> tuple[float, float, float]:
    """Eq. 9: (U1, φ°, θ°) that realise the virtual input v in the yaw frame.

    A quadrotor cannot accelerate down faster than g: v3 + g is floored at
    ``MIN_LIFT_FRACTION`` g (the vehicle falls as fast as it can and stays upright instead of
    flipping over to push downwards).
    """
    v1, v2, v3 = v
    lift = v3 + g_m_s2
    if lift < MIN_LIFT_FRACTION * g_m_s2:
        lift = MIN_LIFT_FRACTION * g_m_s2
    n = math.sqrt(v1 * v1 + v2 * v2 + lift * lift)
    s = -v2 / n
    phi = math.asin(1.0 if s > 1.0 else -1.0 if s < -1.0 else s)
    theta = math.atan(v1 / lift)  # eq. 9
    return mass_kg * n, phi, theta


def yaw_compensate(w: Vec3, psi_rad: float) -> Vec3:
    """Eq. 13: v = Rz(-ψ) w."""
    c, s = math.cos(psi_rad), math.sin(psi_rad)
    return (w[0] * c + w[1] * s, -w[0] * s + w[1] * c, w[2])


_flatness_inverse = kernel(flatness_inverse)
_yaw_compensate = kernel(yaw_compensate)

# layout of a position controller's constants (``PositionController.law``)
L_KP, L_KD, L_KI, L_MASS, L_G, L_YAW, L_LIMIT = 0, 3, 6, 9, 10, 11, 12
LAW_SIZE = 13


@kernel
def _pid_axis(law, integ, i, dt_s, ref, ref_rate, ref_acc, x, x_rate):  # noqa: ANN001
    """w_i of §IV-A for axis ``i``, stepping its integrator (held within ±limit)."""
    kp, kd, ki, lim = law[L_KP + i], law[L_KD + i], law[L_KI + i], law[L_LIMIT]
    e1 = ref - x
    e2 = ref_rate - x_rate
    if ki != 0.0:
        s = integ[i] + e1 * dt_s  # e_{i,0} = ∫ e_{i,1} dτ
        integ[i] = lim if s > lim else -lim if s < -lim else s
    return ref_acc + kp * e1 + kd * e2 + ki * integ[i]


@kernel
def position_law(law, integ, dt_s, pos_ref_m, vel_ref_m_s, acc_ref_m_s2, pos_m, vel_m_s,  # noqa: ANN001, ANN201
                 psi_rad, extra_m_s2, with_extra):  # noqa: ANN001
    """One period of the position loop (eqs. 12-13, 9) on the constants ``law`` and the
    integrators ``integ`` (stepped in place): (U1, φ°, θ°, v1, v2, v3, w1, w2, w3)."""
    w0 = _pid_axis(law, integ, 0, dt_s, pos_ref_m[0], vel_ref_m_s[0], acc_ref_m_s2[0],
                   pos_m[0], vel_m_s[0])
    w1 = _pid_axis(law, integ, 1, dt_s, pos_ref_m[1], vel_ref_m_s[1], acc_ref_m_s2[1],
                   pos_m[1], vel_m_s[1])
    w2 = _pid_axis(law, integ, 2, dt_s, pos_ref_m[2], vel_ref_m_s[2], acc_ref_m_s2[2],
                   pos_m[2], vel_m_s[2])
    if with_extra:
        w0, w1, w2 = w0 + extra_m_s2[0], w1 + extra_m_s2[1], w2 + extra_m_s2[2]
    wv = (w0, w1, w2)
    v = _yaw_compensate(wv, psi_rad) if law[L_YAW] != 0.0 else wv  # eq. 13
    u1, phi, theta = _flatness_inverse(v, law[L_MASS], law[L_G])  # eq. 9
    return (u1, phi, theta, v[0], v[1], v[2], w0, w1, w2)


_NO_EXTRA = (0.0, 0.0, 0.0)


class PositionController:
    """Feedforward linearization + extended PID per axis; integral switchable per axis."""

    def __init__(
        self,
        gains: tuple[AxisGains, AxisGains, AxisGains],
        mass_kg: float,
        gravity_m_s2: float,
        *,
        yaw_compensation: bool = True,
        integral_limit_m_s: float = 10.0,
    ) -> None:
        self.gains = gains
        self.mass_kg = mass_kg
        self.g = gravity_m_s2
        self.yaw_compensation = yaw_compensation
        self.integral_limit = integral_limit_m_s
        self._kp = tuple(gn.kp for gn in gains)
        self._kd = tuple(gn.kd for gn in gains)
        self._ki = tuple(gn.ki for gn in gains)
        self._int = np.zeros(3)
        #: the constants ``position_law`` reads (layout ``L_*``)
        self.law = np.array([*self._kp, *self._kd, *self._ki, mass_kg, gravity_m_s2,
                             1.0 if yaw_compensation else 0.0, integral_limit_m_s])

    @property
    def integrators(self) -> np.ndarray:
        """e_{i,0} per axis, stepped in place by ``position_law``."""
        return self._int

    def reset(self) -> None:
        """Clear the integrators (e_{i,0})."""
        self._int[:] = 0.0

    def update(
        self,
        dt_s: float,
        pos_ref_m: Vec3,
        vel_ref_m_s: Vec3,
        acc_ref_m_s2: Vec3,
        pos_m: Vec3,
        vel_m_s: Vec3,
        psi_rad: float,
        extra_m_s2: Vec3 | None = None,
    ) -> PositionOutput:
        """One control period; ``psi_rad`` is the measured yaw (the one that rotates thrust).
        ``extra_m_s2`` is added to the PID output (the step compensation of
        ``qfsitl.control.feedforward.StepCompensation``)."""
        r = position_law(self.law, self._int, dt_s, pos_ref_m, vel_ref_m_s, acc_ref_m_s2,
                         pos_m, vel_m_s, psi_rad,
                         _NO_EXTRA if extra_m_s2 is None else extra_m_s2,
                         extra_m_s2 is not None)
        return PositionOutput(r[0], r[1], r[2], (r[3], r[4], r[5]), (r[6], r[7], r[8]))

    def output_rate(self, vel_ref_m_s: Vec3, acc_ref_m_s2: Vec3, jerk_ref_m_s3: Vec3,
                    pos_m: Vec3, vel_m_s: Vec3, pos_ref_m: Vec3, acc_m_s2: Vec3) -> Vec3:
        """ẇ of the last ``update``: ẇ_i = ξ⃛°_i + kp e_{i,2} + kd (ξ̈°_i - ẍ_i) + ki e_{i,1}
        (the PID of §IV-A differentiated; ``acc_m_s2`` the vehicle's acceleration ẍ). An
        integrator held at its limit does not move."""
        kp, kd, ki, integ, lim = self._kp, self._kd, self._ki, self._int, self.integral_limit
        out = [0.0, 0.0, 0.0]
        for i in range(3):
            e1 = pos_ref_m[i] - pos_m[i]
            e2 = vel_ref_m_s[i] - vel_m_s[i]
            held = abs(integ[i]) >= lim and integ[i] * e1 > 0.0
            out[i] = (jerk_ref_m_s3[i] + kp[i] * e2 + kd[i] * (acc_ref_m_s2[i] - acc_m_s2[i])
                      + (0.0 if held else ki[i] * e1))
        return (out[0], out[1], out[2])

    def output_acceleration(self, vel_ref_m_s: Vec3, acc_ref_m_s2: Vec3, jerk_ref_m_s3: Vec3,
                            snap_ref_m_s4: Vec3, vel_m_s: Vec3, acc_m_s2: Vec3,
                            jerk_m_s3: Vec3) -> Vec3:
        """ẅ_i = ξ⁗°_i + kp (ξ̈°_i - ẍ_i) + kd (ξ⃛°_i - x⃛_i) + ki e_{i,2} (``jerk_m_s3`` the
        vehicle's jerk x⃛)."""
        kp, kd, ki = self._kp, self._kd, self._ki
        out = [0.0, 0.0, 0.0]
        for i in range(3):
            e2 = vel_ref_m_s[i] - vel_m_s[i]
            out[i] = (snap_ref_m_s4[i] + kp[i] * (acc_ref_m_s2[i] - acc_m_s2[i])
                      + kd[i] * (jerk_ref_m_s3[i] - jerk_m_s3[i]) + ki[i] * e2)
        return (out[0], out[1], out[2])
