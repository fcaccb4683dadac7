"""The paper's Fig. 1 controller as one composed block.

reference row + measurement -> position loop (eqs. 8-9, 12-13) -> attitude reference
(φ°, θ°, ψ°) -> MRP attitude PD (Theorem 1) -> mixer -> rotor speed commands.
``attitude_target`` stops after the position loop (the ``SET_ATTITUDE_TARGET`` path, where a
flight stack closes attitude); ``update`` runs the full loop.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

from qfsitl.control.attitude import MrpAttitudeController
from qfsitl.control.estimates import Estimates
from qfsitl.control.gains import AxisGains, PoleSpec, attitude_gains, position_gains
from qfsitl.control.mixer import Mixer
from qfsitl.control.position import PositionController, PositionOutput
from qfsitl.math.rotations import Quat, Vec3, euler_to_quat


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

    def position_axis_gains(self) -> tuple[AxisGains, AxisGains, AxisGains]:
        """Pole-placement gains per axis (x, y, z)."""
        return tuple(  # type: ignore[return-value]
            position_gains(self.position, on, self.integral_pole_ratio) for on in self.integral
        )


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

    def reset(self) -> None:
        """Clear internal state (integrators)."""
        self.position.reset()

    def attitude_target(self, pos_ref_m: Vec3, vel_ref_m_s: Vec3, acc_ref_m_s2: Vec3,
                        psi_ref_rad: float, pos_m: Vec3, vel_m_s: Vec3, psi_rad: float
                        ) -> AttitudeTarget:
        """Position loop only: U1 and the attitude reference (φ°, θ°, ψ°)."""
        out = self.position.update(self.dt_s, pos_ref_m, vel_ref_m_s, acc_ref_m_s2,
                                   pos_m, vel_m_s, psi_rad)
        euler = (out.phi_ref_rad, out.theta_ref_rad, psi_ref_rad)
        return AttitudeTarget(out, euler_to_quat(*euler), euler)

    def update(self, pos_ref_m: Vec3, vel_ref_m_s: Vec3, acc_ref_m_s2: Vec3, psi_ref_rad: float,
               pos_m: Vec3, vel_m_s: Vec3, euler_rad: Vec3, omega_body_rad_s: Vec3
               ) -> ControlOutput:
        """Full loop: rotor speed commands from reference and measurement."""
        tgt = self.attitude_target(pos_ref_m, vel_ref_m_s, acc_ref_m_s2, psi_ref_rad,
                                   pos_m, vel_m_s, euler_rad[2])
        u2, u3, u4 = self.attitude.update(euler_to_quat(*euler_rad), omega_body_rad_s,
                                          tgt.q_ref_wxyz)
        m = self.mixer.mix(tgt.position.u1_n, u2, u3, u4)
        return ControlOutput((m[0], m[1], m[2], m[3]), (m[4], m[5], m[6], m[7]), tgt)
