"""The closed loop of ``qfsitl simulate``: Fig. 1 in one process, deterministic for a seed.

Per control period k (t_k = k/rate): sensors sample the vehicle, the controller computes rotor
commands, the vehicle holds them for ``physics_rate/rate`` RK4 steps.

The loop is compiled (``_fly``): it calls the blocks' own kernels — the sensors' noise
(``sim_vehicle.sensors.noisy_state``), one controller period
(``qfsitl.control.controller.flatness_period``), the vehicle's RK4 (``dynamics.advance``) —
and writes the run log into an array laid out as ``COLUMNS``; the ideal response comes
precomputed with the control side. A mission with ``controller.attitude_feedforward`` runs
the same periods through ``blocks.control_step`` in Python (its feedforward is not compiled).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from qfsitl.analysis.metrics import compute_metrics
from qfsitl.analysis.timeseries import COLUMNS, LOG_OFFSETS, rows_to_columns
from qfsitl.compose import blocks as setup
from qfsitl.compose.vehicle import build_vehicle
from qfsitl.control.controller import R_OMEGA_CMD, R_POSITION, R_U, flatness_period
from qfsitl.math import jit
from qfsitl.math.jit import kernel
from qfsitl.math.rotations import quat_to_euler
from qfsitl.mission import Mission
from qfsitl.runtime import phases
from qfsitl.runtime.progress import Progress
from sim_vehicle import dynamics
from sim_vehicle.sensors import noisy_state_kernel
from sim_vehicle.vehicle import Vehicle

# the run log's column groups, as the compiled loop writes them
_T, _POS, _VEL, _EUL, _OMEGA = (LOG_OFFSETS[g] for g in
                                ("t_s", "pos_m", "vel_m_s", "euler_rad", "omega_body_rad_s"))
_REF, _IDEAL, _ATT, _V, _U = (LOG_OFFSETS[g] for g in
                              ("reference", "ideal_m", "attitude_ref_rad", "v_m_s2", "u"))
_ROTOR, _CMD = LOG_OFFSETS["rotor_rad_s"], LOG_OFFSETS["rotor_cmd_rad_s"]
_C, _RU, _P = R_OMEGA_CMD, R_U, R_POSITION

PERIODS_PER_CALL = 250  # periods per compiled call (the progress bar moves in between)


@dataclass
class RunResult:
    """Columns of the run log and its metrics."""

    columns: dict[str, np.ndarray]
    metrics: dict[str, Any]


@kernel
def _fly(k0, k1, log, noise, ref_pos, ref_vel, ref_acc, ref_psi, ideal,  # noqa: ANN001
         law, integ, dt_s, kp_att, kd_att, b, bl, d, w2_min, w2_max,  # noqa: ANN001
         y, cmd, accel, p, wind, lo, hi, dt_phys_s, steps0, n_sub):  # noqa: ANN001
    """Periods k0..k1-1: rows ``log[k]``, noise row ``noise[k - k0]``; the vehicle arrays
    (``Vehicle.arrays``, at physics step ``steps0`` when period k0 begins) and the
    controller's integrators are stepped in place. Returns the last ground-contact flag."""
    touched = 0
    for k in range(k0, k1):
        euler = jit.quat_to_euler((y[6], y[7], y[8], y[9]))
        m_pos, m_vel, m_euler, m_omega = noisy_state_kernel(y, euler, noise[k - k0])
        rp = (ref_pos[k, 0], ref_pos[k, 1], ref_pos[k, 2])
        r = flatness_period(law, integ, dt_s, kp_att, kd_att, b, bl, d, w2_min, w2_max,
                            rp, (ref_vel[k, 0], ref_vel[k, 1], ref_vel[k, 2]),
                            (ref_acc[k, 0], ref_acc[k, 1], ref_acc[k, 2]), ref_psi[k],
                            m_pos, m_vel, m_euler, m_omega)
        row = log[k]
        row[_T] = k * dt_s
        for i in range(3):
            row[_POS + i] = y[i]
            row[_VEL + i] = y[3 + i]
            row[_EUL + i] = euler[i]
            row[_OMEGA + i] = y[10 + i]
            row[_REF + i] = rp[i]
            row[_IDEAL + i] = ideal[k, i]
            row[_V + i] = r[_P + 3 + i]
        row[_REF + 3] = ref_psi[k]
        row[_ATT] = r[_P + 1]
        row[_ATT + 1] = r[_P + 2]
        for i in range(4):
            row[_U + i] = r[_RU + i]
            row[_ROTOR + i] = y[13 + i]
            row[_CMD + i] = r[_C + i]
        steps = steps0 + (k - k0) * n_sub
        touched = dynamics.advance(y, cmd, (r[_C], r[_C + 1], r[_C + 2], r[_C + 3]), lo, hi,
                                   accel, p, wind, steps * dt_phys_s, dt_phys_s, n_sub)
    return touched


class _CompiledLoop:
    """``_fly`` over all periods, ``PERIODS_PER_CALL`` at a time, into one log array."""

    def __init__(self, side: setup.ControlSide, vehicle: Vehicle, n_sub: int) -> None:
        s = side.samples
        self.side, self.vehicle, self.n_sub = side, vehicle, n_sub
        self.refs = (np.ascontiguousarray(s.pos_m), np.ascontiguousarray(s.vel_m_s),
                     np.ascontiguousarray(s.acc_m_s2), np.ascontiguousarray(s.psi_rad))
        self.log = np.empty((side.n_steps, len(COLUMNS)))
        self.ctrl = side.controller.kernel_args()
        self._call(0, 0)  # load the cached machine code (or compile it) before any timing
        phases.mark("simulate", "kernels")

    def _call(self, k0: int, k1: int) -> None:
        va, v = self.vehicle.arrays(), self.vehicle
        touched = _fly(k0, k1, self.log, v.noise_rows(k1 - k0), *self.refs, self.side.ideal_m,
                       *self.ctrl, va.y, va.cmd, va.accel, va.p, va.wind, va.omega_min_rad_s,
                       va.omega_max_rad_s, va.dt_s, va.steps, self.n_sub)
        if k1 > k0:
            v.stepped((k1 - k0) * self.n_sub, touched != 0)

    def run(self, bar: Progress) -> np.ndarray:
        """Fly every period; the run log (n_steps × len(COLUMNS))."""
        n = self.side.n_steps
        for k0 in range(0, n, PERIODS_PER_CALL):
            self._call(k0, min(k0 + PERIODS_PER_CALL, n))
            bar.update(k0 * self.side.dt_s)
        return self.log


def _fly_python(side: setup.ControlSide, vehicle: Vehicle, n_sub: int,
                bar: Progress) -> list[tuple[float, ...]]:
    """All periods through ``blocks.control_step`` (the offboard's path); the log rows."""
    dt = side.dt_s
    rows: list[tuple[float, ...]] = []
    append = rows.append
    step, row = setup.control_step, setup.log_row
    measure, advance = vehicle.measure, vehicle.advance
    for k in range(side.n_steps):
        y = vehicle.y
        m = measure(y)
        out, ref, ideal = step(side, k, m.pos_m, m.vel_m_s, m.euler_rad, m.omega_body_rad_s)
        append(row(k * dt, y, quat_to_euler((y[6], y[7], y[8], y[9])), ref, ideal, out))
        advance(out.omega_cmd_rad_s, n_sub)
        if k % PERIODS_PER_CALL == 0:
            bar.update(k * dt)
    return rows


def simulate(mission: Mission, *, progress: bool = True, compiled: bool = True) -> RunResult:
    """Fly the mission in one process; returns the log and metrics. ``compiled=False`` runs
    the periods through ``blocks.control_step`` instead (as the feedforward always does)."""
    vehicle = build_vehicle(mission)
    side = setup.build_control_side(mission, vehicle.params)
    n_sub = mission.physics_steps_per_control
    bar = Progress(mission.duration_s, f"simulate {mission.name}", enabled=progress)
    loop = _CompiledLoop(side, vehicle, n_sub) if compiled and not (
        side.config.attitude_feedforward) else None
    wall0 = time.perf_counter()
    if loop is not None:
        log = loop.run(bar)
        cols = {name: log[:, i] for i, name in enumerate(COLUMNS)}
    else:
        cols = rows_to_columns(_fly_python(side, vehicle, n_sub, bar))
    wall = time.perf_counter() - wall0
    bar.close()
    phases.mark("simulate", "flight")
    metrics = compute_metrics(cols, wall_time_s=wall,
                              extra={"mission": mission.name, "seed": mission.seed,
                                     "mode": "simulate"})
    phases.mark("simulate", "metrics")
    return RunResult(cols, metrics)
