"""The simulated vehicle's own flight-stack loops, for when no offboard actuator commands fly it.

Built from the paper's blocks by the composition (``qfsitl.compose``) and handed to the
vehicle core, which knows them only through ``sim_vehicle.flightstack.pilot.OnboardLoops``
(the vehicle never imports the controller).

- ``attitude``: the ``SET_ATTITUDE_TARGET`` path: the same MRP attitude PD (Theorem 1) and
  mixer as the offboard controller, with the mission's attitude design, run on board with the
  vehicle's nominal parameters;
- ``level`` / ``descend``: the failsafe: level attitude at the current heading and a
  vertical-speed loop (hold altitude, then descend at ``descend_speed_m_s``, slower near the
  ground);
- ``land``: the same descent, holding a horizontal point with the flatness position loop (the
  navigator's landings, e.g. at home in AUTO.RTL);
- ``hold``: position hold with the flatness position loop on a fixed point;
- ``track``: the flatness position loop on a moving reference (position, velocity,
  acceleration, yaw): the navigator's takeoff, hold, reposition and return trajectories.

Pure: measurements in, rotor speed commands out.
"""

from __future__ import annotations

import math

from qfsitl.control.attitude import MrpAttitudeController
from qfsitl.control.controller import ControllerConfig, FlatnessController
from qfsitl.control.estimates import Estimates
from qfsitl.control.gains import attitude_gains
from qfsitl.control.mixer import Mixer
from qfsitl.math.rotations import Quat, Vec3, euler_to_quat

Omega4 = tuple[float, float, float, float]


class OnboardAutopilot:
    """Attitude, failsafe and hold loops of the simulated flight stack."""

    def __init__(self, estimates: Estimates, config: ControllerConfig, *,
                 descend_speed_m_s: float = 0.7, vertical_gain_1_s: float = 2.0) -> None:
        self.est = estimates
        self.config = config
        self.dt_s = 1.0 / config.rate_hz
        kp, kd = attitude_gains(config.attitude, estimates.inertia_kg_m2, self.dt_s)
        self.attitude_loop = MrpAttitudeController(kp, kd)
        self.mixer = Mixer(estimates)
        self.descend_speed_m_s = descend_speed_m_s
        self.kv = vertical_gain_1_s
        self.u1_max_n = estimates.u1_max_n
        self._hold = FlatnessController(config, estimates)
        self._hold_point: tuple[Vec3, float] | None = None
        self._tracking = False  # the position loop is engaged (its integrators are live)
        self._land_z_ref_m: float | None = None

    def attitude(self, q_ref: Quat, omega_ref_body_rad_s: Vec3, u1_n: float,
                 euler_rad: Vec3, omega_body_rad_s: Vec3) -> Omega4:
        """Close attitude on board: torques from the MRP PD, then the mixer."""
        u2, u3, u4 = self.attitude_loop.update(euler_to_quat(*euler_rad), omega_body_rad_s,
                                               q_ref, omega_ref_body_rad_s)
        m = self.mixer.mix(u1_n, u2, u3, u4)
        return (m[0], m[1], m[2], m[3])

    def _vertical(self, vz_ref_m_s: float, euler_rad: Vec3, vz_m_s: float,
                  omega_body_rad_s: Vec3) -> Omega4:
        phi, theta, psi = euler_rad
        tilt = max(math.cos(phi) * math.cos(theta), 0.5)
        u1 = self.est.mass_kg * (self.est.gravity_m_s2 + self.kv * (vz_ref_m_s - vz_m_s)) / tilt
        return self.attitude(euler_to_quat(0.0, 0.0, psi), (0.0, 0.0, 0.0), max(u1, 0.0),
                             euler_rad, omega_body_rad_s)

    def level(self, euler_rad: Vec3, vel_m_s: Vec3, omega_body_rad_s: Vec3) -> Omega4:
        """Failsafe, first phase: level the vehicle and stop climbing or sinking."""
        self.release_hold()
        return self._vertical(0.0, euler_rad, vel_m_s[2], omega_body_rad_s)

    def descend(self, pos_m: Vec3, euler_rad: Vec3, vel_m_s: Vec3, omega_body_rad_s: Vec3
                ) -> Omega4:
        """Failsafe, second phase (and AUTO.LAND): descend level, slower below 1 m."""
        self.release_hold()
        return self._vertical(-self.descent_speed_m_s(pos_m[2]), euler_rad, vel_m_s[2],
                              omega_body_rad_s)

    def descent_speed_m_s(self, z_m: float) -> float:
        """Landing descent speed at height ``z_m`` [m]: slower below 1 m."""
        return self.descend_speed_m_s if z_m > 1.0 else 0.4 * self.descend_speed_m_s

    def land(self, xy_ref_m: tuple[float, float], psi_ref_rad: float, pos_m: Vec3,
             vel_m_s: Vec3, euler_rad: Vec3, omega_body_rad_s: Vec3) -> Omega4:
        """Descend at the landing speed over the point ``xy_ref_m``: the position loop on a
        height reference sinking at ``descent_speed_m_s`` (kept within 0.5 m of the vehicle,
        so touching down does not wind it up)."""
        if not self._tracking or self._land_z_ref_m is None:
            self._land_z_ref_m = pos_m[2]
        speed = self.descent_speed_m_s(pos_m[2])
        z_ref = max(self._land_z_ref_m - speed * self.dt_s, pos_m[2] - 0.5)
        self._land_z_ref_m = z_ref
        return self.track((xy_ref_m[0], xy_ref_m[1], z_ref), (0.0, 0.0, -speed), (0.0, 0.0, 0.0),
                          psi_ref_rad, pos_m, vel_m_s, euler_rad, omega_body_rad_s)

    def hold(self, pos_m: Vec3, vel_m_s: Vec3, euler_rad: Vec3, omega_body_rad_s: Vec3
             ) -> Omega4:
        """Position hold at the point where hold began."""
        if self._hold_point is None:
            self._hold_point = (pos_m, euler_rad[2])
        p, psi = self._hold_point
        zero = (0.0, 0.0, 0.0)
        return self.track(p, zero, zero, psi, pos_m, vel_m_s, euler_rad, omega_body_rad_s)

    def track(self, pos_ref_m: Vec3, vel_ref_m_s: Vec3, acc_ref_m_s2: Vec3, psi_ref_rad: float,
              pos_m: Vec3, vel_m_s: Vec3, euler_rad: Vec3, omega_body_rad_s: Vec3) -> Omega4:
        """The flatness position loop on a moving reference (the loop starts afresh, its
        integrators cleared, when it was not engaged in the previous period)."""
        if not self._tracking:
            self._hold.reset()
            self._tracking = True
        out = self._hold.update(pos_ref_m, vel_ref_m_s, acc_ref_m_s2, psi_ref_rad, pos_m,
                                vel_m_s, euler_rad, omega_body_rad_s)
        return out.omega_cmd_rad_s

    def release_hold(self) -> None:
        """Forget the hold point and disengage the position loop (the next ``hold`` captures
        a new point, the next ``track`` starts afresh)."""
        self._hold_point = None
        self._tracking = False
        self._land_z_ref_m = None
