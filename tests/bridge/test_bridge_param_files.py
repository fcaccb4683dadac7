"""The shipped stack parameter files agree with the vehicle parameters (one source of truth)."""

from __future__ import annotations

import numpy as np
import pytest

from qfsitl.control.gains import PoleSpec, attitude_gains
from qfsitl.mission import load_mission
from sim_vehicle.bridge import tuning
from sim_vehicle.bridge.geometry import AP_FRAME_TYPE, PX4_PLUS_QFSITL, rotor_map
from sim_vehicle.bridge.paramfiles import (
    ARDUPILOT_PARM_FILE,
    PX4_PARAMS_FILE,
    px4_param_args,
    read_param_file,
)
from sim_vehicle.params import load_params
from tests.sitl import MISSIONS

P = load_params()
#: the paper's attitude design (§V), as the Fig. 2 mission states it (missions/steps.yaml)
_ATT = load_mission(MISSIONS / "steps.yaml").controller.attitude
DESIGN = tuning.AttitudeDesign(_ATT.natural_frequency_hz, _ATT.damping)


@pytest.mark.parametrize(("path", "expected"), [
    (PX4_PARAMS_FILE, tuning.px4_expected_params),
    (ARDUPILOT_PARM_FILE, tuning.ardupilot_expected_params),
])
def test_file_values_follow_from_the_vehicle(path, expected):
    values = read_param_file(path)
    for name, want in expected(P, DESIGN).items():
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
    assert ap["MOT_PWM_MIN"] == tuning.ARDUPILOT_PWM_MIN_US
    assert ap["MOT_PWM_MAX"] == tuning.ARDUPILOT_PWM_MAX_US
    assert ap["MOT_SPIN_ARM"] <= ap["MOT_SPIN_MIN"] <= 0.3  # AP_MotorsMulticopter arming check


def test_px4_param_args():
    args = px4_param_args()
    assert args[0] == "--param" and "=" in args[1]
    assert "--param" in args and "THR_MDL_FAC=1.0" in args
    assert len(args) == 2 * len(read_param_file(PX4_PARAMS_FILE))


def test_authority_and_gains_scale_with_inertia():
    heavy = P.replace(ixx_kg_m2=3 * P.ixx_kg_m2, iyy_kg_m2=3 * P.iyy_kg_m2)
    a, b = tuning.px4_rate_gains(P, DESIGN), tuning.px4_rate_gains(heavy, DESIGN)
    assert b["ROLL"].p == pytest.approx(3 * a["ROLL"].p)
    assert b["YAW"].p == pytest.approx(a["YAW"].p)
    # "+" roll authority: two rotors at ±0.707 of b Ω_max² on the arm l (PX4 normalization)
    expect = 2 * 0.5**0.5 * P.thrust_factor_n_s2 * P.omega_max_rad_s**2 * P.arm_length_m
    assert tuning.px4_authority_rad_s2(P)[0] == pytest.approx(expect / P.ixx_kg_m2, rel=1e-6)


def _paper_gains() -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The paper's own MRP PD gains (Kp, Kd per axis) for Table I, continuous time."""
    return attitude_gains(PoleSpec(_ATT.natural_frequency_hz, _ATT.damping),
                          (P.ixx_kg_m2, P.iyy_kg_m2, P.izz_kg_m2))


@pytest.mark.parametrize(("authority", "gains", "axes", "integral_zero"), [
    (tuning.px4_authority_rad_s2, tuning.px4_rate_gains, ("ROLL", "PITCH", "YAW"), 0.0),
    (tuning.ardupilot_authority_rad_s2, tuning.ardupilot_rate_gains, ("RLL", "PIT", "YAW"),
     2 * np.pi * _ATT.natural_frequency_hz / 100),
])
def test_stack_cascade_is_the_paper_s_pd(authority, gains, axes, integral_zero):
    """Linearized, the paper's u = -Kp σ - Kd σ̇ (σ = θ/4) is J θ̈ = -(Kp/4) θ - (Kd/4) θ̇;
    the stack's cascade J θ̈ = J A K_rate (K_att (θ° - θ) - θ̇): the same loop when
    J A K_rate = Kd/4 and K_att = Kp/Kd, axis by axis, with the paper's own gains."""
    kp, kd = _paper_gains()
    a = authority(P)
    inertia = (P.ixx_kg_m2, P.iyy_kg_m2, P.izz_kg_m2)
    g = gains(P, DESIGN)
    for i, name in enumerate(axes):
        assert DESIGN.angle_p == pytest.approx(kp[i] / kd[i], rel=1e-9)
        assert inertia[i] * a[i] * g[name].p == pytest.approx(kd[i] / 4.0, rel=1e-9)
        assert g[name].d == 0.0  # the paper's law is a PD: no I (PX4), or its zero at
        assert g[name].i == pytest.approx(g[name].p * integral_zero)  # ωn/100 (ArduCopter)
        # the closed loop's poles: s² + A K_rate s + A K_rate K_att = s² + 2ζωn s + ωn²
        wn, zeta = 2 * np.pi * _ATT.natural_frequency_hz, _ATT.damping
        assert a[i] * g[name].p == pytest.approx(2 * zeta * wn, rel=1e-9)
        assert a[i] * g[name].p * DESIGN.angle_p == pytest.approx(wn * wn, rel=1e-9)


def test_shaping_that_is_not_the_paper_s_is_off_in_the_files():
    """Each stack's own input shaping, filters and limits, by the names in its source."""
    px4 = read_param_file(PX4_PARAMS_FILE)
    ap = read_param_file(ARDUPILOT_PARM_FILE)
    # PX4: reference model a pass-through at every setpoint rate up to 500 Hz
    w_dt = px4["MC_REF_W_N"] * 2e-3
    assert (1 + w_dt) * np.exp(-w_dt) < 1e-6 and px4["MC_REF_FF"] == 0
    assert px4["MC_YAW_WEIGHT"] == 1 and px4["MC_YAW_TQ_CUTOFF"] == 0
    assert px4["IMU_GYRO_CUTOFF"] == 0
    # rate limits at the largest the parameters allow (mc_att_control_params.yaml)
    assert min(px4[f"MC_{a}RATE_MAX"] for a in ("ROLL", "PITCH", "YAW")) >= 1800
    assert ap["ATC_RATE_FF_ENAB"] == 0 and ap["INS_GYRO_FILTER"] == 0
    assert ap["SIM_DRIFT_SPEED"] == 0  # SITL's gyro drift: the paper's gyro has none
    for a in ("R", "P", "Y"):
        assert ap[f"ATC_ACCEL_{a}_MAX"] == 0 and ap[f"ATC_RATE_{a}_MAX"] == 0
    for axis in ("RLL", "PIT", "YAW"):
        assert all(ap[f"ATC_RAT_{axis}_{f}"] == 0 for f in ("FLTT", "FLTE", "FLTD", "FF"))


def test_ardupilot_ekf_assumes_the_delays_sitl_s_sensors_have():
    """EKF3 fuses each measurement against its state of the time it assumes the measurement is
    from: the GPS lag is SITL's own (``GPS1_DELAY_MS`` 0 would be the u-blox driver's 120 ms),
    the baro's at most one of SITL's 10 ms sampling periods (its default assumes 60 ms)."""
    ap = read_param_file(ARDUPILOT_PARM_FILE)
    assert ap["GPS1_DELAY_MS"] == ap["SIM_GPS1_LAG_MS"] > 0
    assert ap["SIM_BARO_DELAY"] == 0
    assert 0 <= ap["EK3_HGT_DELAY"] <= tuning.ARDUPILOT_SITL_BARO_PERIOD_MS


#: SITL's values of what the shipped file may leave out (``SITL.cpp``: ``ACC1_BIAS``,
#: ``ACC1_SCAL`` 0; ``copter.parm`` and ``SIM_JSON.cpp``'s ``sim_defaults``: the
#: accelerometer calibration 0.001 / 1.001)
SITL_DEFAULTS: dict[str, float] = {
    **{f"SIM_ACC1_BIAS_{a}": 0.0 for a in "XYZ"}, **{f"SIM_ACC1_SCAL_{a}": 0.0 for a in "XYZ"},
    **{f"INS_ACCOFFS_{a}": 0.001 for a in "XYZ"}, **{f"INS_ACCSCAL_{a}": 1.001 for a in "XYZ"},
}


def _ardupilot_params() -> dict[str, float]:
    """The shipped file over SITL's defaults: what ArduCopter runs with."""
    return {**SITL_DEFAULTS, **read_param_file(ARDUPILOT_PARM_FILE)}


@pytest.mark.parametrize("force_m_s2", [-9.80665, -17.1, 3.0, 0.0])
def test_ardupilot_accelerometer_reading_is_the_bridge_s_specific_force(force_m_s2):
    """ArduPilot corrects every accelerometer reading by the stated calibration ``INS_ACCOFFS``
    / ``INS_ACCSCAL`` (SITL's defaults: 0.001, 1.001); SITL's model, ``SIM_ACC1_BIAS`` /
    ``SIM_ACC1_SCAL``, is its inverse in the shipped file, so the EKF reads the specific force
    the bridge sends (without it: 0.1 % + 1 mm/s² high, a bias EKF3 learns at hover and that is
    wrong at any other thrust)."""
    ap = _ardupilot_params()
    for a in ("X", "Y", "Z"):
        got = tuning.ardupilot_calibrated_accel(
            force_m_s2, ap[f"SIM_ACC1_BIAS_{a}"], ap[f"SIM_ACC1_SCAL_{a}"],
            ap[f"INS_ACCOFFS_{a}"], ap[f"INS_ACCSCAL_{a}"])
        assert got == pytest.approx(force_m_s2, abs=1e-9)
    # the calibration is not the identity: without the model's inverse the reading is off by
    # f·(scale − 1) − offset·scale, at least 1 mm/s² for these forces
    uncorrected = tuning.ardupilot_calibrated_accel(force_m_s2, 0.0, 0.0)
    assert abs(uncorrected - force_m_s2) >= 1e-3
