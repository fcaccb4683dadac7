"""The loops realise the designed poles (§V): attitude 4.24 Hz / ζ 1, position 0.27 Hz / ζ 0.86.

Each loop is excited by a step and identified as a second-order system (least-squares fit of
the standard step response); the fit must land within 5 % of the design.
"""

from __future__ import annotations

import numpy as np
import pytest

from qfsitl.analysis.identify import fit_second_order, unit_step_response
from qfsitl.compose.blocks import controller_config, nominal_estimates
from qfsitl.control.controller import FlatnessController
from qfsitl.control.estimates import Estimates
from qfsitl.math.rotations import euler_to_quat
from qfsitl.mission.schema import Controller
from sim_vehicle.params import VehicleParams
from sim_vehicle.sensors import NO_NOISE
from sim_vehicle.vehicle import Vehicle


def test_fit_recovers_a_known_system():
    for wn_hz, z in ((0.27, 0.86), (4.24, 1.0), (1.0, 1.4)):
        t = np.linspace(0.0, 3.0 / wn_hz, 600)
        y = 2.0 + 0.5 * unit_step_response(t, 2 * np.pi * wn_hz, z)
        f, zz = fit_second_order(t, y, 2.0, 0.5, guess=(wn_hz * 0.7, 0.7))
        assert f == pytest.approx(wn_hz, rel=1e-3) and zz == pytest.approx(z, rel=1e-3)


def attitude_step(axis: int, amplitude_rad: float, params: VehicleParams,
                  estimates: Estimates | None = None, controller: Controller | None = None):
    """The attitude loop alone: MRP PD + mixer on the nonlinear vehicle, thrust = weight.

    ``estimates``: what the controller believes (default: the true values); ``controller``:
    its design (default: the schema's, the paper's 4.24 Hz / ζ 1)."""
    veh = Vehicle(params, sensors=NO_NOISE)
    veh.reset((0.0, 0.0, 20.0), 0.0)
    cfg = controller_config(controller or Controller())
    ctrl = FlatnessController(cfg, estimates or nominal_estimates(params))
    euler = [0.0, 0.0, 0.0]
    euler[axis] = amplitude_rad
    q_ref = euler_to_quat(*euler)
    weight = params.mass_kg * params.gravity_m_s2
    n_sub = round(1000 / cfg.rate_hz)
    t, y = [], []
    for k in range(round(1.0 * cfg.rate_hz)):
        m = veh.measure()
        u = ctrl.attitude.update(euler_to_quat(*m.euler_rad), m.omega_body_rad_s, q_ref)
        t.append(k / cfg.rate_hz)
        y.append(m.euler_rad[axis])
        veh.advance(ctrl.mixer.mix(weight, *u)[:4], n_sub)
    return np.array(t), np.array(y)


@pytest.mark.parametrize("axis,amp", [(0, 0.1), (1, -0.1), (2, 0.02)])
def test_attitude_loop_identifies_as_designed(axis, amp):
    t, y = attitude_step(axis, amp, VehicleParams.default())  # default motors (5 ms lag) included
    wn_hz, zeta = fit_second_order(t, y, 0.0, amp, guess=(3.0, 0.7))
    assert wn_hz == pytest.approx(4.24, rel=0.05)
    assert zeta == pytest.approx(1.0, rel=0.05)


def test_attitude_loop_with_ideal_motors_is_the_design_to_one_percent():
    # the gains are placed on the sampled linearized model, so without motor lag the
    # nonlinear loop at 250 Hz must realise the design almost exactly
    t, y = attitude_step(0, 0.05, VehicleParams.default().replace(motor_time_constant_s=0.0))
    wn_hz, zeta = fit_second_order(t, y, 0.0, 0.05, guess=(3.0, 0.7))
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
