"""The closed loop of ``qfsitl simulate``: Fig. 1 in one process, deterministic for a seed.

Per control period k (t_k = k/rate): sensors sample the vehicle, the controller computes rotor
commands, the vehicle holds them for ``physics_rate/rate`` RK4 steps.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from qfsitl.analysis.metrics import compute_metrics
from qfsitl.analysis.timeseries import rows_to_columns
from qfsitl.compose import blocks as setup
from qfsitl.compose.vehicle import build_vehicle
from qfsitl.math.rotations import quat_to_euler
from qfsitl.mission import Mission
from qfsitl.runtime.progress import Progress


@dataclass
class RunResult:
    """Columns of the run log and its metrics."""

    columns: dict[str, np.ndarray]
    metrics: dict[str, Any]


def simulate(mission: Mission, *, progress: bool = True) -> RunResult:
    """Fly the mission in one process; returns the log and metrics."""
    vehicle = build_vehicle(mission)
    side = setup.build_control_side(mission, vehicle.params)
    n_sub = mission.physics_steps_per_control
    dt = side.dt_s
    bar = Progress(mission.duration_s, f"simulate {mission.name}", enabled=progress)
    rows: list[tuple[float, ...]] = []
    append = rows.append
    step, row = setup.control_step, setup.log_row
    measure, advance = vehicle.measure, vehicle.advance
    wall0 = time.perf_counter()
    for k in range(side.n_steps):
        y = vehicle.y
        m = measure(y)
        out, ref, ideal = step(side, k, m.pos_m, m.vel_m_s, m.euler_rad, m.omega_body_rad_s)
        append(row(k * dt, y, quat_to_euler((y[6], y[7], y[8], y[9])), ref, ideal, out))
        advance(out.omega_cmd_rad_s, n_sub)
        if k % 250 == 0:
            bar.update(k * dt)
    wall = time.perf_counter() - wall0
    bar.close()
    cols = rows_to_columns(rows)
    metrics = compute_metrics(cols, wall_time_s=wall,
                              extra={"mission": mission.name, "seed": mission.seed,
                                     "mode": "simulate"})
    return RunResult(cols, metrics)
