"""The paper's Figs. 2-5 as acceptance tests of the in-process closed loop (``simulate``).

Tolerances: Fig. 2 as the issue states (RMS ≤ 2 %, max ≤ 8 % of the step); Fig. 5 from the
error equation of §V: with PD the altitude settles g(m/m̂ - 1)/kp below the reference. The
other tolerances are the ones ``qfsitl paper`` reports (``qfsitl.compose.paper``, where each
is explained).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from qfsitl.analysis.identify import fit_second_order
from qfsitl.compose.blocks import controller_config
from qfsitl.compose.closed_loop import simulate
from qfsitl.compose.identification import attitude_step_response
from qfsitl.compose.paper import (
    IDENTIFICATION_REL_TOL,
    INTEGRAL_OFFSET_TOL_M,
    NO_COMPENSATOR_FACTOR,
    OFFSET_REL_TOL,
    SCALING_TOL,
    STABLE_TILT_RAD,
    YAW_SETTLED_TOL_RAD,
)
from qfsitl.control.gains import position_gains
from qfsitl.mission import load_mission
from qfsitl.mission.schema import Controller
from tests.conftest import MISSIONS


def horizontal_rms(cols) -> float:
    return float(np.sqrt(np.mean((cols["x"] - cols["x_ideal"]) ** 2
                                 + (cols["y"] - cols["y_ideal"]) ** 2)))


@pytest.mark.parametrize("axis", ["x", "y", "z"])
def test_fig2_actual_follows_ideal(fly, axis):
    m = fly("steps").metrics["axes"][axis]
    assert m["amplitude_m"] == pytest.approx(1.0)
    assert m["rms_fraction"] <= 0.02
    assert m["max_fraction"] <= 0.08


def test_fig2_yaw_reaches_sixty_degrees(fly):
    cols = fly("steps").columns
    late = cols["t"] > 8.0
    assert np.allclose(cols["psi"][late & (cols["t"] < 10)], math.radians(60),
                       atol=YAW_SETTLED_TOL_RAD)


def test_fig2_without_yaw_compensator_is_ten_times_worse(fly):
    with_comp = horizontal_rms(fly("steps").columns)
    without = horizontal_rms(fly("steps_no_yaw_compensation").columns)
    assert without >= NO_COMPENSATOR_FACTOR * with_comp


def test_fig3_responses_scale_with_amplitude(fly):
    small, large = fly("steps_small").columns, fly("steps_large").columns
    assert np.array_equal(small["t"], large["t"])
    for axis, a_small, a_large in (("x", 0.5, 5.0), ("y", 0.5, 5.0), ("z", 0.5, 5.0)):
        ns = (small[axis] - small[axis][0]) / a_small
        nl = (large[axis] - large[axis][0]) / a_large
        assert np.max(np.abs(ns - nl)) <= SCALING_TOL, axis
    for name in ("steps_small", "steps_large"):
        for axis in "xyz":
            assert fly(name).metrics["axes"][axis]["max_fraction"] <= 0.08


#: The nominal attitude loop, 5 ms motors included, identifies within 5 % of its design
#: (tests/test_identification.py). What it misses, motor lag and the 250 Hz sampling, is of
#: first order in ωn·τ and ωn·T, both √3 larger in the loop of Fig. 4: 5 % · √3 ≈ 9 %.
FIG4_ATTITUDE_REL_TOL = IDENTIFICATION_REL_TOL * math.sqrt(3.0)


def test_fig4_inertia_overestimated_three_times(fly):
    metrics = fly("inertia_x3").metrics
    for axis in "xyz":
        assert metrics["axes"][axis]["rms_fraction"] <= 0.04
    cols = fly("inertia_x3").columns
    tilt = max(np.max(np.abs(cols["phi"])), np.max(np.abs(cols["theta"])))
    assert tilt < STABLE_TILT_RAD  # stable


def _slow_pole_hz(wn_hz: float, zeta: float) -> float:
    """The slower real pole of an overdamped second-order loop, ωn (ζ - √(ζ² - 1))."""
    return wn_hz * (zeta - math.sqrt(max(zeta * zeta - 1.0, 0.0)))


@pytest.mark.parametrize("axis, amplitude_rad", [(0, 0.1), (1, -0.1), (2, 0.02)])
def test_fig4_attitude_loop_is_the_one_the_x3_gains_predict(axis, amplitude_rad):
    """Gains designed for Ĵ = 3J act on J: Kp/J = 3 Kp/Ĵ and Kd/J = 3 Kd/Ĵ, so the real loop
    has ωn'² = 3 ωn² and 2ζ'ωn' = 3 · 2ζωn, i.e. ωn' = √3 ωn, ζ' = √3 ζ: from the paper's
    4.24 Hz / ζ 1 to 7.34 Hz / ζ 1.73, poles at 2.33 Hz and 23.1 Hz.

    The step response of so overdamped a loop is mostly its slow pole; the fast one lies
    near the motors' 32 Hz and the sampling, so along the curve of equal slow pole the fit
    is weakly determined. The slow pole is asserted on every axis, ωn and ζ on roll and
    pitch (yaw's fit lands at 8.1 Hz / ζ 1.90 on that curve: slow pole 2.31 Hz)."""
    mission = load_mission(MISSIONS / "inertia_x3.yaml")
    scale = mission.controller.estimates.inertia_scale
    assert scale == 3.0
    design = mission.controller.attitude
    predicted_hz = design.natural_frequency_hz * math.sqrt(scale)
    predicted_zeta = design.damping * math.sqrt(scale)
    t, y = attitude_step_response(mission, axis, amplitude_rad)
    wn_hz, zeta = fit_second_order(t, y, 0.0, amplitude_rad,
                                   guess=(design.natural_frequency_hz, design.damping))
    assert _slow_pole_hz(wn_hz, zeta) == pytest.approx(
        _slow_pole_hz(predicted_hz, predicted_zeta), rel=FIG4_ATTITUDE_REL_TOL)
    if axis < 2:
        assert wn_hz == pytest.approx(predicted_hz, rel=FIG4_ATTITUDE_REL_TOL)
        assert zeta == pytest.approx(predicted_zeta, rel=FIG4_ATTITUDE_REL_TOL)


def test_fig5_pd_offset_matches_the_error_equation(fly):
    mission = load_mission(MISSIONS / "mass_low_pd.yaml")
    scale = mission.controller.estimates.mass_scale  # m̂ = scale · m
    kp = position_gains(controller_config(Controller()).position, integral=False).kp
    expected = 9.81 * (1.0 / scale - 1.0) / kp  # g (m/m̂ - 1) / kp ≈ 0.85 m
    assert expected == pytest.approx(0.85, abs=0.01)
    sse = fly("mass_low_pd").metrics["axes"]["z"]["steady_state_error_m"]
    assert sse == pytest.approx(expected, rel=OFFSET_REL_TOL)


def test_fig5_integral_removes_the_offset(fly):
    sse = fly("mass_low_pid").metrics["axes"]["z"]["steady_state_error_m"]
    assert abs(sse) <= INTEGRAL_OFFSET_TOL_M


def test_smooth_trajectory_is_tracked_with_feedforward(fly):
    metrics = fly("figure8").metrics
    for axis in "xyz":
        assert metrics["axes"][axis]["amplitude_m"] > 0.5
        assert metrics["axes"][axis]["rms_fraction"] <= 0.02
    assert metrics["yaw"]["max_rad"] < math.radians(5)


def test_same_seed_same_run_other_seed_other_noise():
    mission = load_mission(MISSIONS / "mass_low_pid.yaml").model_copy(update={"duration_s": 5.0})
    a = simulate(mission, progress=False).columns
    b = simulate(mission, progress=False).columns
    c = simulate(mission.model_copy(update={"seed": 99}), progress=False).columns
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert not np.array_equal(a["x"], c["x"])
