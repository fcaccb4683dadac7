"""Attitude feedforward: the rates and accelerations of the attitude reference (eqs. 8-9, 12-13
differentiated), for the MRP PD of eqs. 14-15.

The attitude reference (φ°, θ°, ψ°) is a function of the PID output w (the paper's v*, eq. 12),
of the yaw ψ that rotates it (eq. 13) and of the reference yaw ψ°. All three have known time
derivatives:

- w_i = ξ̈°_i + kp e_{i,1} + kd e_{i,2} + ki e_{i,0} (§IV-A), so
  ẇ_i = ξ⃛°_i + kp e_{i,2} + kd (ξ̈°_i - ẍ_i) + ki e_{i,1} and
  ẅ_i = ξ⁗°_i + kp (ξ̈°_i - ẍ_i) + kd (ξ⃛°_i - x⃛_i) + ki e_{i,2},
  with the vehicle's acceleration ẍ and jerk x⃛ from the model the controller already uses
  (eq. 1 with the estimated mass: ẍ = U1/m̂ R e3 - g e3, x⃛ = U̇1/m̂ R e3 + U1/m̂ R (ω × e3));
- eq. 13, v = Rz(-ψ) w: v̇ = Rz(-ψ) ẇ + ψ̇ P v, with P (v1, v2, v3) = (v2, -v1, 0);
- eq. 9 (U1 = m̂ n, n = |(v1, v2, v3 + g)|, φ° = asin(-v2/n), θ° = atan(v1/(v3 + g))) by the
  chain rule, and the ZYX kinematics (eq. 3 inverted) turn (φ̇°, θ̇°, ψ̇°) into body rates.

For a step reference the flat outputs' derivatives are zero (the step itself is an impulse
that no feedforward can follow); for splines and min-jerk segments they are the reference's.
The paper notes after Theorem 1 that such a feedforward does not affect stability.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from qfsitl.math.rotations import as_vec3

Vec3 = tuple[float, float, float]
ZERO3: Vec3 = (0.0, 0.0, 0.0)


class HigherDerivatives(NamedTuple):
    """The flat outputs' derivatives beyond those the position loop uses (E-frame, z up)."""

    jerk_m_s3: Vec3 = ZERO3
    snap_m_s4: Vec3 = ZERO3
    psi_rate_rad_s: float = 0.0
    psi_acc_rad_s2: float = 0.0


class AttitudeFeedforward(NamedTuple):
    """Body rates and angular accelerations of the attitude reference (FLU, rad/s, rad/s²)."""

    omega_ref_rad_s: Vec3
    omega_dot_ref_rad_s2: Vec3
    euler_rate_rad_s: Vec3  # (φ̇°, θ̇°, ψ̇°)
    euler_acc_rad_s2: Vec3  # (φ̈°, θ̈°, ψ̈°)


def yaw_compensate_derivatives(w: Vec3, w_dot: Vec3, w_ddot: Vec3, psi_rad: float,
                               psi_rate_rad_s: float, psi_acc_rad_s2: float
                               ) -> tuple[Vec3, Vec3, Vec3]:
    """Eq. 13 and its first two derivatives: v = Rz(-ψ) w, v̇, v̈."""
    c, s = math.cos(psi_rad), math.sin(psi_rad)

    def rot(a: Vec3) -> Vec3:
        return (a[0] * c + a[1] * s, -a[0] * s + a[1] * c, a[2])

    v, u1, u2 = rot(w), rot(w_dot), rot(w_ddot)
    r, ra = psi_rate_rad_s, psi_acc_rad_s2
    # d/dt Rz(-ψ) a = ψ̇ P Rz(-ψ) a, P (a1, a2, a3) = (a2, -a1, 0), P² = -diag(1, 1, 0)
    vd = (u1[0] + r * v[1], u1[1] - r * v[0], u1[2])
    vdd = (u2[0] + 2.0 * r * u1[1] + ra * v[1] - r * r * v[0],
           u2[1] - 2.0 * r * u1[0] - ra * v[0] - r * r * v[1],
           u2[2])
    return v, vd, vdd


def euler_derivatives(v: Vec3, v_dot: Vec3, v_ddot: Vec3, g_m_s2: float,
                      min_lift_m_s2: float) -> tuple[float, float, float, float, float]:
    """Eq. 9 differentiated twice: (ṅ/n, φ̇°, θ̇°, φ̈°, θ̈°) along v(t).

    ``min_lift_m_s2`` is the floor of v3 + g of ``flatness_inverse``: on the floor the vertical
    demand is constant and its derivatives are zero.
    """
    v1, v2, v3 = v
    d1, d2, d3 = v_dot
    a1, a2, a3 = v_ddot
    lift = v3 + g_m_s2
    if lift < min_lift_m_s2:
        lift, d3, a3 = min_lift_m_s2, 0.0, 0.0
    n2 = v1 * v1 + v2 * v2 + lift * lift
    n = math.sqrt(n2)
    n_dot = (v1 * d1 + v2 * d2 + lift * d3) / n
    n_ddot = (d1 * d1 + d2 * d2 + d3 * d3 + v1 * a1 + v2 * a2 + lift * a3 - n_dot * n_dot) / n
    # θ° = atan(v1 / L)  (eq. 9)
    den = v1 * v1 + lift * lift
    num = lift * d1 - v1 * d3
    theta_dot = num / den
    num_dot = lift * a1 - v1 * a3
    den_dot = 2.0 * (v1 * d1 + lift * d3)
    theta_ddot = (num_dot * den - num * den_dot) / (den * den)
    # φ° = asin(s), s = -v2 / n  (eq. 9)
    s = -v2 / n
    s_dot = -(d2 * n - v2 * n_dot) / n2
    s_ddot = -(a2 * n - v2 * n_ddot) / n2 + 2.0 * n_dot * (d2 * n - v2 * n_dot) / (n2 * n)
    cphi = math.sqrt(max(1.0 - s * s, 1e-12))
    phi_dot = s_dot / cphi
    phi_ddot = (s_ddot + s * phi_dot * phi_dot) / cphi
    return n_dot / n, phi_dot, theta_dot, phi_ddot, theta_ddot


def body_rates_zyx(euler_rad: Vec3, euler_rate_rad_s: Vec3, euler_acc_rad_s2: Vec3
                   ) -> tuple[Vec3, Vec3]:
    """Body rates ω (eq. 3 inverted, R = Rz(ψ) Ry(θ) Rx(φ)) and their derivative ω̇."""
    phi, theta, _ = euler_rad
    pd, td, yd = euler_rate_rad_s
    pdd, tdd, ydd = euler_acc_rad_s2
    sp, cp = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    omega = (pd - st * yd, cp * td + sp * ct * yd, -sp * td + cp * ct * yd)
    omega_dot = (
        pdd - ct * td * yd - st * ydd,
        -sp * pd * td + cp * tdd + cp * pd * ct * yd - sp * st * td * yd + sp * ct * ydd,
        -cp * pd * td - sp * tdd - sp * pd * ct * yd - cp * st * td * yd + cp * ct * ydd,
    )
    return omega, omega_dot


def attitude_feedforward(v: Vec3, v_dot: Vec3, v_ddot: Vec3, euler_ref_rad: Vec3,
                         psi_ref_rate_rad_s: float, psi_ref_acc_rad_s2: float, g_m_s2: float,
                         min_lift_m_s2: float) -> AttitudeFeedforward:
    """ω° and ω̇° of the attitude reference (φ°, θ°, ψ°) of eq. 9 along v(t)."""
    _, phi_dot, theta_dot, phi_ddot, theta_ddot = euler_derivatives(
        v, v_dot, v_ddot, g_m_s2, min_lift_m_s2)
    rates = (phi_dot, theta_dot, psi_ref_rate_rad_s)
    accs = (phi_ddot, theta_ddot, psi_ref_acc_rad_s2)
    omega, omega_dot = body_rates_zyx(euler_ref_rad, rates, accs)
    return AttitudeFeedforward(omega, omega_dot, rates, accs)


def thrust_direction(euler_rad: Vec3) -> Vec3:
    """R e3 of R = Rz(ψ) Ry(θ) Rx(φ) (E-frame): the direction U1 pushes along (eq. 1)."""
    phi, theta, psi = euler_rad
    sp, cp = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    sy, cy = math.sin(psi), math.cos(psi)
    return (cy * cp * st + sy * sp, sy * cp * st - sp * cy, ct * cp)


def body_to_world(euler_rad: Vec3, a: Vec3) -> Vec3:
    """R a for R = Rz(ψ) Ry(θ) Rx(φ)."""
    phi, theta, psi = euler_rad
    sp, cp = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    sy, cy = math.sin(psi), math.cos(psi)
    x, y, z = a
    # Rx
    y, z = cp * y - sp * z, sp * y + cp * z
    # Ry
    x, z = ct * x + st * z, -st * x + ct * z
    # Rz
    x, y = cy * x - sy * y, sy * x + cy * y
    return (x, y, z)


def yaw_rate_from_body(euler_rad: Vec3, omega_body_rad_s: Vec3) -> float:
    """ψ̇ from body rates (eq. 3)."""
    phi, theta, _ = euler_rad
    ct = math.cos(theta)
    if abs(ct) < 1e-6:
        return 0.0
    return (math.sin(phi) * omega_body_rad_s[1] + math.cos(phi) * omega_body_rad_s[2]) / ct


class FiniteDifference:
    """Causal backward differences of the reference's acceleration: jerk and snap, when the
    trajectory generator does not hand them over (exact zero for steps, O(T) for smooth
    references). The yaw reference is not differenced (a yaw step would give an impulse)."""

    def __init__(self, dt_s: float) -> None:
        self.dt_s = dt_s
        self._acc: Vec3 | None = None
        self._jerk: Vec3 = ZERO3

    def reset(self) -> None:
        """Forget the history."""
        self._acc, self._jerk = None, ZERO3

    def update(self, acc_ref_m_s2: Vec3) -> HigherDerivatives:
        """Jerk and snap from this and the previous samples."""
        prev = self._acc
        self._acc = acc_ref_m_s2
        if prev is None:
            return HigherDerivatives()
        k = 1.0 / self.dt_s
        jerk = as_vec3((a - b) * k for a, b in zip(acc_ref_m_s2, prev, strict=True))
        snap = as_vec3((a - b) * k for a, b in zip(jerk, self._jerk, strict=True))
        self._jerk = jerk
        return HigherDerivatives(jerk, snap)


class StepCompensation:
    """The one part of the attitude reference no feedforward can follow: its jumps.

    A step of the position reference makes the PID output w jump by Δw = kp Δξ° (more
    generally: the change of w's reference part that the reference's derivatives do not
    explain). Eq. 9 turns it into a jump of (φ°, θ°); the attitude loop follows a jump with
    its designed step response, so the vehicle's acceleration lags w by an area
    Δw · T_lag, T_lag = 2ζ/ωn of the attitude loop (for ζ = 1 with the motor lag τ_m added:
    T_lag = 2/ωn + τ_m). Without feedforward the same lag on the smooth part of w pays it
    back; with feedforward nothing does, and the lag would remain as a position error.

    This block pays it back on purpose: after each jump it adds to w the smooth pulse

        c(t) = Δw · ωc T_lag · f(ωc (t - t_j)),  f(x) = x² e⁻ˣ / 2,  ∫ f = 1,    (step comp.)

    of area Δw T_lag, zero value and slope at the jump (so it is followed exactly with the
    feedforward), and its derivatives ċ, c̈ join ẇ and ẅ.
    """

    def __init__(self, lag_s: float, bandwidth_rad_s: float, dt_s: float,
                 threshold_m_s2: float = 1e-6) -> None:
        self.lag_s = lag_s
        self.omega_c = bandwidth_rad_s
        self.dt_s = dt_s
        self.threshold = threshold_m_s2
        self._jumps: list[tuple[float, Vec3]] = []  # (age s, Δw)
        self._prev: Vec3 | None = None

    def reset(self) -> None:
        """Forget the jumps."""
        self._jumps, self._prev = [], None

    def update(self, w_ref_m_s2: Vec3, w_ref_rate_m_s3: Vec3) -> tuple[Vec3, Vec3, Vec3]:
        """(c, ċ, c̈) for this period; ``w_ref_m_s2`` the reference part of w
        (ξ̈° + kp ξ° + kd ξ̇°), ``w_ref_rate_m_s3`` its rate from the reference's derivatives."""
        prev, self._prev = self._prev, w_ref_m_s2
        jumps = [(age + self.dt_s, dw) for age, dw in self._jumps if self.omega_c * age < 40.0]
        if prev is not None:
            dt = self.dt_s
            dw = tuple(a - b - r * dt for a, b, r in zip(w_ref_m_s2, prev, w_ref_rate_m_s3,
                                                          strict=True))
            dw = (dw[0], dw[1], 0.0)  # U1 follows w3 without the attitude loop
            if max(abs(x) for x in dw) > self.threshold:
                jumps.append((0.0, dw))
        self._jumps = jumps
        c = [0.0, 0.0, 0.0]
        cd = [0.0, 0.0, 0.0]
        cdd = [0.0, 0.0, 0.0]
        wc = self.omega_c
        gain = wc * self.lag_s
        for age, dw in jumps:
            x = wc * age
            e = math.exp(-x) * 0.5 * gain
            f = x * x * e
            fd = (2.0 * x - x * x) * e * wc
            fdd = (2.0 - 4.0 * x + x * x) * e * wc * wc
            for i in range(3):
                c[i] += dw[i] * f
                cd[i] += dw[i] * fd
                cdd[i] += dw[i] * fdd
        return (c[0], c[1], c[2]), (cd[0], cd[1], cd[2]), (cdd[0], cdd[1], cdd[2])
