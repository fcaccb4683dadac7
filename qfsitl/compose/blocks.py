"""The controller side of a run from a mission: reference, controller, ideal loop, and the
wiring of one control period (the one place the loop of Fig. 1 is put together).

Shared by ``simulate``, the offboard process and the benches, so that all fly the same thing.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from qfsitl.analysis.timeseries import Vec
from qfsitl.analysis.timeseries import log_row as _log_row
from qfsitl.control.controller import (
    R_ATTITUDE_REF,
    R_OMEGA_CMD,
    R_OMEGA_CMD4,
    R_U4,
    R_V,
    AttitudeTarget,
    ControllerConfig,
    ControlOutput,
    FlatnessController,
    control_output,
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
from qfsitl.math.rotations import Vec3, as_vec3, quat_to_euler
from qfsitl.mission import Mission, schema
from sim_vehicle.params import VehicleParams, load_params

if TYPE_CHECKING:
    from qfsitl.mavlink.state_link import StateSample


def build_reference(mission: Mission) -> FlatReference:
    """The mission's trajectory generator."""
    r = mission.reference
    if r.kind == "steps":
        start = (r.start.x, r.start.y, r.start.z, math.radians(r.start.psi_deg))
        steps = []
        for s in r.steps or ():  # never None for kind 'steps' (schema.Reference)
            change = {k: getattr(s, k) for k in ("x", "y", "z") if getattr(s, k) is not None}
            if s.psi_deg is not None:
                change["psi"] = math.radians(s.psi_deg)
            steps.append((s.t_s, change))
        return StepReference(start, steps, yaw_turn_s=r.yaw_turn_s)
    wps = [(w.t_s, w.x, w.y, w.z, math.radians(w.psi_deg)) for w in r.waypoints or ()]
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
    return Estimates.scaled(
        nominal_estimates(p), mass_scale=e.mass_scale, inertia_scale=e.inertia_scale_xyz,
        thrust_factor_scale=e.thrust_factor_scale, drag_factor_scale=e.drag_factor_scale,
    )


#: Periods of reference and ideal response computed at a time: what a run holds of them,
#: whatever its duration (10 s at the paper's 250 Hz).
WINDOW_PERIODS = 2500

RefRow = tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...], float]


@dataclass
class _Window:
    """Reference and ideal response of periods k0 … k1 − 1, as arrays and as plain rows."""

    k0: int
    k1: int
    samples: FlatSamples
    ideal_m: np.ndarray
    rows: list[RefRow]
    ideal_rows: list[tuple[float, ...]]
    psi_rate: list[float]
    psi_acc: list[float]


class _WindowRows:
    """``side.rows[k]`` / ``side.ideal_rows[k]``: period k's row, from the window holding k."""

    def __init__(self, side: ControlSide, what: str) -> None:
        self._side, self._what = side, what

    def __getitem__(self, k: int) -> Any:
        w = self._side.window_at(k)
        return getattr(w, self._what)[k - w.k0]

    def __len__(self) -> int:
        return self._side.n_steps


class ControlSide:
    """Everything the controller side of a run needs (no physics). The reference and the
    ideal response are computed a window of ``WINDOW_PERIODS`` at a time, as the run goes
    (``window``), so that a long flight holds no more of them than a short one; windows
    follow one another exactly as one whole-run computation would (same samples, the ideal
    loop's state carried over)."""

    def __init__(self, mission: Mission, config: ControllerConfig,
                 controller: FlatnessController, ideal: IdealResponse,
                 reference: FlatReference, n_steps: int) -> None:
        self.mission, self.config, self.controller = mission, config, controller
        self.ideal, self.reference, self.n_steps = ideal, reference, n_steps
        self._ideal0 = ideal.state()  # at period 0
        self._cursor = (0, ideal.state())  # (k, the ideal loops' state before period k)
        self._current: _Window | None = None
        self.rows = _WindowRows(self, "rows")
        self.ideal_rows = _WindowRows(self, "ideal_rows")

    def samples_of(self, k0: int, k1: int) -> FlatSamples:
        """The reference at periods k0 … k1 − 1 (t_k = k / rate)."""
        return self.reference.sample(np.arange(k0, k1) / self.config.rate_hz)

    def window(self, k0: int, k1: int) -> tuple[FlatSamples, np.ndarray]:
        """Reference and ideal positions (×3) of periods k0 … k1 − 1. In order (each window
        starting where the last ended) the ideal loop's state carries over; out of order it
        is computed again from period 0."""
        k, state = self._cursor
        if k0 < k:
            k, state = 0, self._ideal0.copy()
        while k < k0:  # skipped periods: step the ideal loops over them
            j = min(k0, k + WINDOW_PERIODS)
            s = self.samples_of(k, j)
            self.ideal.trajectory(s.pos_m, s.vel_m_s, s.acc_m_s2, state)
            k = j
        samples = self.samples_of(k0, k1)
        ideal = self.ideal.trajectory(samples.pos_m, samples.vel_m_s, samples.acc_m_s2, state)
        self._cursor = (k1, state)
        return samples, ideal

    def window_at(self, k: int) -> _Window:
        """The window of plain rows holding period k (computed when k leaves the last)."""
        w = self._current
        if w is None or not w.k0 <= k < w.k1:
            k0 = k - k % WINDOW_PERIODS
            k1 = min(k0 + WINDOW_PERIODS, max(self.n_steps, k + 1))
            s, ideal = self.window(k0, k1)
            w = self._current = _Window(k0, k1, s, ideal, s.rows(),
                                        list(map(tuple, ideal.tolist())),
                                        s.psi_rate_rad_s.tolist(), s.psi_acc_rad_s2.tolist())
        return w

    @functools.cached_property
    def samples(self) -> FlatSamples:
        """The whole run's reference (n_steps rows; for checks and benches: a long flight's
        loops use ``window``)."""
        return self.samples_of(0, self.n_steps)

    @functools.cached_property
    def ideal_m(self) -> np.ndarray:
        """The ideal position before each period of the whole run (n_steps × 3)."""
        s = self.samples
        return self.ideal.trajectory(s.pos_m, s.vel_m_s, s.acc_m_s2, self._ideal0.copy())

    def publish(self, publish: Callable[..., object], t_s: float, k: int, ideal: Vec3,
                out: ControlOutput | Callable[[], ControlOutput],
                wants: Callable[[str], bool] | None = None) -> None:
        """Period k's ``reference``, ``ideal`` and ``control`` telemetry (``publish`` is a
        telemetry publisher's ``publish(topic, t_s, **fields)``), stamped ``t_s``; with
        ``wants`` (the publisher's ``wants(topic)``) only the topics a subscriber takes are
        built. ``out``: the period's output, or what builds it (called only for ``control``)."""
        if wants is None or wants("reference"):
            w = self.window_at(k)
            pos, vel, acc, psi = w.rows[k - w.k0]
            publish("reference", t_s, pos_m=pos, vel_m_s=vel, acc_m_s2=acc, psi_rad=psi,
                    psi_rate_rad_s=w.psi_rate[k - w.k0], psi_acc_rad_s2=w.psi_acc[k - w.k0])
        if wants is None or wants("ideal"):
            publish("ideal", t_s, pos_m=ideal)
        if wants is None or wants("control"):
            if callable(out):
                out = out()
            tgt = out.target
            publish("control", t_s, v_m_s2=tgt.position.v_m_s2, u=out.u,
                    omega_cmd_rad_s=out.omega_cmd_rad_s,
                    attitude_target_euler_rad=tgt.euler_ref_rad, thrust_n=tgt.position.u1_n)

    @property
    def dt_s(self) -> float:
        """Control period, s."""
        return self.controller.dt_s

    def period_of(self, t_us: int, t0_us: int) -> int:
        """The period k of a state stamped ``t_us`` [µs] when period 0 was stamped ``t0_us``
        (the vehicle's clock; the nearest period)."""
        return round((t_us - t0_us) * 1e-6 / self.dt_s)

    @property
    def periods_per_s(self) -> int:
        """Control periods in one simulated second (the control rate, rounded; at least 1):
        the cadence of once-a-second work such as progress and link status."""
        return max(1, round(1.0 / self.dt_s))


def build_control_side(mission: Mission, params: VehicleParams | None = None) -> ControlSide:
    """Reference on the control grid, controller from estimates, ideal loop."""
    p = params or vehicle_params(mission)
    cfg = controller_config(mission.controller)
    ctrl = FlatnessController(cfg, estimates(mission, p))
    n = round(mission.duration_s * cfg.rate_hz)
    reference = build_reference(mission)
    pos0 = reference.sample(np.zeros(1)).pos_m[0]
    ideal = IdealResponse(ctrl.gains, ctrl.dt_s, as_vec3(pos0.tolist()))
    return ControlSide(mission, cfg, ctrl, ideal, reference, n)


def control_step(side: ControlSide, k: int, meas_pos_m: Vec3, meas_vel_m_s: Vec3,
                 meas_euler_rad: Vec3, meas_omega_rad_s: Vec3,
                 answer: Callable[[Sequence[float]], object] | None = None
                 ) -> tuple[ControlOutput, tuple[float, ...], Vec3]:
    """Control period k, full loop: controller output, reference row (x, y, z, ψ), ideal.
    ``answer``, if given, gets the four rotor commands [rad/s] as soon as they are known,
    before the output's objects are built (the lockstep's critical path ends there)."""
    pos, vel, acc, psi = side.rows[k]
    ctrl = side.controller
    r = ctrl.period(pos, vel, acc, psi, meas_pos_m, meas_vel_m_s, meas_euler_rad,
                    meas_omega_rad_s)
    if r is None:  # not compiled
        out = ctrl.update(pos, vel, acc, psi, meas_pos_m, meas_vel_m_s, meas_euler_rad,
                          meas_omega_rad_s)
        if answer is not None:
            answer(out.omega_cmd_rad_s)
    else:
        if answer is not None:
            answer(r[R_OMEGA_CMD:R_OMEGA_CMD + 4])
        out = control_output(r, psi)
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
    return _row(t_s, y[0:3], y[3:6], euler_rad, y[10:13], y[13:17], ref, ideal, out)


def log_row_of_state(t_s: float, truth: StateSample, ref: tuple[float, ...], ideal: Vec3,
                     out: ControlOutput) -> tuple[float, ...]:
    """``log_row`` of a true state in the paper's frames (NWU/FLU; an offboard's truth,
    whose rotor speeds are not known: NaN), its Euler angles ZYX [rad] from its quaternion."""
    return _row(t_s, truth.pos_m, truth.vel_m_s, quat_to_euler(truth.quat_wxyz),
                truth.omega_body_rad_s, NAN4, ref, ideal, out)


def log_row_of_result(t_s: float, truth: StateSample, ref: tuple[float, ...], ideal: Vec3,
                      r: tuple[float, ...]) -> tuple[float, ...]:
    """``log_row_of_state`` of the period whose controller gave the ``flatness_period``
    result ``r`` (``control_output(r, ·)``'s values, read from ``r`` where it holds them)."""
    return _log_row(t_s, truth.pos_m, truth.vel_m_s, quat_to_euler(truth.quat_wxyz),
                    truth.omega_body_rad_s, ref, ideal, r[R_ATTITUDE_REF], r[R_V], r[R_U4],
                    NAN4, r[R_OMEGA_CMD4])


def _row(t_s: float, pos_m: Vec, vel_m_s: Vec, euler_rad: Vec3, omega_rad_s: Vec,
         rotor_rad_s: Vec, ref: tuple[float, ...],
         ideal: Vec3, out: ControlOutput) -> tuple[float, ...]:
    """The row of a true state's groups and the period's controller output."""
    tgt = out.target
    return _log_row(t_s, pos_m, vel_m_s, euler_rad, omega_rad_s, ref, ideal,
                    tgt.euler_ref_rad[:2], tgt.position.v_m_s2, out.u, rotor_rad_s,
                    out.omega_cmd_rad_s)
