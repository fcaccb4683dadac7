"""The controller side of a run from a mission: reference, controller, ideal loop, and the
wiring of one control period (the one place the loop of Fig. 1 is put together).

Shared by ``simulate``, the offboard process and the benches, so that all fly the same thing.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from qfsitl.analysis.timeseries import log_row as _log_row
from qfsitl.control.controller import (
    AttitudeTarget,
    ControllerConfig,
    ControlOutput,
    FlatnessController,
)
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
from qfsitl.math.rotations import Vec3
from qfsitl.mission import Mission, schema
from sim_vehicle.params import VehicleParams, load_params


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
        return StepReference(start, steps, yaw_turn_s=r.yaw_turn_s)
    wps = [(w.t_s, w.x, w.y, w.z, math.radians(w.psi_deg)) for w in r.waypoints]
    return SplineReference(wps) if r.kind == "spline" else MinJerkReference(wps)


def controller_config(c: schema.Controller) -> ControllerConfig:
    """The controller's design settings from the mission's ``controller`` section (the
    schema's defaults: ``schema.Controller()``)."""
    return ControllerConfig(
        rate_hz=c.rate_hz,
        attitude=PoleSpec(c.attitude.natural_frequency_hz, c.attitude.damping),
        position=PoleSpec(c.position.natural_frequency_hz, c.position.damping),
        integral=(c.integral.x, c.integral.y, c.integral.z),
        integral_pole_ratio=c.integral_pole_ratio,
        yaw_compensation=c.yaw_compensation,
        attitude_feedforward=c.attitude_feedforward,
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


@dataclass
class ControlSide:
    """Everything the controller side of a run needs (no physics)."""

    mission: Mission
    config: ControllerConfig
    controller: FlatnessController
    ideal: IdealResponse
    samples: FlatSamples
    n_steps: int
    #: the ideal position before each period (n_steps × 3), computed once from the reference
    ideal_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    def __post_init__(self) -> None:
        s = self.samples
        self.ideal_m = self.ideal.trajectory(s.pos_m, s.vel_m_s, s.acc_m_s2)

    # The per-period rows as plain floats are for the loops that run in Python (the offboard,
    # the feedforward); the compiled loop reads the arrays: made when first asked for.

    @functools.cached_property
    def rows(self) -> list[tuple[Vec3, Vec3, Vec3, float]]:
        """Every period's (pos, vel, acc, ψ) of the reference, plain floats."""
        return self.samples.rows()  # type: ignore[return-value]

    @functools.cached_property
    def ideal_rows(self) -> list[Vec3]:
        """Every period's ideal position, plain floats."""
        return list(map(tuple, self.ideal_m.tolist()))

    @functools.cached_property
    def _psi_rate(self) -> list[float]:
        return self.samples.psi_rate_rad_s.tolist()

    @functools.cached_property
    def _psi_acc(self) -> list[float]:
        return self.samples.psi_acc_rad_s2.tolist()

    def publish(self, publish: Callable[..., None], t_s: float, k: int, ideal: Vec3,
                out: ControlOutput) -> None:
        """Period k's ``reference``, ``ideal`` and ``control`` telemetry (``publish`` is a
        telemetry publisher's ``publish(topic, t_s, **fields)``), stamped ``t_s``."""
        pos, vel, acc, psi = self.rows[k]
        publish("reference", t_s, pos_m=pos, vel_m_s=vel, acc_m_s2=acc, psi_rad=psi,
                psi_rate_rad_s=self._psi_rate[k], psi_acc_rad_s2=self._psi_acc[k])
        publish("ideal", t_s, pos_m=ideal)
        tgt = out.target
        publish("control", t_s, v_m_s2=tgt.position.v_m_s2, u=out.u,
                omega_cmd_rad_s=out.omega_cmd_rad_s, attitude_target_euler_rad=tgt.euler_ref_rad,
                thrust_n=tgt.position.u1_n)

    @property
    def dt_s(self) -> float:
        """Control period, s."""
        return self.controller.dt_s


def build_control_side(mission: Mission, params: VehicleParams | None = None) -> ControlSide:
    """Reference sampled on the control grid, controller from estimates, ideal loop."""
    p = params or vehicle_params(mission)
    cfg = controller_config(mission.controller)
    ctrl = FlatnessController(cfg, estimates(mission, p))
    n = round(mission.duration_s * cfg.rate_hz)
    t = np.arange(n) / cfg.rate_hz
    samples = build_reference(mission).sample(t)
    ideal = IdealResponse(ctrl.gains, ctrl.dt_s, tuple(samples.pos_m[0].tolist()))  # type: ignore[arg-type]
    return ControlSide(mission, cfg, ctrl, ideal, samples, n)


def control_step(side: ControlSide, k: int, meas_pos_m: Vec3, meas_vel_m_s: Vec3,
                 meas_euler_rad: Vec3, meas_omega_rad_s: Vec3
                 ) -> tuple[ControlOutput, tuple[float, ...], Vec3]:
    """Control period k, full loop: controller output, reference row (x, y, z, ψ), ideal."""
    pos, vel, acc, psi = side.rows[k]
    out = side.controller.update(pos, vel, acc, psi, meas_pos_m, meas_vel_m_s,
                                 meas_euler_rad, meas_omega_rad_s)
    return out, (*pos, psi), side.ideal_rows[k]


def warm_up(side: ControlSide) -> None:
    """Load the compiled code of a period and make the per-period rows now, before the first
    period is due (in lockstep the vehicle waits for it): one period of each loop at rest
    at the reference's start, then the controller reset."""
    pos, _, _, psi = side.rows[0]
    rest = (0.0, 0.0, 0.0)
    control_step(side, 0, pos, rest, (0.0, 0.0, psi), rest)
    attitude_step(side, 0, pos, rest, psi)
    side.controller.reset()


NAN4 = (math.nan, math.nan, math.nan, math.nan)


def attitude_step(side: ControlSide, k: int, meas_pos_m: Vec3, meas_vel_m_s: Vec3,
                  meas_psi_rad: float) -> tuple[ControlOutput, tuple[float, ...], Vec3]:
    """Control period k, position loop only (a flight stack closes attitude): U1 and the
    attitude target; torques and rotor commands are NaN (not computed here)."""
    pos, vel, acc, psi = side.rows[k]
    tgt = side.controller.attitude_target(pos, vel, acc, psi, meas_pos_m, meas_vel_m_s,
                                          meas_psi_rad)
    return attitude_output(tgt), (*pos, psi), side.ideal_rows[k]


def attitude_output(tgt: AttitudeTarget) -> ControlOutput:
    """The ``ControlOutput`` of the position loop alone: U1 and the attitude target ``tgt``;
    torques and rotor commands NaN (a flight stack closes attitude)."""
    return ControlOutput(NAN4, (tgt.position.u1_n, math.nan, math.nan, math.nan), tgt)


def log_row(t_s: float, y: list[float] | tuple[float, ...], euler_rad: Vec3,
            ref: tuple[float, ...], ideal: Vec3, out: ControlOutput) -> tuple[float, ...]:
    """One run-log row (``qfsitl.analysis.timeseries.COLUMNS``) from the true state list
    ``y`` (layout of ``sim_vehicle.dynamics``) and the period's controller output."""
    tgt = out.target
    return _log_row(t_s, y[0:3], y[3:6], euler_rad, y[10:13], ref, ideal,
                    tgt.euler_ref_rad[:2], tgt.position.v_m_s2, out.u, y[13:17],
                    out.omega_cmd_rad_s)
