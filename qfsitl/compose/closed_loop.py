"""The closed loop of ``qfsitl simulate``: Fig. 1 in one process, deterministic for a seed.

Per control period k (t_k = k/rate): sensors sample the vehicle, the controller computes rotor
commands, the vehicle holds them for ``physics_rate/rate`` RK4 steps.

The loop is compiled (``fly_periods``): it calls the blocks' own kernels — the sensors'
noise (``sim_vehicle.sensors.noisy_state``), one controller period
(``qfsitl.control.controller.flatness_period``), the vehicle's RK4 (``dynamics.advance``) —
and writes the run log into an array laid out as ``COLUMNS``; the reference and the ideal
response come from the control side a window at a time. A mission with
``controller.attitude_feedforward`` runs the same periods through ``blocks.control_step`` in
Python (its feedforward is not compiled).

The run is flown in blocks of ``BLOCK_PERIODS`` (``fly``): each block's rows go to a sink
(``qfsitl simulate`` streams them to its files) and the block's arrays are used again, so a
long flight holds no more than a short one. The blocks are the same compiled calls on the
same numbers as one whole-run array: the rows are equal, bit for bit, however it is cut.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from qfsitl.analysis.metrics import compute_metrics
from qfsitl.analysis.timeseries import COLUMNS, LOG_OFFSETS, columns_of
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
BLOCK_PERIODS = 25_000  # periods per block of the run log (100 s at 250 Hz: 7.4 MB)

#: Where the blocks of rows go (n × len(COLUMNS); the array is reused after the call).
Sink = Callable[[np.ndarray], None]


@dataclass
class RunResult:
    """Columns of the run log and its metrics."""

    columns: dict[str, np.ndarray]
    metrics: dict[str, Any]


@kernel(nogil=True)  # touches its arguments only: a RunLog thread works meanwhile
def fly_periods(k0, k1, base, log, noise, ref_pos, ref_vel, ref_acc, ref_psi,  # noqa: ANN001, ANN201
                ideal, law, integ, dt_s, kp_att, kd_att, b, bl, d, w2_min, w2_max,  # noqa: ANN001
                y, cmd, accel, p, wind, lo, hi, dt_phys_s, steps0, n_sub):  # noqa: ANN001
    """Periods k0..k1-1 of a block starting at period ``base``: rows ``log[k - base]``
    from reference and ideal rows ``[k - base]``, noise row ``noise[k - k0]``; the vehicle arrays
    (``Vehicle.arrays``, at physics step ``steps0`` when period k0 begins) and the
    controller's integrators are stepped in place. Returns the last ground-contact flag."""
    touched = 0
    for k in range(k0, k1):
        euler = jit.quat_to_euler((y[6], y[7], y[8], y[9]))
        m_pos, m_vel, m_euler, m_omega = noisy_state_kernel(y, euler, noise[k - k0])
        j = k - base
        rp = (ref_pos[j, 0], ref_pos[j, 1], ref_pos[j, 2])
        r = flatness_period(law, integ, dt_s, kp_att, kd_att, b, bl, d, w2_min, w2_max,
                            rp, (ref_vel[j, 0], ref_vel[j, 1], ref_vel[j, 2]),
                            (ref_acc[j, 0], ref_acc[j, 1], ref_acc[j, 2]), ref_psi[j],
                            m_pos, m_vel, m_euler, m_omega)
        row = log[j]
        row[_T] = k * dt_s
        for i in range(3):
            row[_POS + i] = y[i]
            row[_VEL + i] = y[3 + i]
            row[_EUL + i] = euler[i]
            row[_OMEGA + i] = y[10 + i]
            row[_REF + i] = rp[i]
            row[_IDEAL + i] = ideal[j, i]
            row[_V + i] = r[_P + 3 + i]
        row[_REF + 3] = ref_psi[j]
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


#: The reference samples of a window (``ControlSide.window``): position [m], velocity [m/s],
#: acceleration [m/s²] (NWU) and yaw ψ [rad].
_Refs = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


class _CompiledLoop:
    """``fly_periods`` over all periods, ``PERIODS_PER_CALL`` at a time, into a block of
    ``BLOCK_PERIODS`` rows handed to the sink when full."""

    def __init__(self, side: setup.ControlSide, vehicle: Vehicle, n_sub: int) -> None:
        self.side, self.vehicle, self.n_sub = side, vehicle, n_sub
        self.log = np.empty((min(BLOCK_PERIODS, side.n_steps), len(COLUMNS)))
        self.ctrl = side.controller.kernel_args()
        self.refs, self.ideal = self._refs(0, 0)
        self._call(0, 0, 0)  # load the cached machine code (or compile it) before any timing
        phases.mark("simulate", "kernels")

    def _refs(self, k0: int, k1: int) -> tuple[_Refs, np.ndarray]:
        s, ideal = self.side.window(k0, k1)
        return ((np.ascontiguousarray(s.pos_m), np.ascontiguousarray(s.vel_m_s),
                 np.ascontiguousarray(s.acc_m_s2), np.ascontiguousarray(s.psi_rad)),
                np.ascontiguousarray(ideal))

    def _call(self, k0: int, k1: int, base: int) -> None:
        va, v = self.vehicle.arrays(), self.vehicle
        touched = fly_periods(k0, k1, base, self.log, v.noise_rows(k1 - k0), *self.refs,
                              self.ideal, *self.ctrl, va.y, va.cmd, va.accel, va.p, va.wind,
                              va.omega_min_rad_s, va.omega_max_rad_s, va.dt_s, va.steps,
                              self.n_sub)
        if k1 > k0:
            v.stepped((k1 - k0) * self.n_sub, touched != 0)

    def run(self, bar: Progress, sink: Sink) -> None:
        """Fly every period, block by block into ``sink``."""
        n = self.side.n_steps
        for base in range(0, n, BLOCK_PERIODS):
            end = min(base + BLOCK_PERIODS, n)
            self.refs, self.ideal = self._refs(base, end)
            for k0 in range(base, end, PERIODS_PER_CALL):
                self._call(k0, min(k0 + PERIODS_PER_CALL, end), base)
                bar.update(k0 * self.side.dt_s)
            sink(self.log[:end - base])


def _fly_python(side: setup.ControlSide, vehicle: Vehicle, n_sub: int, bar: Progress,
                sink: Sink) -> None:
    """All periods through ``blocks.control_step`` (the offboard's path), in blocks of rows
    into ``sink``."""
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
        if len(rows) == BLOCK_PERIODS or k == side.n_steps - 1:
            sink(np.asarray(rows, dtype=float).reshape(-1, len(COLUMNS)))
            rows.clear()


def run_extra(mission: Mission) -> dict[str, Any]:
    """The metrics.json fields that name a ``simulate`` run."""
    return {"mission": mission.name, "seed": mission.seed, "mode": "simulate"}


def fly(mission: Mission, sink: Sink, *, progress: bool = True, compiled: bool = True) -> float:
    """Fly the mission in one process, handing the run log to ``sink`` a block at a time
    (at most ``BLOCK_PERIODS`` rows; the array is reused after the call); the wall time of
    the flight, s, without the time spent in ``sink`` (writing files is not flying).
    ``compiled=False`` runs the periods through
    ``blocks.control_step`` instead (as the feedforward always does)."""
    vehicle = build_vehicle(mission)
    side = setup.build_control_side(mission, vehicle.params)
    n_sub = mission.physics_steps_per_control
    bar = Progress(mission.duration_s, f"simulate {mission.name}", enabled=progress)
    loop = _CompiledLoop(side, vehicle, n_sub) if compiled and not (
        side.config.attitude_feedforward) else None
    in_sink = [0.0]

    def timed_sink(rows: np.ndarray) -> None:
        t0 = time.perf_counter()
        sink(rows)
        in_sink[0] += time.perf_counter() - t0

    wall0 = time.perf_counter()
    if loop is not None:
        loop.run(bar, timed_sink)
    else:
        _fly_python(side, vehicle, n_sub, bar, timed_sink)
    wall = time.perf_counter() - wall0 - in_sink[0]
    bar.close()
    phases.mark("simulate", "flight")
    return wall


def simulate(mission: Mission, *, progress: bool = True, compiled: bool = True) -> RunResult:
    """Fly the mission in one process; returns the whole log and its metrics (``fly``
    held in memory: for the short flights of checks and campaigns)."""
    blocks: list[np.ndarray] = []
    wall = fly(mission, lambda rows: blocks.append(rows.copy()), progress=progress,
               compiled=compiled)
    log = np.concatenate(blocks) if blocks else np.zeros((0, len(COLUMNS)))
    cols = columns_of(log)
    metrics = compute_metrics(cols, wall_time_s=wall, extra=run_extra(mission))
    return RunResult(cols, metrics)
