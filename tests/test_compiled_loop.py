"""The compiled control period and closed loop (issue 11): one implementation, compiled.

The blocks of Fig. 1 run as numba kernels in ``simulate``'s compiled loop, one dispatch per
period in the offboard's path (``blocks.control_step``), and as plain Python under
``NUMBA_DISABLE_JIT=1``: all three must give the same run to 1e-9 (in practice bit for bit:
IEEE arithmetic, no fast-math).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numba.core.registry import CPUDispatcher

from qfsitl.compose import batch, closed_loop
from qfsitl.compose import blocks as setup
from qfsitl.compose.closed_loop import simulate
from qfsitl.compose.vehicle import build_vehicle
from qfsitl.mission import Mission, load_mission
from tests.conftest import MISSIONS, ROOT

TOL = 1e-9
SHORT_S = 14.0  # the yaw step (2 s) and the first x step (10 s) with its transient

PLAIN = """
import sys, numba, numpy as np
from qfsitl.compose import closed_loop
from qfsitl.mission import load_mission
assert numba.config.DISABLE_JIT and not hasattr(closed_loop.fly_periods, "py_func")
m = load_mission(sys.argv[1])
m = m.model_copy(update={"duration_s": float(sys.argv[2])})
np.savez(sys.argv[3], **closed_loop.simulate(m, progress=False).columns)
"""


def _short(name: str) -> Mission:
    m = load_mission(MISSIONS / f"{name}.yaml")
    return m.model_copy(update={"duration_s": SHORT_S})


def _max_diff(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> float:
    assert a.keys() == b.keys()
    return max(float(np.max(np.abs(a[c] - b[c]))) for c in a)


def test_the_loop_and_blocks_are_compiled():
    assert isinstance(closed_loop.fly_periods, CPUDispatcher)
    assert isinstance(batch._fly_runs, CPUDispatcher)  # a campaign's batch
    from qfsitl.control import controller, ideal, mixer, position
    for fn in (controller.flatness_period, position.position_law, mixer.mix,
               ideal.ideal_trajectory):
        assert isinstance(fn, CPUDispatcher), fn


def test_a_kernel_cache_goes_stale_with_its_callees_files():
    """numba stamps a cache with the kernel's own file only; ours carry every kernel file,
    so an edited mixer or position loop is not served from the simulate loop's old cache."""
    for compiled in (closed_loop.fly_periods, batch._fly_runs):
        stamp = compiled._cache._cache_file._source_stamp
        files = {path for path, _, _ in stamp}
        for f in ("qfsitl/control/mixer.py", "qfsitl/control/position.py",
                  "qfsitl/math/rotations.py", "sim_vehicle/dynamics.py",
                  "sim_vehicle/sensors.py", "qfsitl/compose/closed_loop.py"):
            assert f in files, (compiled, f)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["steps", "mass_low_pid"])
def test_compiled_equals_plain_python(tmp_path: Path, name: str):
    """The same mission with NUMBA_DISABLE_JIT=1 in a subprocess (the kernels as Python)."""
    out = tmp_path / "plain.npz"
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    subprocess.run([sys.executable, "-c", PLAIN, str(MISSIONS / f"{name}.yaml"), str(SHORT_S),
                    str(out)], cwd=ROOT, env=env, check=True, timeout=900)
    plain = dict(np.load(out))
    compiled = simulate(_short(name), progress=False).columns
    assert len(compiled["t"]) == round(SHORT_S * _short(name).controller.rate_hz)
    assert max(np.ptp(compiled[a]) for a in "xyz") > 0.5  # a step was flown, not a hover
    assert _max_diff(compiled, plain) <= TOL


@pytest.mark.parametrize("name", ["steps", "mass_low_pid"])
def test_compiled_loop_equals_the_per_period_path(name: str):
    """simulate's compiled loop against the periods through ``blocks.control_step`` (what the
    offboard runs), sensor noise and integrators included."""
    fast = simulate(_short(name), progress=False).columns
    slow = simulate(_short(name), progress=False, compiled=False).columns
    assert _max_diff(fast, slow) <= TOL


def test_feedforward_runs_the_python_periods():
    """The attitude feedforward is not compiled: simulate runs it through control_step."""
    m = _short("steps")
    m = m.model_copy(update={"controller": m.controller.model_copy(
        update={"attitude_feedforward": True})})
    on = simulate(m, progress=False).columns
    assert _max_diff(on, simulate(m, progress=False, compiled=False).columns) == 0.0
    off = simulate(_short("steps"), progress=False).columns
    assert _max_diff(on, off) > 1e-4  # the feedforward changes the flight


def test_ideal_response_is_computed_once_per_run():
    m = _short("steps")
    side = setup.build_control_side(m, build_vehicle(m).params)
    s = side.samples
    stepped = []
    for k in range(side.n_steps):
        stepped.append(side.ideal.pos_m)
        side.ideal.step(tuple(s.pos_m[k]), tuple(s.vel_m_s[k]), tuple(s.acc_m_s2[k]))
    assert side.ideal_m.shape == (side.n_steps, 3)
    assert np.max(np.abs(side.ideal_m - np.array(stepped))) <= TOL
    assert np.ptp(side.ideal_m[:, 0]) > 0.5


def test_noise_rows_continue_the_measurement_stream():
    m = load_mission(MISSIONS / "steps.yaml")
    a, b = build_vehicle(m), build_vehicle(m)
    y = a.y
    drawn = [a.measure(y) for _ in range(5000)]  # crosses a refill of the noise block
    rows = b.noise_rows(5000)
    expected = np.array([(*d.pos_m, *d.vel_m_s, *d.euler_rad, *d.omega_body_rad_s)
                         for d in drawn])
    truth = b.measure_truth(y)
    base = np.array([*truth.pos_m, *truth.vel_m_s, *truth.euler_rad, *truth.omega_body_rad_s])
    assert np.array_equal(expected, base + rows)
    assert np.std(rows[:, 0]) == pytest.approx(m.sensors.position_std_m, rel=0.05)
