"""The paper's Fig. 1 controller as one composed block.

reference row + measurement -> position loop (eqs. 8-9, 12-13) -> attitude reference
(φ°, θ°, ψ°) -> MRP attitude PD (Theorem 1) -> mixer -> rotor speed commands.
``attitude_target`` stops after the position loop (the ``SET_ATTITUDE_TARGET`` path, where a
flight stack closes attitude); ``update`` runs the full loop.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from qfsitl.control.attitude import MrpAttitudeController, mrp_pd
from qfsitl.control.estimates import Estimates
from qfsitl.control.feedforward import (
    AttitudeFeedforward,
    FiniteDifference,
    HigherDerivatives,
    StepCompensation,
    attitude_feedforward,
    body_to_world,
    euler_derivatives,
    thrust_direction,
    yaw_compensate_derivatives,
    yaw_rate_from_body,
)
from qfsitl.control.gains import AxisGains, PoleSpec, attitude_gains, position_gains
from qfsitl.control.mixer import Mixer, mix
from qfsitl.control.position import (
    MIN_LIFT_FRACTION,
    PositionController,
    PositionOutput,
    position_law,
)
from qfsitl.math import jit
from qfsitl.math.jit import kernel
from qfsitl.math.rotations import Quat, Vec3, as_vec3, euler_to_quat

# ωc of the step compensation's pulse as a fraction of the attitude loop's ωn (measured on
# Fig. 2: 0.35 → max 2.7 %, 0.5 → 2.1 %, 0.7 → 1.7 %, 1.0 → 2.1 %, 2.0 → 7.3 % of the step).
STEP_COMPENSATION_BANDWIDTH = 0.7


@dataclass(frozen=True)
class ControllerConfig:
    """Design choices of the controller. The defaults (§V: attitude 4.24 Hz / ζ 1, position
    0.27 Hz / ζ 0.86, 250 Hz) are the mission schema's (``qfsitl.mission.schema.Controller``),
    turned into this by ``qfsitl.compose.blocks.controller_config``."""

    rate_hz: float
    attitude: PoleSpec
    position: PoleSpec
    integral: tuple[bool, bool, bool]
    integral_pole_ratio: float
    yaw_compensation: bool
    attitude_feedforward: bool

    def position_axis_gains(self) -> tuple[AxisGains, AxisGains, AxisGains]:
        """Pole-placement gains per axis (x, y, z)."""
        ix, iy, iz = self.integral
        r = self.integral_pole_ratio
        return (position_gains(self.position, ix, r), position_gains(self.position, iy, r),
                position_gains(self.position, iz, r))


class AttitudeTarget(NamedTuple):
    """Output of the position loop: thrust and attitude reference."""

    position: PositionOutput
    q_ref_wxyz: Quat
    euler_ref_rad: Vec3


class ControlOutput(NamedTuple):
    """Everything one control period decides."""

    omega_cmd_rad_s: tuple[float, float, float, float]
    u: tuple[float, float, float, float]  # achieved U1..U4 (N, N m, N m, N m)
    target: AttitudeTarget


_ZERO = (0.0, 0.0, 0.0)

# layout of ``flatness_period``'s result: Ω commands, achieved U, then ``target_period``'s
R_OMEGA_CMD, R_U, R_POSITION = 0, 4, 8
# layout of ``target_period``'s result (``attitude_target`` reads it): U1 [N], the roll and
# pitch references [rad], v [m/s²] (eq. 13), w [m/s²] (eq. 12), the attitude reference q
T_U1, T_ATTITUDE_REF, T_V, T_W, T_Q = 0, 1, 3, 6, 9
#: where ``flatness_period``'s result holds what ``control_output`` makes of it: the four Ω
#: commands [rad/s], U1..U4, the roll and pitch references [rad], v [m/s²]
R_OMEGA_CMD4, R_U4 = slice(R_OMEGA_CMD, R_OMEGA_CMD + 4), slice(R_U, R_U + 4)
R_ATTITUDE_REF = slice(R_POSITION + T_ATTITUDE_REF, R_POSITION + T_ATTITUDE_REF + 2)
R_V = slice(R_POSITION + T_V, R_POSITION + T_V + 3)
#: ``flatness_period``'s first ten arguments (``FlatnessController.kernel_args``): position
#: law constants, its integrators, dt [s], attitude kp, kd, then the mixer's b, b·l, d,
#: Ω²_min, Ω²_max.
KernelArgs = tuple[np.ndarray, np.ndarray, float, Vec3, Vec3, float, float, float, float, float]


@kernel
def target_period(law, integ, dt_s, pos_ref_m, vel_ref_m_s, acc_ref_m_s2, psi_ref_rad,  # noqa: ANN001, ANN201
                  pos_m, vel_m_s, psi_rad):  # noqa: ANN001
    """The position loop's period (``position_law``) and its attitude reference: 13 floats,
    the position loop's output (U1, φ°, θ°, v, w) then q_ref of (φ°, θ°, ψ°)."""
    p = position_law(law, integ, dt_s, pos_ref_m, vel_ref_m_s, acc_ref_m_s2, pos_m, vel_m_s,
                     psi_rad, _ZERO, False)
    return p + jit.euler_to_quat(p[1], p[2], psi_ref_rad)


@kernel
def flatness_period(law, integ, dt_s, kp_att, kd_att, b, bl, d, w2_min, w2_max,  # noqa: ANN001, ANN201
                    pos_ref_m, vel_ref_m_s, acc_ref_m_s2, psi_ref_rad, pos_m, vel_m_s,  # noqa: ANN001
                    euler_rad, omega_body_rad_s):  # noqa: ANN001
    """One period of Fig. 1 without feedforward: position loop (``position_law`` on ``law``,
    ``integ``), attitude reference, MRP PD (gains ``kp_att``, ``kd_att``), mixer (b, b·l, d,
    Ω² range). Returns 21 floats laid out as ``R_*``: Ω commands (4), achieved U1..U4 (4),
    ``target_period``'s 13."""
    t = target_period(law, integ, dt_s, pos_ref_m, vel_ref_m_s, acc_ref_m_s2, psi_ref_rad,
                      pos_m, vel_m_s, euler_rad[2])
    q = jit.euler_to_quat(euler_rad[0], euler_rad[1], euler_rad[2])
    u = mrp_pd(kp_att, kd_att, q, omega_body_rad_s, (t[9], t[10], t[11], t[12]), _ZERO)
    m = mix(b, bl, d, w2_min, w2_max, t[0], u[0], u[1], u[2])
    return m + t


class FlatnessController:
    """Position loop + attitude loop + mixer, from parameter estimates only."""

    def __init__(self, config: ControllerConfig, estimates: Estimates) -> None:
        self.config = config
        self.estimates = estimates
        self.dt_s = 1.0 / config.rate_hz
        self.gains = config.position_axis_gains()
        self.position = PositionController(
            self.gains, estimates.mass_kg, estimates.gravity_m_s2,
            yaw_compensation=config.yaw_compensation,
        )
        kp, kd = attitude_gains(config.attitude, estimates.inertia_kg_m2, self.dt_s)
        self.attitude = MrpAttitudeController(kp, kd)
        self.mixer = Mixer(estimates)
        self.differences = FiniteDifference(self.dt_s)
        wa = config.attitude.omega_n_rad_s
        self.steps = StepCompensation(2.0 * config.attitude.damping / wa,
                                      STEP_COMPENSATION_BANDWIDTH * wa, self.dt_s)
        self.last_feedforward: AttitudeFeedforward | None = None
        self.warm_up()

    def warm_up(self) -> None:
        """Load (or compile) every kernel a period calls now, with the argument types of the
        loops' calls, so that no period waits for numba (a lockstep vehicle would fail safe)."""
        z, q = (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)
        flatness_period(*self.kernel_args(), z, z, z, 0.0, z, z, z, z)
        self.attitude_target(z, z, z, 0.0, z, z, 0.0)
        self.position.update(self.dt_s, z, z, z, z, z, 0.0)
        self.position.update(self.dt_s, z, z, z, z, z, 0.0, z)
        self.attitude.update(q, z, q)
        self.mixer.mix(0.0, 0.0, 0.0, 0.0)
        self.reset()

    def kernel_args(self) -> KernelArgs:
        """The first ten arguments of ``flatness_period`` for this controller (its constants
        and the integrators it steps in place)."""
        pc, att, mx = self.position, self.attitude, self.mixer
        return (pc.law, pc.integrators, self.dt_s, att.kp, att.kd, mx.b, mx.bl, mx.d,
                mx.w2_min, mx.w2_max)

    def reset(self) -> None:
        """Clear internal state (integrators, difference history)."""
        self.position.reset()
        self.differences.reset()
        self.steps.reset()
        self.last_feedforward = None

    def attitude_target(self, pos_ref_m: Vec3, vel_ref_m_s: Vec3, acc_ref_m_s2: Vec3,
                        psi_ref_rad: float, pos_m: Vec3, vel_m_s: Vec3, psi_rad: float
                        ) -> AttitudeTarget:
        """Position loop only: U1 and the attitude reference (φ°, θ°, ψ°)."""
        pc = self.position
        return attitude_target(target_period(pc.law, pc.integrators, self.dt_s, pos_ref_m,
                                             vel_ref_m_s, acc_ref_m_s2, psi_ref_rad, pos_m,
                                             vel_m_s, psi_rad), psi_ref_rad)

    def update(self, pos_ref_m: Vec3, vel_ref_m_s: Vec3, acc_ref_m_s2: Vec3, psi_ref_rad: float,
               pos_m: Vec3, vel_m_s: Vec3, euler_rad: Vec3, omega_body_rad_s: Vec3,
               higher: HigherDerivatives | None = None) -> ControlOutput:
        """Full loop: rotor speed commands from reference and measurement.

        With ``config.attitude_feedforward`` the attitude PD gets the attitude reference's
        rates and accelerations (``qfsitl.control.feedforward``); ``higher`` are the
        reference's jerk, snap and yaw derivatives (without it: jerk and snap by differences
        of ``acc_ref_m_s2``, yaw rate and acceleration of the reference zero).
        """
        if self.config.attitude_feedforward:
            q = euler_to_quat(*euler_rad)
            if higher is None:
                higher = self.differences.update(acc_ref_m_s2)
            kp, kd = self.position._kp, self.position._kd
            jerk = higher.jerk_m_s3
            w_ref = as_vec3(acc_ref_m_s2[i] + kp[i] * pos_ref_m[i] + kd[i] * vel_ref_m_s[i]
                            for i in range(3))
            w_ref_rate = as_vec3(jerk[i] + kp[i] * vel_ref_m_s[i] + kd[i] * acc_ref_m_s2[i]
                                 for i in range(3))
            comp = self.steps.update(w_ref, w_ref_rate)
            out = self.position.update(self.dt_s, pos_ref_m, vel_ref_m_s, acc_ref_m_s2,
                                       pos_m, vel_m_s, euler_rad[2], comp[0])
            euler = (out.phi_ref_rad, out.theta_ref_rad, psi_ref_rad)
            tgt = AttitudeTarget(out, euler_to_quat(*euler), euler)
            ff = self.feedforward(tgt, pos_ref_m, vel_ref_m_s, acc_ref_m_s2, higher,
                                  pos_m, vel_m_s, euler_rad, omega_body_rad_s, comp)
            self.last_feedforward = ff
            u2, u3, u4 = self.attitude.update_feedforward(
                q, omega_body_rad_s, tgt.q_ref_wxyz, ff.omega_ref_rad_s,
                ff.omega_dot_ref_rad_s2, self.estimates.inertia_kg_m2)
        else:
            return control_output(flatness_period(
                *self.kernel_args(), pos_ref_m, vel_ref_m_s, acc_ref_m_s2, psi_ref_rad,
                pos_m, vel_m_s, euler_rad, omega_body_rad_s), psi_ref_rad)  # = period's
        m = self.mixer.mix(tgt.position.u1_n, u2, u3, u4)
        return ControlOutput((m[0], m[1], m[2], m[3]), (m[4], m[5], m[6], m[7]), tgt)

    def period(self, pos_ref_m: Vec3, vel_ref_m_s: Vec3, acc_ref_m_s2: Vec3,
               psi_ref_rad: float, pos_m: Vec3, vel_m_s: Vec3, euler_rad: Vec3,
               omega_body_rad_s: Vec3) -> tuple[float, ...] | None:
        """``update``'s period as the compiled loop's raw result (``flatness_period``; its
        rotor commands [rad/s] at ``R_OMEGA_CMD``, and ``control_output`` of it is what
        ``update`` returns), so that a command can go out before the output's objects are
        built; None with ``config.attitude_feedforward``, which is not compiled (then call
        ``update``)."""
        if self.config.attitude_feedforward:
            return None
        return flatness_period(*self.kernel_args(), pos_ref_m, vel_ref_m_s, acc_ref_m_s2,
                               psi_ref_rad, pos_m, vel_m_s, euler_rad, omega_body_rad_s)

    def feedforward(self, tgt: AttitudeTarget, pos_ref_m: Vec3, vel_ref_m_s: Vec3,
                    acc_ref_m_s2: Vec3, higher: HigherDerivatives, pos_m: Vec3, vel_m_s: Vec3,
                    euler_rad: Vec3, omega_body_rad_s: Vec3,
                    compensation: tuple[Vec3, Vec3, Vec3] | None = None) -> AttitudeFeedforward:
        """ω° and ω̇° of the attitude reference ``tgt`` (eqs. 8-9, 12-13 differentiated).

        The vehicle's acceleration and jerk come from eq. 1 with the estimated mass, the
        measured attitude and body rates and the thrust U1 of this period.
        """
        g, m_hat = self.estimates.gravity_m_s2, self.estimates.mass_kg
        pos = tgt.position
        u1 = pos.u1_n
        b = thrust_direction(euler_rad)
        acc = (u1 / m_hat * b[0], u1 / m_hat * b[1], u1 / m_hat * b[2] - g)  # eq. 1
        w_dot = self.position.output_rate(vel_ref_m_s, acc_ref_m_s2, higher.jerk_m_s3,
                                          pos_m, vel_m_s, pos_ref_m, acc)
        if compensation is not None:
            cd = compensation[1]
            w_dot = (w_dot[0] + cd[0], w_dot[1] + cd[1], w_dot[2] + cd[2])
        if self.config.yaw_compensation:  # eq. 13 rotates by the measured yaw
            psi = euler_rad[2]
            psi_rate = yaw_rate_from_body(euler_rad, omega_body_rad_s)
            psi_acc = higher.psi_acc_rad_s2
        else:
            psi = psi_rate = psi_acc = 0.0
        w = pos.w_m_s2  # with the step compensation c
        zero = (0.0, 0.0, 0.0)
        v, v_dot, _ = yaw_compensate_derivatives(w, w_dot, zero, psi, psi_rate, psi_acc)
        min_lift = MIN_LIFT_FRACTION * g
        n_rate = euler_derivatives(v, v_dot, zero, g, min_lift)[0]  # ṅ / n
        # x⃛ = U̇1/m̂ R e3 + U1/m̂ R (ω × e3), U̇1 = m̂ ṅ (eq. 1 differentiated)
        wx, wy, _ = omega_body_rad_s
        turn = body_to_world(euler_rad, (wy, -wx, 0.0))
        k = u1 / m_hat
        jerk = (k * (n_rate * b[0] + turn[0]), k * (n_rate * b[1] + turn[1]),
                k * (n_rate * b[2] + turn[2]))
        w_ddot = self.position.output_acceleration(
            vel_ref_m_s, acc_ref_m_s2, higher.jerk_m_s3, higher.snap_m_s4, vel_m_s, acc, jerk)
        if compensation is not None:
            cdd = compensation[2]
            w_ddot = (w_ddot[0] + cdd[0], w_ddot[1] + cdd[1], w_ddot[2] + cdd[2])
        v, v_dot, v_ddot = yaw_compensate_derivatives(w, w_dot, w_ddot, psi, psi_rate, psi_acc)
        return attitude_feedforward(v, v_dot, v_ddot, tgt.euler_ref_rad, higher.psi_rate_rad_s,
                                    higher.psi_acc_rad_s2, g, min_lift)


def attitude_target(r: tuple[float, ...], psi_ref_rad: float, p: int = 0) -> AttitudeTarget:
    """``AttitudeTarget`` of a ``target_period`` result ``r`` (starting at ``r[p]``)."""
    a, v, w, q = p + T_ATTITUDE_REF, p + T_V, p + T_W, p + T_Q
    pos = PositionOutput(r[p + T_U1], r[a], r[a + 1], (r[v], r[v + 1], r[v + 2]),
                         (r[w], r[w + 1], r[w + 2]))
    return AttitudeTarget(pos, (r[q], r[q + 1], r[q + 2], r[q + 3]), (r[a], r[a + 1], psi_ref_rad))


def control_output(r: tuple[float, ...], psi_ref_rad: float) -> ControlOutput:
    """``ControlOutput`` of a ``flatness_period`` result ``r``."""
    c, u = R_OMEGA_CMD, R_U
    return ControlOutput((r[c], r[c + 1], r[c + 2], r[c + 3]), (r[u], r[u + 1], r[u + 2], r[u + 3]),
                         attitude_target(r, psi_ref_rad, R_POSITION))
