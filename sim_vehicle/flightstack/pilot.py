"""The pilot of the vehicle's flight stack: the commander's ``Motion`` -> rotor commands.

It flies what the commander decided: the offboard's last command (rotor speeds, or an
attitude target closed on board), the navigator's position setpoint (AUTO.TAKEOFF,
AUTO.LOITER, AUTO.RTL, reposition), the failsafe's level and descend phases, motors off.
The loops it uses on board are handed in (``OnboardLoops``): the composition builds them
from the paper's blocks with the mission's design, so the vehicle core never imports the
controller. Pure: measurement and time in, rotor speeds out.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple, Protocol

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
    def track(self, pos_ref_m: Vec3, vel_ref_m_s: Vec3, acc_ref_m_s2: Vec3, psi_ref_rad: float,
              pos_m: Vec3, vel_m_s: Vec3, euler_rad: Vec3,
              omega_body_rad_s: Vec3) -> Omega4: ...
    def land(self, xy_ref_m: tuple[float, float], psi_ref_rad: float, pos_m: Vec3,
             vel_m_s: Vec3, euler_rad: Vec3, omega_body_rad_s: Vec3) -> Omega4: ...
    def release_hold(self) -> None: ...


class PositionSetpoint(NamedTuple):
    """A point of the navigator's trajectory, paper frame (NWU, z up)."""

    pos_m: Vec3
    vel_m_s: Vec3
    acc_m_s2: Vec3
    psi_rad: float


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
    stamp_us: int = -1  # its own time stamp [µs]: an older command is stale


class Pilot:
    """Turns the commander's motion into rotor commands with the onboard loops."""

    def __init__(self, loops: OnboardLoops, hover_u1_n: float) -> None:
        self.loops = loops
        self.external = ExternalCommand(u1_n=hover_u1_n)
        self._last_motion: Motion | None = None

    def command(self, motion: Motion, meas: Measurement, setpoint_age_s: float,
                setpoint: PositionSetpoint | None = None) -> Omega4:
        """Rotor speed commands for ``motion`` with the current measurement; ``setpoint``
        is the navigator's for ``Motion.HOLD`` (without one: hold where hold began) and for
        ``Motion.DESCEND`` (descend over its point; without one: level, as AUTO.LAND)."""
        ap = self.loops
        m = meas
        if motion is not self._last_motion:  # a new motion engages its loop afresh
            ap.release_hold()
            self._last_motion = motion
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
            if setpoint is not None:
                sp = setpoint
                return ap.land((sp.pos_m[0], sp.pos_m[1]), sp.psi_rad, m.pos_m, m.vel_m_s,
                               m.euler_rad, m.omega_body_rad_s)
            return ap.descend(m.pos_m, m.euler_rad, m.vel_m_s, m.omega_body_rad_s)
        if motion is Motion.HOLD:
            if setpoint is not None:
                sp = setpoint
                return ap.track(sp.pos_m, sp.vel_m_s, sp.acc_m_s2, sp.psi_rad, m.pos_m,
                                m.vel_m_s, m.euler_rad, m.omega_body_rad_s)
            return ap.hold(m.pos_m, m.vel_m_s, m.euler_rad, m.omega_body_rad_s)
        ap.release_hold()
        return MOTORS_OFF  # IDLE (disarmed) and LANDED
