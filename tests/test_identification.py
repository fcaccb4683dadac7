"""The loops realise the designed poles (§V): attitude 4.24 Hz / ζ 1, position 0.27 Hz / ζ 0.86.

Each loop is excited by a step and identified as a second-order system (least-squares fit of
the standard step response); the fit must land within 5 % of the design.
"""

from __future__ import annotations

import numpy as np
import pytest

from qfsitl.analysis.identify import (
    fit_second_order,
    fit_second_order_to_input,
    second_order_response,
    second_order_response_lsim,
    unit_step_response,
)
from qfsitl.compose.identification import identify_attitude_loop
from qfsitl.mission import load_mission
from sim_vehicle.params import VehicleParams
from tests.conftest import MISSIONS


def test_fit_recovers_a_known_system():
    for wn_hz, z in ((0.27, 0.86), (4.24, 1.0), (1.0, 1.4)):
        t = np.linspace(0.0, 3.0 / wn_hz, 600)
        y = 2.0 + 0.5 * unit_step_response(t, 2 * np.pi * wn_hz, z)
        f, zz = fit_second_order(t, y, 2.0, 0.5, guess=(wn_hz * 0.7, 0.7))
        assert f == pytest.approx(wn_hz, rel=1e-3) and zz == pytest.approx(z, rel=1e-3)


STEPS = load_mission(MISSIONS / "steps.yaml")


@pytest.mark.parametrize("axis,amp", [(0, 0.1), (1, -0.1), (2, 0.02)])
def test_attitude_loop_identifies_as_designed(axis, amp):
    # default motors (5 ms lag) included
    wn_hz, zeta = identify_attitude_loop(STEPS, axis, amp, params=VehicleParams.default())
    assert wn_hz == pytest.approx(4.24, rel=0.05)
    assert zeta == pytest.approx(1.0, rel=0.05)


def test_attitude_loop_with_ideal_motors_is_the_design_to_one_percent():
    # the gains are placed on the sampled linearized model, so without motor lag the
    # nonlinear loop at 250 Hz must realise the design almost exactly
    ideal_motors = VehicleParams.default().replace(motor_time_constant_s=0.0)
    wn_hz, zeta = identify_attitude_loop(STEPS, 0, 0.05, params=ideal_motors)
    assert wn_hz == pytest.approx(4.24, rel=0.01)
    assert zeta == pytest.approx(1.0, rel=0.01)


@pytest.mark.parametrize("axis,t0,y0", [("x", 10.0, 0.0), ("y", 18.0, 0.0), ("z", 26.0, 1.0)])
def test_position_loop_identifies_as_designed(fly, axis, t0, y0):
    cols = fly("steps").columns
    sel = (cols["t"] >= t0) & (cols["t"] < t0 + 8.0)
    wn_hz, zeta = fit_second_order(cols["t"][sel] - t0, cols[axis][sel], y0, 1.0,
                                   guess=(0.3, 0.7))
    assert wn_hz == pytest.approx(0.27, rel=0.05)
    assert zeta == pytest.approx(0.86, rel=0.05)


def test_fit_to_input_recovers_a_known_loop_from_any_excitation():
    t = np.arange(0.0, 40.0, 0.004)
    u = 1.0 + (t > 5) - 0.5 * (t > 12) + 0.3 * np.sin(0.7 * t) * (t > 20)
    y = second_order_response(t, u, 2 * np.pi * 0.27, 0.86)
    f, z = fit_second_order_to_input(t, u, y, guess=(0.2, 0.6))
    assert f == pytest.approx(0.27, rel=1e-3) and z == pytest.approx(0.86, rel=1e-3)
    # the step response it generalises
    step = second_order_response(t, (t > 0).astype(float), 2 * np.pi * 0.27, 0.86)
    assert np.allclose(step[1:], unit_step_response(t[1:] - t[1], 2 * np.pi * 0.27, 0.86),
                       atol=2e-3)


@pytest.mark.parametrize("dt_s", [0.004, 0.001])
@pytest.mark.parametrize("hz, zeta", [(0.27, 0.86), (1e-3, 0.05), (1e-3, 1.0), (1e-3, 5.0),
                                       (3.9, 0.91), (60.0, 0.05), (1e3, 5.0), (1e3, 0.05)])
def test_the_filtered_response_is_lsims_over_the_fits_bounds(hz, zeta, dt_s):
    """The fit's fast response (``lfilter`` of the discretised loop) against its definition
    (SciPy's ``lsim``, the input held), on a flight-like reference (steps and a sine, offset
    from zero) sampled at the logs' 250 Hz and at 1 kHz, over the fit's bounds (ωn 1e-3 to
    1e3 Hz, ζ 0.05 to 5, critical damping included). The filter's coefficients are rounded
    near z = 1: an error of about eps / (ωn·dt)² of the response's range (10× allowed)."""
    t = 3.0 + np.arange(0.0, 60.0, dt_s)
    u = 1.5 + (t > 8) - 0.5 * (t > 15) + 0.3 * np.sin(0.7 * t) * (t > 23)
    wn = 2 * np.pi * hz
    fast = second_order_response(t, u, wn, zeta)
    ref = second_order_response_lsim(t, u, wn, zeta)
    bound = max(1e-9, 10 * np.finfo(float).eps / (wn * dt_s) ** 2)
    assert np.max(np.abs(fast - ref)) <= bound * np.ptp(ref)


def test_the_filtered_response_refuses_uneven_samples_as_lsim_does():
    t = np.cumsum(np.full(100, 0.004)) * np.linspace(1.0, 1.1, 100)
    u = np.ones(100)
    for response in (second_order_response, second_order_response_lsim):
        with pytest.raises(ValueError):
            response(t, u, 2 * np.pi, 0.9)
