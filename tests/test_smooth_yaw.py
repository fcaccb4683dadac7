"""``reference.yaw_turn_s``: yaw steps as minimum-jerk turns, where a yaw step saturates rotors.

The mixer realises the yaw torque U4 by speeding one rotor pair up and the other down at
constant total thrust U1; that holds only while no rotor hits a limit. The paper's 60° yaw
step asks the MRP PD for a torque the rotors cannot give (a pair is driven to 0 rad/s),
so U1 is lost and z dips. A turn of 0.5 s keeps every rotor inside its range, so the yaw
must leave z at its hover noise level.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from qfsitl.compose.closed_loop import simulate
from qfsitl.control.reference import StepReference
from qfsitl.mission import MissionError, load_mission, parse_mission
from sim_vehicle.params import VehicleParams
from tests.conftest import MISSIONS

STEPS = [(2.0, {"psi": math.radians(60)}), (10.0, {"x": 1.0}), (11.0, {"psi": 0.0})]


def test_zero_turn_time_is_the_paper_step():
    t = np.linspace(0.0, 14.0, 3501)
    a = StepReference((0, 0, 1, 0), STEPS).sample(t)
    b = StepReference((0, 0, 1, 0), STEPS, yaw_turn_s=0.0).sample(t)
    assert np.array_equal(a.psi_rad, b.psi_rad)
    assert np.all(a.psi_rate_rad_s == 0.0)


def test_turn_is_min_jerk_and_consistent_with_its_derivatives():
    turn = 0.5
    t = np.linspace(0.0, 14.0, 14001)
    s = StepReference((0, 0, 1, 0), STEPS, yaw_turn_s=turn).sample(t)
    psi = s.psi_rad
    # before the step at the old value, from t_k + T on at the new one; halfway: half
    assert np.all(psi[t < 2.0] == 0.0)
    assert np.allclose(psi[(t >= 2.0 + turn) & (t < 11.0)], math.radians(60), atol=1e-12)
    assert psi[np.searchsorted(t, 2.0 + turn / 2)] == pytest.approx(math.radians(30), abs=1e-9)
    # peak rate of a min-jerk turn: 15/8 · Δψ / T
    assert s.psi_rate_rad_s.max() == pytest.approx(15 / 8 * math.radians(60) / turn, rel=1e-4)
    # rate and acceleration are the derivatives of ψ (central differences)
    dt = t[1] - t[0]
    assert np.allclose(np.gradient(psi, dt), s.psi_rate_rad_s, atol=2e-3)
    assert np.allclose(np.gradient(s.psi_rate_rad_s, dt), s.psi_acc_rad_s2, atol=0.2)
    # positions keep their steps
    assert np.all(s.pos_m[t >= 10.0, 0] == 1.0)


def test_yaw_turn_is_only_for_steps_and_not_negative():
    text = (MISSIONS / "figure8.yaml").read_text()
    assert "kind: spline" in text or "kind: min_jerk" in text
    bad = text.replace("reference:\n", "reference:\n  yaw_turn_s: 1.0\n", 1)
    with pytest.raises(MissionError, match="yaw_turn_s"):
        parse_mission(bad, "figure8.yaml")
    neg = (MISSIONS / "steps.yaml").read_text().replace("kind: steps", "kind: steps\n  "
                                                         "yaw_turn_s: -1")
    with pytest.raises(MissionError, match="yaw_turn_s"):
        parse_mission(neg, "steps.yaml")


def _yaw_window(turn_s: float):
    mission = load_mission(MISSIONS / "steps.yaml").model_copy(deep=True)
    mission.duration_s = 10.0
    mission.reference.yaw_turn_s = turn_s
    cols = simulate(mission, progress=False).columns
    t = cols["t"]
    turn = (t > 1.9) & (t < 6.0)  # the yaw (at 2 s) and its settling
    quiet = (t > 7.0) & (t < 10.0)  # hover at 60°, before the x step
    cmd = np.array([cols[f"omega_cmd{i}"] for i in range(1, 5)])
    z_err = cols["z"] - cols["z_ideal"]
    return cmd[:, turn], np.max(np.abs(z_err[turn])), np.max(np.abs(z_err[quiet]))


def test_yaw_step_saturates_and_dips_smooth_turn_does_not():
    omega_max = VehicleParams.default().omega_max_rad_s
    cmd_step, z_step, quiet_step = _yaw_window(0.0)
    cmd_turn, z_turn, quiet_turn = _yaw_window(0.5)
    # the paper's step drives a rotor pair to zero: thrust is lost and z dips
    assert cmd_step.min() <= 1e-6
    assert z_step > 3.0 * quiet_step
    # the turn keeps every rotor inside (0, ω_max): U1 is kept and z stays at noise level
    assert cmd_turn.min() > 0.05 * omega_max and cmd_turn.max() < 0.95 * omega_max
    assert z_turn <= 2.0 * quiet_turn
