"""Benchmark of the in-process closed loop (``qfsitl simulate``) on missions/steps.yaml.

Prints, side by side in one run:
- simulated seconds per wall second of the full loop (1 kHz physics, 250 Hz control);
- the cost of one physics step (RK4 of the 17-state model) compiled by numba and, for
  comparison, the same kernel run as plain Python;
- the cost of one control period (sensors + controller + ideal loop + log row).
Target: >= 100x real time on one core. Nothing here fails on time.

Run: .venv/bin/python bench/closed_loop.py
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from qfsitl.compose import blocks as setup
from qfsitl.compose.closed_loop import build_vehicle, simulate
from qfsitl.mission import load_mission
from sim_vehicle import dynamics
from sim_vehicle.wind import NO_WIND

ROOT = Path(__file__).resolve().parents[1]
TARGET_RTF = 100.0


def best_of(n: int, fn) -> float:
    """Smallest wall time of n calls, s."""
    best = float("inf")
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    mission = load_mission(ROOT / "missions" / "steps.yaml")
    simulate(mission, progress=False)  # warm up (numba cache, imports)
    rtfs = [simulate(mission, progress=False).metrics["real_time_factor"] for _ in range(3)]
    rtf = max(rtfs)

    vehicle = build_vehicle(mission)
    y = np.array(vehicle.y)
    pv = dynamics.param_vector(vehicle.params)
    cmd = np.full(4, vehicle.params.hover_omega_rad_s)
    n = 10_000
    t_numba = best_of(5, lambda: dynamics.rk4_steps(y, cmd, pv, NO_WIND, 0.0, 1e-3, n)) / n
    n_py = 200
    t_python = best_of(3, lambda: dynamics.rk4_steps.py_func(
        y, cmd, pv, NO_WIND, 0.0, 1e-3, n_py)) / n_py

    side = setup.build_control_side(mission, vehicle.params)
    m = vehicle.measure()
    yl = vehicle.y
    k_max = side.n_steps

    def control_periods() -> None:
        side.controller.reset()
        for k in range(k_max):
            out, ref, ideal = setup.control_step(side, k, m.pos_m, m.vel_m_s, m.euler_rad,
                                                 m.omega_body_rad_s)
            setup.log_row(0.0, yl, m.euler_rad, ref, ideal, out)
            vehicle.measure()

    t_control = best_of(3, control_periods) / k_max
    sub = mission.physics_steps_per_control
    rate = mission.controller.rate_hz
    print(f"closed loop, {mission.name}: {rtf:8.1f}x real time  (target {TARGET_RTF:.0f}x: "
          f"{rtf / TARGET_RTF:.2f} of it; runs {', '.join(f'{r:.0f}' for r in rtfs)})")
    print(f"physics step, numba      : {t_numba * 1e6:8.2f} us")
    print(f"physics step, plain Python: {t_python * 1e6:8.2f} us  "
          f"(numba is {t_python / t_numba:.0f}x faster)")
    print(f"control period (sensors + controller + ideal + log): {t_control * 1e6:8.2f} us")
    per_sim_s = rate * (t_control + sub * t_numba)
    print(f"budget per simulated second: control {rate * t_control * 1e3:.2f} ms + physics "
          f"{rate * sub * t_numba * 1e3:.2f} ms = {per_sim_s * 1e3:.2f} ms "
          f"(-> {1 / per_sim_s:.0f}x without loop overhead)")


if __name__ == "__main__":
    main()
