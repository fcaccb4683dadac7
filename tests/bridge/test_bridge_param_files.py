"""The shipped stack parameter files agree with the vehicle parameters (one source of truth)."""

from __future__ import annotations

import pytest

from sim_vehicle.bridge import ardupilot_json, tuning
from sim_vehicle.bridge.geometry import AP_FRAME_TYPE, PX4_PLUS_QFSITL, rotor_map
from sim_vehicle.bridge.paramfiles import (
    ARDUPILOT_PARM_FILE,
    PX4_PARAMS_FILE,
    px4_param_args,
    read_param_file,
)
from sim_vehicle.params import load_params

P = load_params()


@pytest.mark.parametrize(("path", "expected"), [
    (PX4_PARAMS_FILE, tuning.px4_expected_params),
    (ARDUPILOT_PARM_FILE, tuning.ardupilot_expected_params),
])
def test_file_values_follow_from_the_vehicle(path, expected):
    values = read_param_file(path)
    for name, want in expected(P).items():
        assert name in values, f"{path.name}: {name} missing"
        assert values[name] == pytest.approx(want, rel=2e-3, abs=1e-6), name


def test_hover_values_agree_with_table_i():
    px4 = read_param_file(PX4_PARAMS_FILE)
    ap = read_param_file(ARDUPILOT_PARM_FILE)
    hover = P.mass_kg * P.gravity_m_s2 / (4.0 * P.thrust_factor_n_s2 * P.omega_max_rad_s**2)
    assert px4["MPC_THR_HOVER"] == pytest.approx(hover, rel=1e-3)
    assert ap["MOT_THST_HOVER"] == pytest.approx(hover, rel=1e-3)
    # quadratic thrust: the hover output is the rotor-speed ratio
    assert px4["MPC_THR_HOVER"] ** 0.5 == pytest.approx(P.hover_omega_rad_s / P.omega_max_rad_s,
                                                         rel=1e-3)
    assert px4["THR_MDL_FAC"] == 1.0 and ap["MOT_THST_EXPO"] == 1.0


def test_px4_geometry_in_the_file_is_the_bridge_geometry():
    px4 = read_param_file(PX4_PARAMS_FILE)
    g = PX4_PLUS_QFSITL.scaled(P.arm_length_m)
    for i, r in enumerate(g.rotors):
        assert (px4[f"CA_ROTOR{i}_PX"], px4[f"CA_ROTOR{i}_PY"]) == pytest.approx(r.pos_frd_m)
        assert (px4[f"CA_ROTOR{i}_KM"] > 0) == (r.spin > 0)
    rotor_map(PX4_PLUS_QFSITL)  # and it maps onto the paper's vehicle


def test_ardupilot_frame_and_pwm_range_are_the_bridge_s():
    ap = read_param_file(ARDUPILOT_PARM_FILE)
    assert (ap["FRAME_CLASS"], ap["FRAME_TYPE"]) == (1, AP_FRAME_TYPE["ap_plusrev"])
    assert ap["MOT_PWM_MIN"] == ardupilot_json.PWM_MIN_US
    assert ap["MOT_PWM_MAX"] == ardupilot_json.PWM_MAX_US
    assert ap["MOT_SPIN_ARM"] <= ap["MOT_SPIN_MIN"] <= 0.3  # AP_MotorsMulticopter arming check


def test_px4_param_args():
    args = px4_param_args()
    assert args[0] == "--param" and "=" in args[1]
    assert "--param" in args and "THR_MDL_FAC=1.0" in args
    assert len(args) == 2 * len(read_param_file(PX4_PARAMS_FILE))


def test_authority_and_gains_scale_with_inertia():
    heavy = P.replace(ixx_kg_m2=3 * P.ixx_kg_m2, iyy_kg_m2=3 * P.iyy_kg_m2)
    a, b = tuning.px4_rate_gains(P), tuning.px4_rate_gains(heavy)
    assert b["ROLL"].p == pytest.approx(3 * a["ROLL"].p)
    assert b["YAW"].p == pytest.approx(a["YAW"].p)
    # "+" roll authority: two rotors at ±0.707 of b Ω_max² on the arm l (PX4 normalization)
    expect = 2 * 0.5**0.5 * P.thrust_factor_n_s2 * P.omega_max_rad_s**2 * P.arm_length_m
    assert tuning.px4_authority_rad_s2(P)[0] == pytest.approx(expect / P.ixx_kg_m2, rel=1e-6)
