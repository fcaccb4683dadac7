"""Identification experiments on the assembled blocks: the attitude loop's step response.

The attitude loop alone (MRP PD + mixer on the nonlinear vehicle with its motors, thrust
held at the weight, no sensor noise), stepped on one Euler angle and identified as a
second-order system (:func:`qfsitl.analysis.identify.fit_second_order`). The controller
uses the mission's design and estimates, so a mission with inertia estimates 3× the true
ones (Fig. 4) identifies as the loop those mis-scaled gains make.
"""

from __future__ import annotations

import numpy as np

from qfsitl.analysis.identify import fit_second_order
from qfsitl.compose.blocks import controller_config, estimates, vehicle_params
from qfsitl.control.controller import FlatnessController
from qfsitl.math.rotations import euler_to_quat
from qfsitl.mission import Mission
from sim_vehicle.params import VehicleParams
from sim_vehicle.sensors import NO_NOISE
from sim_vehicle.vehicle import Vehicle

#: Angle axes of :func:`attitude_step_response`: roll, pitch, yaw.
EULER_AXES = ("phi", "theta", "psi")


def attitude_step_response(mission: Mission, axis: int, amplitude_rad: float, *,
                           duration_s: float = 1.0, params: VehicleParams | None = None
                           ) -> tuple[np.ndarray, np.ndarray]:
    """(t in s, Euler angle ``axis`` in rad) after a step of ``amplitude_rad`` at t = 0,
    hovering 20 m up; ``params`` replaces the mission's true vehicle parameters."""
    p = params if params is not None else vehicle_params(mission)
    veh = Vehicle(p, physics_rate_hz=mission.vehicle.physics_rate_hz, sensors=NO_NOISE)
    veh.reset((0.0, 0.0, 20.0), 0.0)
    cfg = controller_config(mission.controller)
    ctrl = FlatnessController(cfg, estimates(mission, p))
    euler = [0.0, 0.0, 0.0]
    euler[axis] = amplitude_rad
    q_ref = euler_to_quat(*euler)
    weight = p.mass_kg * p.gravity_m_s2
    n_sub = round(mission.vehicle.physics_rate_hz / cfg.rate_hz)
    t, y = [], []
    for k in range(round(duration_s * cfg.rate_hz)):
        m = veh.measure()
        u = ctrl.attitude.update(euler_to_quat(*m.euler_rad), m.omega_body_rad_s, q_ref)
        t.append(k / cfg.rate_hz)
        y.append(m.euler_rad[axis])
        w = ctrl.mixer.mix(weight, *u)
        veh.advance((w[0], w[1], w[2], w[3]), n_sub)
    return np.array(t), np.array(y)


def identify_attitude_loop(mission: Mission, axis: int, amplitude_rad: float, *,
                           params: VehicleParams | None = None) -> tuple[float, float]:
    """(ωn in Hz, ζ) of the attitude loop on ``axis``, from its step response."""
    t, y = attitude_step_response(mission, axis, amplitude_rad, params=params)
    guess = (mission.controller.attitude.natural_frequency_hz * 0.7, 0.7)
    return fit_second_order(t, y, 0.0, amplitude_rad, guess=guess)
