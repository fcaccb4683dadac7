"""Benchmark of the in-process closed loop (``qfsitl simulate``) on missions/steps.yaml.

Prints, side by side in one run, compiled (numba) against the same code as plain Python
(``NUMBA_DISABLE_JIT=1``, measured in a child process of this one), with their ratio:
- simulate's real-time factor (simulated seconds per wall second; target >= 800x);
- one control period of Fig. 1 (``flatness_period``: position loop, attitude PD, mixer)
  called from compiled code, as simulate's loop calls it;
- one period of simulate's loop (sensors, controller, log row, 4 RK4 steps);
- one period through ``blocks.control_step`` from Python (what the offboard pays, one
  dispatch into the compiled period);
- one physics step (RK4 of the 17-state model).
Absolute figures depend on the machine's load; the ratios much less. Nothing here fails on
time.

Run: .venv/bin/python bench/closed_loop.py [--smoke]
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from qfsitl.compose import blocks as setup
from qfsitl.compose.closed_loop import build_vehicle, simulate
from qfsitl.control.controller import flatness_period
from qfsitl.math.jit import kernel
from qfsitl.mission import load_mission
from sim_vehicle import dynamics
from sim_vehicle.wind import NO_WIND

ROOT = Path(__file__).resolve().parents[1]
TARGET_RTF = 800.0
PLAIN_FLAG = "--plain-json"
SMOKE_FLAG = "--smoke"  # tiny size (1 s of plain Python, fewer calls): checks the bench runs
SMOKE = SMOKE_FLAG in sys.argv


def best_of(n: int, fn) -> float:
    """Smallest wall time of n calls, s."""
    best = float("inf")
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


@kernel
def _periods(n, law, integ, dt_s, kp, kd, b, bl, d, w2_min, w2_max, ref, psi, meas):
    """``n`` controller periods on a fixed reference row and measurement (compiled caller)."""
    acc = 0.0
    for _ in range(n):
        r = flatness_period(law, integ, dt_s, kp, kd, b, bl, d, w2_min, w2_max, ref[0],
                            ref[1], ref[2], psi, meas[0], meas[1], meas[2], meas[3])
        acc += r[0]
    return acc


def measure(plain: bool) -> dict[str, float]:
    """The figures of this process (compiled, or plain Python when numba's JIT is off)."""
    mission = load_mission(ROOT / "missions" / "steps.yaml")
    if plain:  # plain Python is ~100x slower: fly the first 10 s
        mission = mission.model_copy(update={"duration_s": 1.0 if SMOKE else 10.0})
    simulate(mission, progress=False)  # warm up (numba cache, imports)
    runs, cpu_s = [], []
    for _ in range(1 if plain else 3):
        c0 = time.process_time()
        runs.append(simulate(mission, progress=False).metrics)
        cpu_s.append(time.process_time() - c0)
    rtf = max(r["real_time_factor"] for r in runs)
    rtf_cpu = mission.duration_s / min(cpu_s)
    periods = round(mission.duration_s * mission.controller.rate_hz)
    loop_s = min(r["wall_time_s"] for r in runs) / periods

    vehicle = build_vehicle(mission)
    y = np.array(vehicle.y)
    pv = dynamics.param_vector(vehicle.params)
    cmd = np.full(4, vehicle.params.hover_omega_rad_s)
    n = 200 if plain or SMOKE else 10_000
    t_phys = best_of(3, lambda: dynamics.rk4_steps(y, cmd, pv, NO_WIND, 0.0, 1e-3, n)) / n

    side = setup.build_control_side(mission, vehicle.params)
    m = vehicle.measure()
    meas = (m.pos_m, m.vel_m_s, m.euler_rad, m.omega_body_rad_s)
    pos, vel, acc, psi = side.rows[side.n_steps // 3]
    args = side.controller.kernel_args()
    n_ctrl = 2_000 if plain or SMOKE else 200_000
    _periods(1, *args, (pos, vel, acc), psi, meas)
    t_ctrl = best_of(3, lambda: _periods(n_ctrl, *args, (pos, vel, acc), psi, meas)) / n_ctrl

    k_max = side.n_steps

    def control_steps() -> None:
        side.controller.reset()
        for k in range(k_max):
            setup.control_step(side, k, *meas)

    t_step = best_of(3, control_steps) / k_max
    return {"rtf": rtf, "rtf_cpu": rtf_cpu, "loop_us": loop_s * 1e6, "control_us": t_ctrl * 1e6,
            "control_step_us": t_step * 1e6, "physics_us": t_phys * 1e6}


def main() -> None:
    if PLAIN_FLAG in sys.argv:
        print(json.dumps(measure(plain=True)))
        return
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    child = subprocess.run([sys.executable, __file__, PLAIN_FLAG, *sys.argv[1:]], env=env,
                           check=True,
                           capture_output=True, text=True, timeout=1800)
    plain = json.loads(child.stdout.strip().splitlines()[-1])
    fast = measure(plain=False)
    rows = [
        ("simulate steps.yaml, x real time", "rtf", True),
        ("  the same per CPU second of the process", "rtf_cpu", True),
        ("control period (flatness_period), us", "control_us", False),
        ("simulate period, all of it, us", "loop_us", False),
        ("control_step from Python (offboard), us", "control_step_us", False),
        ("physics step (RK4), us", "physics_us", False),
    ]
    print(f"{'':42s} {'compiled':>10s} {'plain Python':>13s} {'ratio':>8s}")
    for label, key, higher_better in rows:
        f, p = fast[key], plain[key]
        ratio = f / p if higher_better else p / f
        print(f"{label:42s} {f:10.2f} {p:13.2f} {ratio:7.1f}x")
    print(f"simulate: {fast['rtf']:.0f}x real time ({fast['rtf_cpu']:.0f}x per CPU second: "
          f"the wall figure drops when other processes take the CPUs), target "
          f"{TARGET_RTF:.0f}x; plain Python figures from a child process with "
          "NUMBA_DISABLE_JIT=1 (simulate on the first 10 s)")


if __name__ == "__main__":
    main()
