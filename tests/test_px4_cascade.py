"""Where PX4's log places an attitude step (``qfsitl.compose.px4_cascade``), on logs built
as PX4's lockstep writes them: one sample per loop, EKF2 publishing each attitude ``lag``
loops after its IMU sample, the rate controller's motor outputs jumping at the first
sample that used a stepped rate setpoint; and the prediction through the placed path
(``qfsitl.compose.paper.stack_attitude_prediction``)."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from qfsitl.analysis.identify import fit_second_order
from qfsitl.compose.blocks import vehicle_params
from qfsitl.compose.paper import (
    STACK_LOOPS,
    cascade_step_response,
    stack_attitude_prediction,
    step_path_of,
)
from qfsitl.compose.px4_cascade import (
    CASCADE_LOOPS,
    CascadeLog,
    StepPath,
    annotate_metrics,
    step_path,
)
from qfsitl.math.rotations import euler_to_quat
from qfsitl.mission import load_mission
from qfsitl.runtime.flightstacks import PX4_LOGGED_TOPICS, px4_command
from tests.sitl import MISSIONS

LOOP_US = 2000.0  # PX4 at the paper profile's 500 Hz
T0_US = 10_000_000  # the estimate's publication
STEP_RAD = 0.1
STEPS = load_mission(MISSIONS / "steps.yaml")
DESIGN = STEPS.controller.attitude
MOTOR_TAU_S = vehicle_params(STEPS).motor_time_constant_s


def _log(lag: list[int] | int, onset: int, *, taken: int = 0, drop_motor: int | None = None,
         drop_attitude: int | None = None, n: int = 400, jump: float = 0.11) -> CascadeLog:
    """A log of ``n`` loops around a roll step answering the estimate published at
    ``T0_US``: EKF2 publishes sample k at k + lag[k] loops, the setpoint taken ``taken``
    loops after ``T0_US``, the motors jump ``onset`` samples after the estimate's sample
    (motor ``drop_motor``'s sample, the attitude published ``drop_attitude`` loops after
    ``T0_US``, missing from the log)."""
    lags = np.full(n, lag) if isinstance(lag, int) else np.asarray(lag)
    first = T0_US - 100 * LOOP_US
    sample = first + np.arange(n) * LOOP_US
    published = sample + lags * LOOP_US
    lag_at_t0 = int(lags[np.searchsorted(published, T0_US, side="right") - 1])
    j = T0_US - lag_at_t0 * LOOP_US  # the estimate's sample
    sp_t = np.array([T0_US - 20 * LOOP_US, T0_US + taken * LOOP_US, T0_US + 30 * LOOP_US])
    level, stepped = euler_to_quat(0.0, 0.0, 0.0), euler_to_quat(STEP_RAD, 0.0, 0.0)
    sp_q = np.array([level, stepped, stepped], dtype=float).T
    motors = np.full((4, n), 0.189)
    after = sample >= j + onset * LOOP_US
    motors[0, after], motors[1, after] = 0.189 - jump, 0.189 + jump  # roll: one down, one up
    motors += 1e-3 * np.sin(np.arange(n))  # the hover's noise
    keep = np.ones(n, bool)
    if drop_motor is not None:
        keep[np.searchsorted(sample, j + drop_motor * LOOP_US)] = False
    seen = (np.ones(n, bool) if drop_attitude is None
            else published != T0_US + drop_attitude * LOOP_US)
    return CascadeLog(published[seen].astype(np.int64), sample[seen].astype(np.int64),
                      sp_t.astype(np.int64), sp_q, sample[keep].astype(np.int64),
                      motors[:, keep])


def _place(log: CascadeLog) -> StepPath | None:
    return step_path(log, 0, STEP_RAD, T0_US, LOOP_US)


def test_an_idle_stack_reads_the_step_a_loop_after_its_estimate():
    """EKF2 keeping up, the rate controller's output jumps two samples after the estimate's:
    read one loop after it, used one loop after that (PX4's source order)."""
    path = _place(_log(0, onset=2))
    assert path == StepPath("phi", 1, (1, 1), (0, 0), 0.0)


def test_an_estimator_a_loop_behind_moves_the_cascade_not_the_read():
    """EKF2 publishing each attitude a loop after its sample: the estimate published at t0
    is of the sample before, the rate setpoints reach the rate controller a loop later."""
    path = _place(_log(1, onset=3))
    assert path is not None
    assert (path.read_loops, path.cascade_loops, path.lag_loops) == (1, (2, 2), (1, 1))
    assert path.cascade_loops[0] == CASCADE_LOOPS + 1


def test_a_read_a_loop_late_and_the_setpoint_taken_late():
    path = _place(_log(0, onset=3, taken=1))
    assert path is not None
    assert (path.read_loops, path.cascade_loops) == (2, (1, 1))
    assert path.taken_ms == pytest.approx(LOOP_US * 1e-3)


def test_an_estimator_lag_that_changes_in_the_step_gives_a_cascade_range():
    lags = [0] * 150 + [1] * 250  # EKF2 falls behind 50 loops after the estimate
    path = _place(_log(lags, onset=2))
    assert path is not None
    assert (path.read_loops, path.cascade_loops, path.lag_loops) == (1, (1, 2), (0, 1))


def test_a_log_missing_the_motor_sample_before_the_jump_does_not_place_the_step():
    """The logger copies a topic's newest message when it runs and may miss one: with the
    sample before the jump missing the jump could have been there, so no path."""
    assert _place(_log(0, onset=2, drop_motor=1)) is None
    assert _place(_log(0, onset=2, drop_motor=4)) is not None  # later: no doubt


def test_a_read_far_late_is_placed_where_it_was():
    """A read 39 samples late (78 ms at 500 Hz: a starved thread) is placed, not mistaken
    for the hover's noise before it."""
    path = _place(_log(0, onset=40))
    assert path is not None and (path.read_loops, path.cascade_loops) == (39, (1, 1))


def test_an_attitude_the_logger_missed_is_implied_by_a_steady_lag_only():
    """The attitude the stepped rate setpoint was made from (published the loop before the
    jump), or the estimate's own, missing from the log: implied where the loops either
    side have the same lag (seen: the estimate's attitude missed under load), else the step
    is not placed (EKF2 falling behind right there: which sample it was is unknown)."""
    for missing in (1, 0):
        path = _place(_log(0, onset=2, drop_attitude=missing))
        assert path is not None and (path.read_loops, path.cascade_loops) == (1, (1, 1))
        path = _place(_log(1, onset=3, drop_attitude=missing))
        assert path is not None and (path.read_loops, path.cascade_loops) == (1, (2, 2))
    lags = [0] * 101 + [1] * 299  # EKF2 falls behind right at the step
    assert _place(_log(lags, onset=2, drop_attitude=1)) is None


def test_a_jump_before_the_stack_could_read_is_not_placed():
    """Motors that jumped in the sample right after the estimate's (read 0: before the angle
    controller could read the step) are not the step's answer."""
    assert _place(_log(0, onset=1)) is None


def test_a_log_without_the_step_places_nothing():
    log = _log(0, onset=2)
    flat = dataclasses.replace(log, motors=np.full_like(log.motors, 0.189))
    assert _place(flat) is None
    assert _place(_log(0, onset=2, jump=2e-3)) is None  # within the hover's noise
    assert step_path(log, 0, STEP_RAD, int(log.attitude_t_us[0]) - 1, LOOP_US) is None


def _fit(read: int, cascade: int) -> tuple[float, float]:
    loop = dataclasses.replace(STACK_LOOPS["px4"], cascade_loops=cascade)
    t, y = cascade_step_response(DESIGN.natural_frequency_hz, DESIGN.damping, MOTOR_TAU_S,
                                 loop, read)
    every = max(1, round(loop.loop_hz / 250.0))
    return fit_second_order(t[::every], y[::every], 0.0, 1.0,
                            guess=(DESIGN.natural_frequency_hz * 0.7, 0.7))


def _predict(path: tuple[int, int, int] | None) -> tuple[float, float, float]:
    return stack_attitude_prediction(DESIGN.natural_frequency_hz, DESIGN.damping, 250.0,
                                     "px4", MOTOR_TAU_S, None, path)


def test_the_prediction_is_the_design_through_the_placed_path():
    """The path's prediction is the cascade's response read and used where the log says,
    with the unplaced prediction's tolerance; a cascade a loop longer lowers ζ the most."""
    _, _, tol = _predict(None)
    for read, cascade in ((1, 1), (2, 1), (1, 2), (1, 3)):
        hz, zeta, t = _predict((read, cascade, cascade))
        assert (hz, zeta) == pytest.approx(_fit(read, cascade), rel=1e-9)
        assert t == tol
    assert _predict((1, 2, 2))[1] < _predict((2, 1, 1))[1] < _predict((1, 1, 1))[1]


def test_a_loaded_stack_fails_the_unplaced_prediction_and_passes_the_placed_one():
    """PX4 with EKF2 two loops behind (cascade 3) and the read two loops late, as the design
    realised exactly through it identifies: outside the prediction for the stack as its
    source runs it (the CI failure of stop 35, φ 3.58 Hz / ζ 0.82 against 3.87 / 0.91 ±
    9.4 %, was a loaded flight), inside the prediction through the path the log shows."""
    hz, zeta = _fit(3, 3)
    for path, inside in ((None, False), ((3, 3, 3), True)):
        p_hz, p_zeta, tol = _predict(path)
        ok = abs(hz - p_hz) <= tol * p_hz and abs(zeta - p_zeta) <= tol * p_zeta
        assert ok is inside, (path, hz, zeta, p_hz, p_zeta, tol)


@pytest.mark.parametrize("entry", [
    None, "x", {}, {"read_loops": "a", "cascade_loops": [1, 1]},
    {"read_loops": 1, "cascade_loops": [0, 1]}, {"read_loops": -1, "cascade_loops": [1, 1]},
    {"read_loops": 1, "cascade_loops": [2, 1]}, {"read_loops": 1, "cascade_loops": 3},
    {"read_loops": math.nan, "cascade_loops": [1, 1]},
])
def test_a_step_without_a_usable_path_is_predicted_as_unplaced(entry):
    assert step_path_of({"axis": "phi", "px4_path": entry}) is None


def test_a_placed_path_round_trips_through_metrics_json():
    path = StepPath("theta", 2, (1, 2), (0, 1), 4.0)
    entry = json.loads(json.dumps({"px4_path": path.as_dict()}))
    assert step_path_of(entry) == (2, 1, 2)


def _write_ulog(path, log: CascadeLog) -> None:
    """``log`` as PX4's logger writes it (the project's ULog writer, PX4's field layouts)."""
    from qfsitl.telemetry.ulog import ULogWriter

    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as fh:
        w = ULogWriter(fh)
        w.add_format("vehicle_attitude", "VehicleAttitude")
        w.add_format("vehicle_attitude_setpoint", "VehicleAttitudeSetpoint")
        w.add_format("actuator_motors", "ActuatorMotors")
        rows = [(int(t), "vehicle_attitude", {"timestamp": int(t), "timestamp_sample": int(ts),
                                              "q": [1.0, 0.0, 0.0, 0.0]})
                for t, ts in zip(log.attitude_t_us, log.attitude_sample_us, strict=True)]
        rows += [(int(t), "vehicle_attitude_setpoint",
                  {"timestamp": int(t), "q_d": [float(x) for x in log.setpoint_q_wxyz[:, i]]})
                 for i, t in enumerate(log.setpoint_t_us)]
        rows += [(int(t), "actuator_motors",
                  {"timestamp": int(t), "timestamp_sample": int(t),
                   "control": [float(x) for x in log.motors[:, i]] + [math.nan] * 8})
                 for i, t in enumerate(log.motors_sample_us)]
        for _, topic, values in sorted(rows, key=lambda r: r[0]):
            w.data(topic, values)


def _flown(t0_ms: float = T0_US / 1000) -> dict:
    return {"mission": "steps", "attitude_steps": [
        {"axis": "phi", "amplitude_rad": STEP_RAD, "t0_ms": t0_ms, "identified_hz": 3.9},
        {"axis": "theta", "amplitude_rad": STEP_RAD, "t0_ms": math.inf},
        "not a step", {"axis": "yaw?", "t0_ms": 1}, {"axis": "psi", "amplitude_rad": None}]}


def test_a_flight_s_ulog_places_its_steps_into_metrics_json(tmp_path):
    """The whole way: a ULog as PX4 writes it, read with pyulog; the roll step placed,
    every malformed entry left as it was (not placed, no error), metrics.json rewritten
    whole, a line per step."""
    _write_ulog(tmp_path / "px4" / "log" / "2026-12-25" / "00_00_00.ulg", _log(1, onset=3))
    metrics = tmp_path / "metrics.json"
    metrics.write_text(json.dumps(_flown()))
    lines = annotate_metrics(metrics, tmp_path / "px4", 1e6 / LOOP_US)
    after = json.loads(metrics.read_text())
    assert after["attitude_steps"][0]["px4_path"] == {
        "axis": "phi", "read_loops": 1, "cascade_loops": [2, 2], "lag_loops": [1, 1],
        "taken_ms": 0.0}
    assert after["attitude_steps"][1:] == _flown()["attitude_steps"][1:]
    assert after["mission"] == "steps" and len(lines) == 5
    assert lines[0].startswith("attitude step phi through PX4: read 1 loops")
    assert all("not placed" in line for line in lines[1:])
    assert step_path_of(after["attitude_steps"][0]) == (1, 2, 2)


def test_annotating_without_a_readable_log_leaves_the_metrics_as_flown(tmp_path):
    metrics = tmp_path / "metrics.json"
    flown = _flown()
    metrics.write_text(json.dumps(flown))
    px4 = tmp_path / "px4"
    (lines,) = annotate_metrics(metrics, px4, 500.0)  # no log at all
    assert lines.startswith("warning: no PX4 log in")
    (px4 / "log" / "2026-12-25").mkdir(parents=True)
    (px4 / "log" / "2026-12-25" / "00_00_00.ulg").write_bytes(b"ULog\x01\x12\x35garbage")
    lines = annotate_metrics(metrics, px4, 500.0)
    assert json.loads(metrics.read_text()) == json.loads(json.dumps(flown))
    assert lines and (lines[0].startswith("warning: PX4's log") or
                      all("not placed" in line for line in lines)), lines
    for broken in ("{not json", "[1, 2]", '{"attitude_steps": "x"}'):
        metrics.write_text(broken)
        assert annotate_metrics(metrics, px4, 500.0) == []
        assert metrics.read_text() == broken


def test_px4_s_working_directory_gets_the_logged_topics_and_the_build_s_etc(tmp_path):
    """PX4 links its working directory's ``etc`` to the build's unless a directory is there:
    ours links each of the build's entries and adds ``logging/logger_topics.txt``, replacing
    the link an earlier run left, and the build's ``etc`` stays untouched."""
    build = tmp_path / "build" / "etc"
    (build / "init.d-posix").mkdir(parents=True)
    (build / "init.d-posix" / "rcS").write_text("# rcS\n")
    work = tmp_path / "work"
    work.mkdir()
    (work / "etc").symlink_to(build)  # as PX4 leaves it
    cmd = px4_command(work, 3, {"MAV_SYS_ID": "1"}, px4=str(tmp_path / "build"))
    etc = work / "etc"
    assert etc.is_dir() and not etc.is_symlink()
    assert (etc / "init.d-posix" / "rcS").read_text() == "# rcS\n"
    topics = (etc / "logging" / "logger_topics.txt").read_text().splitlines()
    assert topics == [f"{name} {ms}" for name, ms in PX4_LOGGED_TOPICS.items()]
    assert {"vehicle_attitude_setpoint", "actuator_motors"} <= set(PX4_LOGGED_TOPICS)
    assert sorted(p.name for p in build.iterdir()) == ["init.d-posix"]
    assert str(work) in cmd.argv  # PX4 runs there (-w)
    px4_command(work, 3, {}, px4=str(tmp_path / "build"))  # again: the same
    assert (etc / "logging" / "logger_topics.txt").read_text().splitlines() == topics
