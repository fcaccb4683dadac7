"""Build the blocks of a run from a mission: reference, controller, ideal loop, vehicle.

The one place where mission fields become block arguments, shared by ``simulate``, the
vehicle process and the offboard process, so that all three fly the same thing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from qfsitl.control.controller import ControllerConfig, ControlOutput, FlatnessController
from qfsitl.control.estimates import Estimates
from qfsitl.control.gains import PoleSpec
from qfsitl.control.ideal import IdealResponse
from qfsitl.control.reference import (
    FlatReference,
    FlatSamples,
    MinJerkReference,
    SplineReference,
    StepReference,
)
from qfsitl.mission import Mission
from sim_vehicle.params import VehicleParams, load_params
from sim_vehicle.sensors import SensorConfig
from sim_vehicle.wind import WindConfig


def build_reference(mission: Mission) -> FlatReference:
    """The mission's trajectory generator."""
    r = mission.reference
    if r.kind == "steps":
        start = (r.start.x, r.start.y, r.start.z, math.radians(r.start.psi_deg))
        steps = []
        for s in r.steps:
            change = {k: getattr(s, k) for k in ("x", "y", "z") if getattr(s, k) is not None}
            if s.psi_deg is not None:
                change["psi"] = math.radians(s.psi_deg)
            steps.append((s.t_s, change))
        return StepReference(start, steps)
    wps = [(w.t_s, w.x, w.y, w.z, math.radians(w.psi_deg)) for w in r.waypoints]
    return SplineReference(wps) if r.kind == "spline" else MinJerkReference(wps)


def controller_config(mission: Mission) -> ControllerConfig:
    """The controller's design settings."""
    c = mission.controller
    return ControllerConfig(
        rate_hz=c.rate_hz,
        attitude=PoleSpec(c.attitude.natural_frequency_hz, c.attitude.damping),
        position=PoleSpec(c.position.natural_frequency_hz, c.position.damping),
        integral=(c.integral.x, c.integral.y, c.integral.z),
        integral_pole_ratio=c.integral_pole_ratio,
        yaw_compensation=c.yaw_compensation,
    )


def vehicle_params(mission: Mission) -> VehicleParams:
    """The vehicle's true parameters: defaults (Table I), params file, overrides."""
    return load_params(mission.resolved_params_file(), **mission.vehicle.overrides)


def nominal_estimates(p: VehicleParams) -> Estimates:
    """Estimates equal to the true values (the nominal case of Fig. 2)."""
    return Estimates(
        mass_kg=p.mass_kg, inertia_kg_m2=(p.ixx_kg_m2, p.iyy_kg_m2, p.izz_kg_m2),
        thrust_factor_n_s2=p.thrust_factor_n_s2, drag_factor_n_m_s2=p.drag_factor_n_m_s2,
        arm_length_m=p.arm_length_m, gravity_m_s2=p.gravity_m_s2,
        omega_min_rad_s=p.omega_min_rad_s, omega_max_rad_s=p.omega_max_rad_s,
    )


def estimates(mission: Mission, p: VehicleParams) -> Estimates:
    """The controller's estimates: the true values scaled as the mission says."""
    e = mission.controller.estimates
    scale = e.inertia_scale if isinstance(e.inertia_scale, (int, float)) else tuple(e.inertia_scale)
    return Estimates.scaled(
        nominal_estimates(p), mass_scale=e.mass_scale, inertia_scale=scale,
        thrust_factor_scale=e.thrust_factor_scale, drag_factor_scale=e.drag_factor_scale,
    )


def sensor_config(mission: Mission) -> SensorConfig:
    """Sensor noise settings."""
    s = mission.sensors
    return SensorConfig(noise=s.noise, position_std_m=s.position_std_m,
                        velocity_std_m_s=s.velocity_std_m_s, attitude_std_rad=s.attitude_std_rad,
                        rate_std_rad_s=s.rate_std_rad_s)


def wind_config(mission: Mission) -> WindConfig | None:
    """Wind disturbance, if any."""
    w = mission.wind
    if w is None:
        return None
    return WindConfig(tuple(w.velocity_m_s), tuple(w.gust_amplitude_m_s),  # type: ignore[arg-type]
                      w.gust_period_s, w.drag_coefficient_n_s_m)


def start_pose(mission: Mission) -> tuple[tuple[float, float, float], float]:
    """Initial vehicle position (m) and yaw (rad)."""
    s = mission.vehicle.start or mission.reference.start
    return (s.x, s.y, s.z), math.radians(s.psi_deg)


@dataclass
class ControlSide:
    """Everything the controller side of a run needs (no physics)."""

    mission: Mission
    config: ControllerConfig
    controller: FlatnessController
    ideal: IdealResponse
    samples: FlatSamples
    n_steps: int
    rows: list = field(default_factory=list)

    def __post_init__(self) -> None:
        self.rows = self.samples.rows()

    @property
    def dt_s(self) -> float:
        """Control period, s."""
        return self.controller.dt_s


def build_control_side(mission: Mission, params: VehicleParams | None = None) -> ControlSide:
    """Reference sampled on the control grid, controller from estimates, ideal loop."""
    p = params or vehicle_params(mission)
    cfg = controller_config(mission)
    ctrl = FlatnessController(cfg, estimates(mission, p))
    n = round(mission.duration_s * cfg.rate_hz)
    t = np.arange(n) / cfg.rate_hz
    samples = build_reference(mission).sample(t)
    ideal = IdealResponse(ctrl.gains, ctrl.dt_s, tuple(samples.pos_m[0].tolist()))  # type: ignore[arg-type]
    return ControlSide(mission, cfg, ctrl, ideal, samples, n)


def physics_substeps(mission: Mission) -> int:
    """Physics steps per control period."""
    return round(mission.vehicle.physics_rate_hz / mission.controller.rate_hz)


def control_step(side: ControlSide, k: int, meas_pos_m: tuple[float, float, float],
                 meas_vel_m_s: tuple[float, float, float],
                 meas_euler_rad: tuple[float, float, float],
                 meas_omega_rad_s: tuple[float, float, float]
                 ) -> tuple[ControlOutput, tuple[float, ...], tuple[float, float, float]]:
    """Control period k: controller output, reference row (x, y, z, ψ), ideal position."""
    pos, vel, acc, psi = side.rows[k]
    out = side.controller.update(pos, vel, acc, psi, meas_pos_m, meas_vel_m_s,
                                 meas_euler_rad, meas_omega_rad_s)
    ideal = side.ideal.pos_m
    side.ideal.step(pos, vel, acc)  # type: ignore[arg-type]
    return out, (*pos, psi), ideal


def log_row(t_s: float, y: list[float], euler_rad: tuple[float, float, float],
            ref: tuple[float, ...], ideal: tuple[float, float, float], out: ControlOutput
            ) -> tuple[float, ...]:
    """One row of ``qfsitl.analysis.timeseries.COLUMNS`` from the true state list ``y``."""
    tgt = out.target
    return (
        t_s, y[0], y[1], y[2], y[3], y[4], y[5], *euler_rad, y[10], y[11], y[12],
        *ref, *ideal, tgt.euler_ref_rad[0], tgt.euler_ref_rad[1], *tgt.position.v_m_s2,
        *out.u, y[13], y[14], y[15], y[16], *out.omega_cmd_rad_s,
    )
