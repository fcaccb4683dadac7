"""The stacks' loop-rate profiles (``sim_vehicle.bridge.rates.STACK_RATE_PROFILES``): what
each stack and the bridge are given follows from one profile, ``run --stack`` keeps the fast
one and ``paper --stack`` flies the paper one, whose rates the attitude prediction uses."""

from __future__ import annotations

import argparse

import pytest

from qfsitl.apps import run as run_app
from qfsitl.apps import vehicle as vehicle_app
from qfsitl.compose.paper import STACK_LOOPS, stack_attitude_prediction, stack_loop
from qfsitl.runtime import flightstacks
from sim_vehicle.bridge import rates
from sim_vehicle.bridge.px4_hil import PX4_IMU_RATE_HZ
from sim_vehicle.bridge.rates import (
    DEFAULT_STACK_RATES,
    PAPER_STACK_RATES,
    STACK_RATE_PROFILES,
)


@pytest.mark.parametrize("name", sorted(STACK_RATE_PROFILES))
def test_each_profile_arms_and_keeps_whole_microseconds(name):
    """ArduCopter arms with ≥ 1.8 gyro samples per loop (one per frame), a whole number of
    frames per loop, and SITL's clock keeps whole-µs frame periods; PX4's EKF2 updates on
    every HIL_SENSOR (``EKF2_PREDICT_US`` one period)."""
    r = STACK_RATE_PROFILES[name]
    frames_per_loop = r.ardupilot_frame_rate_hz / r.ardupilot_loop_rate_hz
    assert frames_per_loop >= rates.ARDUPILOT_GYRO_SAMPLES_PER_LOOP_MIN
    assert rates.ardupilot_loop_arms(r.ardupilot_loop_rate_hz)
    assert frames_per_loop == int(frames_per_loop)
    assert (1e6 / r.ardupilot_frame_rate_hz).is_integer()
    assert r.px4_ekf_predict_us * 1e-6 == pytest.approx(1.0 / r.px4_imu_rate_hz)
    assert flightstacks.px4_rates_params(r)["EKF2_PREDICT_US"] == str(r.px4_ekf_predict_us)


def _px4_launch_params(r: rates.StackRates) -> dict[str, float]:
    """What PX4 is started with for profile ``r`` (``qfsitl run``'s ``_start_stack``): the
    shipped file, then the profile's rate parameters."""
    params = {**flightstacks.px4_params(), **flightstacks.px4_rates_params(r)}
    return {k: float(v) for k, v in params.items()}


@pytest.mark.parametrize("name", sorted(STACK_RATE_PROFILES))
def test_px4_answers_every_hil_sensor_of_each_profile(name):
    """PX4's logger (a lockstep component that simulator_mavlink's sender waits for) passes
    once per EKF2 update, one per IMU integration, and the rate controller (whose output is
    the answer) once per ``vehicle_angular_velocity``: both must come on every HIL_SENSOR,
    or the samples between wait out the bridge's lockstep timeout (825 of 2403 at 500 Hz
    with PX4's ``IMU_INTEG_RATE`` 250)."""
    r = STACK_RATE_PROFILES[name]
    params = _px4_launch_params(r)
    hz = r.px4_imu_rate_hz
    assert rates.px4_gyro_samples_per_integration(params["IMU_INTEG_RATE"], hz) == 1
    assert rates.px4_gyro_samples_per_rate_loop(params["IMU_GYRO_RATEMAX"], hz) == 1
    lo, hi = rates.PX4_IMU_INTEG_RATE_RANGE_HZ
    assert lo <= params["IMU_INTEG_RATE"] <= hi  # PX4 does not constrain it to another
    assert params["EKF2_PREDICT_US"] == pytest.approx(1e6 / hz)


def test_px4_s_own_simulator_defaults_skip_samples_at_500_hz():
    """The measured failure, from PX4's source: its SITL defaults (px4-rc.simulator's
    ``IMU_INTEG_RATE`` 250, rc.mc_defaults' ``IMU_GYRO_RATEMAX`` 800) integrate two 2 ms
    samples into one EKF2 update (so one logger pass per two HIL_SENSORs) while the rate
    loop still runs on each; at 250 Hz one each."""
    assert rates.px4_gyro_samples_per_integration(250.0, 500.0) == 2
    assert rates.px4_gyro_samples_per_rate_loop(800.0, 500.0) == 1
    assert rates.px4_gyro_samples_per_integration(250.0, 250.0) == 1
    assert rates.px4_gyro_samples_per_rate_loop(800.0, 2000.0) == 2  # why RATEMAX follows
    assert rates.px4_gyro_samples_per_integration(2000.0, 2000.0) == 2  # PX4's 1000 Hz cap


def test_fast_profile_is_run_s_defaults_and_the_shipped_file():
    """``run --stack`` without options flies the rates it always did: the bridge's 250 Hz
    HIL_SENSOR, ArduCopter's 400 Hz loop at 800 frames/s, the shipped EKF2_PREDICT_US."""
    fast = STACK_RATE_PROFILES[DEFAULT_STACK_RATES]
    assert fast.px4_imu_rate_hz == PX4_IMU_RATE_HZ
    assert fast.ardupilot_frame_rate_hz == flightstacks.ARDUPILOT_FRAME_RATE_HZ
    assert fast.px4_ekf_predict_us == rates.px4_ekf_predict_us()
    shipped = flightstacks.px4_params()
    assert float(shipped["EKF2_PREDICT_US"]) == fast.px4_ekf_predict_us


def test_ardupilot_arms_up_to_sitl_s_gyro_rate_over_1_8():
    """SCHED_LOOP_RATE 800 at 1600 frames/s did not arm ("Gyro 0 rate 1000Hz < loop
    rate*1.8 1440Hz"): SITL's gyro stays at 1000 Hz."""
    assert not rates.ardupilot_loop_arms(800.0)
    assert rates.ardupilot_loop_arms(500.0) and not rates.ardupilot_loop_arms(560.0)
    # and at 500 Hz not with SITL's second IMU ("Gyro 1 rate 760Hz < loop rate*1.8 900Hz")
    assert rates.ardupilot_imu_count(500.0) == 1
    assert rates.ardupilot_imu_count(400.0) == 2  # run --stack's: SITL's default two


def test_paper_profile_runs_faster_loops_and_the_prediction_follows():
    paper = STACK_RATE_PROFILES[PAPER_STACK_RATES]
    fast = STACK_RATE_PROFILES[DEFAULT_STACK_RATES]
    assert paper.px4_imu_rate_hz > fast.px4_imu_rate_hz
    assert paper.ardupilot_loop_rate_hz > fast.ardupilot_loop_rate_hz
    assert STACK_LOOPS["px4"].loop_hz == paper.px4_imu_rate_hz
    assert STACK_LOOPS["ardupilot"].loop_hz == paper.ardupilot_loop_rate_hz


def test_the_prediction_of_a_run_stack_flight_is_that_of_the_rates_it_flew():
    """``run --stack`` flies the default profile: its attitude loop is predicted from those
    loops, not ``paper --stack``'s (PX4 at 250 Hz is 3.58 Hz where 500 Hz is 3.86 Hz)."""
    fast = STACK_RATE_PROFILES[DEFAULT_STACK_RATES]
    for stack, hz in (("px4", fast.px4_imu_rate_hz), ("ardupilot", fast.ardupilot_loop_rate_hz)):
        assert stack_loop(stack, fast).loop_hz == hz
        assert stack_loop(stack, fast).first_loop == STACK_LOOPS[stack].first_loop
    args = (4.24, 1.0, 50.0, "px4", 0.005)
    slow, _, _ = stack_attitude_prediction(*args, fast)
    quick, _, _ = stack_attitude_prediction(*args)
    assert slow < quick  # a longer loop: more lag


def test_ardupilot_rates_file_sets_the_loop_rate(tmp_path):
    r = STACK_RATE_PROFILES[PAPER_STACK_RATES]
    path = flightstacks.ardupilot_rates_file(tmp_path, r)
    assert r.ardupilot_imu_count == 1
    words = path.read_text().split()
    assert words[:4] == ["SCHED_LOOP_RATE", f"{r.ardupilot_loop_rate_hz:g}",
                         "SIM_IMU_COUNT", "1"]
    # the second IMU's calibration from copter.parm is cleared, or ArduCopter does not arm
    given = dict(zip(words[4::2], words[5::2], strict=True))
    cleared = {k: v for k, v in given.items() if k not in rates.ARDUPILOT_EXTNAV_PARAMS}
    assert cleared == {f"INS_ACC2{w}_{a}": "0" for w in ("OFFS", "SCAL") for a in "XYZ"}
    fast = flightstacks.ardupilot_rates_file(tmp_path, STACK_RATE_PROFILES[DEFAULT_STACK_RATES])
    assert fast.read_text().split()[2:] == ["SIM_IMU_COUNT", "2"]


@pytest.mark.parametrize("extra, want", [([], DEFAULT_STACK_RATES),
                                         (["--stack-rates", PAPER_STACK_RATES],
                                          PAPER_STACK_RATES)])
def test_run_gives_the_bridge_the_stack_s_profile(extra, want):
    """The bridge (``qfsitl vehicle --bridge``) runs at the rates the stack was given."""
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    run_app.register(sub)
    vehicle_app.register(sub)
    args = parser.parse_args(["run", "--mission", "m.yaml", "--stack", "ardupilot", *extra])
    assert args.stack_rates == want
    cmd = run_app.vehicle_command(args)
    assert cmd[cmd.index("--stack-rates") + 1] == want
    vargs = parser.parse_args(cmd[cmd.index("vehicle"):])
    assert vargs.stack_rates == want


def test_paper_profile_flies_px4_on_the_position_sensor_and_fast_on_gps():
    """``paper --stack px4``: EKF2 estimates from the paper's position sensor (the bridge's
    ODOMETRY at the paper's control rate, external vision); ``run --stack px4`` keeps GPS."""
    paper = STACK_RATE_PROFILES[PAPER_STACK_RATES]
    fast = STACK_RATE_PROFILES[DEFAULT_STACK_RATES]
    assert paper.px4_position_rate_hz == rates.PX4_PAPER_POSITION_RATE_HZ
    given = {k: float(v) for k, v in flightstacks.px4_rates_params(paper).items()}
    assert given.items() >= {k: float(v) for k, v in
                             rates.PX4_VISION_POSITION_PARAMS.items()}.items()
    assert fast.px4_position_rate_hz is None
    assert not set(flightstacks.px4_rates_params(fast)) & set(rates.PX4_VISION_POSITION_PARAMS)


class _Opening:
    def result(self) -> None:
        return None


@pytest.mark.parametrize("name", sorted(STACK_RATE_PROFILES))
def test_the_px4_bridge_gets_the_profile_s_sensor_rates(monkeypatch, name):
    """``qfsitl vehicle --bridge px4 --stack-rates NAME`` builds its bridge with the
    profile's HIL_SENSOR and ODOMETRY rates (those PX4 is configured for)."""
    parser = argparse.ArgumentParser()
    vehicle_app.register(parser.add_subparsers())
    args = parser.parse_args(["vehicle", "--bridge", "px4", "--stack-rates", name])
    opts, setup = vehicle_app.options_from_args(args)
    seen: dict = {}
    monkeypatch.setattr(type(setup), "build_bridge_process",
                        lambda self, o, tm, stack, **kw: seen.update(kw, stack=stack))
    vehicle_app.build_process(args, opts, setup, _Opening())
    r = STACK_RATE_PROFILES[name]
    assert seen["stack"] == "px4"
    assert seen["px4_imu_rate_hz"] == r.px4_imu_rate_hz
    assert seen["px4_position_rate_hz"] == r.px4_position_rate_hz
