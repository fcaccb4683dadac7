"""The pilot of the vehicle's flight stack: the commander's ``Motion`` -> rotor commands.

It flies what the commander decided: the offboard's last command (rotor speeds, or an
attitude target closed on board), position hold, the failsafe's level and descend phases,
motors off. The loops it uses on board are handed in (``OnboardLoops``): the composition
builds them from the paper's blocks with the mission's design, so the vehicle core never
imports the controller. Pure: measurement and time in, rotor speeds out.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from sim_vehicle.flightstack.commander import Motion
from sim_vehicle.params import VehicleParams
from sim_vehicle.sensors import Measurement

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
Omega4 = tuple[float, float, float, float]

#: Rotor speed commands older than this (simulated s) are not flown: held open loop they
#: would tip the vehicle over before the failsafe acts, so the pilot levels it meanwhile.
STALE_ACTUATORS_S = 0.05
MOTORS_OFF: Omega4 = (0.0, 0.0, 0.0, 0.0)


class OnboardLoops(Protocol):
    """The flight stack's own loops (``qfsitl.control.onboard.OnboardAutopilot``)."""

    def attitude(self, q_ref: Quat, omega_ref_body_rad_s: Vec3, u1_n: float,
                 euler_rad: Vec3, omega_body_rad_s: Vec3) -> Omega4: ...
    def level(self, euler_rad: Vec3, vel_m_s: Vec3, omega_body_rad_s: Vec3) -> Omega4: ...
    def descend(self, pos_m: Vec3, euler_rad: Vec3, vel_m_s: Vec3,
                omega_body_rad_s: Vec3) -> Omega4: ...
    def hold(self, pos_m: Vec3, vel_m_s: Vec3, euler_rad: Vec3,
             omega_body_rad_s: Vec3) -> Omega4: ...
    def release_hold(self) -> None: ...


#: Builds the onboard loops for the vehicle's nominal parameters (rebuilt when a physical
#: parameter changes, so thrust limits and the mixer follow it).
OnboardFactory = Callable[[VehicleParams], OnboardLoops]


@dataclass
class ExternalCommand:
    """The offboard's last accepted command, paper frames (NWU/FLU). ``kind`` "" = none yet,
    "actuators" (rotor speeds) or "attitude" (attitude target, closed on board)."""

    kind: str = ""
    omega_rad_s: Omega4 = MOTORS_OFF
    armed: bool = False
    q_ref: Quat = (1.0, 0.0, 0.0, 0.0)
    omega_ref_body_rad_s: Vec3 = (0.0, 0.0, 0.0)
    u1_n: float = 0.0
    answered_us: int = -1  # time stamp of the state it answers


class Pilot:
    """Turns the commander's motion into rotor commands with the onboard loops."""

    def __init__(self, loops: OnboardLoops, hover_u1_n: float) -> None:
        self.loops = loops
        self.external = ExternalCommand(u1_n=hover_u1_n)

    def command(self, motion: Motion, meas: Measurement, setpoint_age_s: float) -> Omega4:
        """Rotor speed commands for ``motion`` with the current measurement."""
        ap = self.loops
        m = meas
        if motion is Motion.EXTERNAL:
            ext = self.external
            if ext.kind == "attitude":
                return ap.attitude(ext.q_ref, ext.omega_ref_body_rad_s, ext.u1_n, m.euler_rad,
                                   m.omega_body_rad_s)
            if ext.kind == "actuators" and ext.armed:
                if setpoint_age_s <= STALE_ACTUATORS_S:
                    return ext.omega_rad_s
                return ap.level(m.euler_rad, m.vel_m_s, m.omega_body_rad_s)
            return ap.hold(m.pos_m, m.vel_m_s, m.euler_rad, m.omega_body_rad_s)
        if motion is Motion.LEVEL:
            return ap.level(m.euler_rad, m.vel_m_s, m.omega_body_rad_s)
        if motion is Motion.DESCEND:
            return ap.descend(m.pos_m, m.euler_rad, m.vel_m_s, m.omega_body_rad_s)
        if motion is Motion.HOLD:
            return ap.hold(m.pos_m, m.vel_m_s, m.euler_rad, m.omega_body_rad_s)
        ap.release_hold()
        return MOTORS_OFF  # IDLE (disarmed) and LANDED
