"""``qfsitl paper --stack``'s checks, in process: Fig. 4 is not applicable through a stack
(with its reason, and not counted as a failure), and the stack's attitude loop is judged
against the design seen through the stack's cascade and the setpoint's way into it."""

from __future__ import annotations

import numpy as np
import pytest

from qfsitl.analysis.identify import (
    fit_second_order,
    second_order_response,
    unit_step_response,
)
from qfsitl.compose.blocks import vehicle_params
from qfsitl.compose.paper import (
    FIGURES,
    LOSS_EXITS,
    NOT_THROUGH_A_STACK,
    STACK_LOOPS,
    Flight,
    StackLoop,
    cascade_step_response,
    evaluate,
    figure_checks,
    hover_noise_m,
    normalised_mismatch,
    position_loops,
    read_window,
    stack_attitude_prediction,
)
from qfsitl.mission import load_mission
from qfsitl.runtime.exit_codes import (
    EXIT_BAD_INPUT,
    EXIT_CHECK_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_VEHICLE_LOST,
)
from sim_vehicle.bridge.rates import PAPER_STACK_RATES
from tests.sitl import MISSIONS

STEPS = load_mission(MISSIONS / "steps.yaml")
DESIGN = STEPS.controller.attitude
MOTOR_TAU_S = vehicle_params(STEPS).motor_time_constant_s
FIG4 = next(f for f in FIGURES if f.number == 4)
FIG3 = next(f for f in FIGURES if f.number == 3)


def _steps_flight(attitude_steps: list[dict] | None, rate_hz: float = 250.0) -> Flight:
    metrics: dict = {"complete": False, "rate_hz": rate_hz}
    if attitude_steps is not None:
        metrics["attitude_steps"] = attitude_steps
    return Flight(STEPS, {}, metrics)


def _reported(hz: float, zeta: float) -> list[dict]:
    return [{"axis": a, "identified_hz": hz, "identified_zeta": zeta} for a in
            ("phi", "theta", "psi")]


def _cascade_step(stack: str, setpoint_loop: int, rate_hz: float) -> list[dict]:
    """What a stack realising the design exactly reports per axis when its angle controller
    reads the setpoint ``setpoint_loop`` loops after the estimate it answers, the attitude
    streamed at ``rate_hz``."""
    loop = STACK_LOOPS[stack]
    t, y = cascade_step_response(DESIGN.natural_frequency_hz, DESIGN.damping, MOTOR_TAU_S,
                                 loop, setpoint_loop)
    every = max(1, round(loop.loop_hz / rate_hz))
    guess = (DESIGN.natural_frequency_hz * 0.7, 0.7)  # as the prediction fits
    return _reported(*fit_second_order(t[::every], y[::every], 0.0, 1.0, guess=guess))


def test_fig4_is_not_applicable_through_a_stack_and_says_why():
    result = evaluate({}, (FIG4,), stack="px4")
    (check,) = result.checks
    assert check.applicable is False and check.passed is None
    assert NOT_THROUGH_A_STACK[4] in check.measured and "inertia" in check.measured
    assert result.all_passed  # not applicable is not a failure
    # without a stack the same figure with no flights is "not checked": a failure
    assert not evaluate({}, (FIG4,)).all_passed


def test_the_cascade_is_the_design_without_the_stack_s_delays():
    """A cascade run so fast that its loop is continuous, with the setpoint read at once,
    no loop between angle and rate controller and no rotor lag, is the paper's loop:
    angle P ωn/2ζ around a rate P of bandwidth 2ζωn is θ̈ = −ωn² θ − 2ζωn θ̇ exactly."""
    t, y = cascade_step_response(DESIGN.natural_frequency_hz, DESIGN.damping, 0.0,
                                 StackLoop(1e4, first_loop=0, cascade_loops=0), 0)
    hz, zeta = fit_second_order(t, y, 0.0, 1.0, guess=(3.0, 0.7))
    assert hz == pytest.approx(DESIGN.natural_frequency_hz, rel=2e-3)
    assert zeta == pytest.approx(DESIGN.damping, rel=2e-3)
    expected = unit_step_response(t, DESIGN.natural_frequency_rad_s, DESIGN.damping)
    assert np.max(np.abs(y - expected)) < 2e-3


def _latest(stack: str, rate_hz: float) -> int:
    return read_window(STACK_LOOPS[stack], rate_hz)[1]


@pytest.mark.parametrize("rate_hz", [250.0, 50.0])
@pytest.mark.parametrize("stack", ["px4", "ardupilot"])
@pytest.mark.parametrize("case", ["first", "latest"])
def test_stack_loop_passes_whichever_loop_reads_the_setpoint(stack, case, rate_hz):
    """The setpoint read as early as the stack's loop allows, or as late as the stack's
    sending and a companion answering within its own period make it: the two extremes
    that define the tolerance, so each sits on its edge (to rounding)."""
    loop = STACK_LOOPS[stack]
    read = loop.first_loop if case == "first" else _latest(stack, rate_hz)
    flights = {"steps": _steps_flight(_cascade_step(stack, read, rate_hz), rate_hz)}
    loops = [lp for lp in evaluate(flights, (), stack=stack).loops
             if lp.loop.startswith("attitude")]
    assert [lp.loop for lp in loops] == ["attitude phi", "attitude theta", "attitude psi"]
    for lp in loops:
        for got, want in ((lp.identified_hz, lp.design_hz),
                          (lp.identified_zeta, lp.design_zeta)):
            assert abs(got - want) <= lp.tolerance * want * (1 + 1e-6), lp.as_dict()
    assert f"through {stack}" in loops[0].source


@pytest.mark.parametrize("stack", ["px4", "ardupilot"])
def test_stack_loop_fails_for_a_setpoint_later_still_or_the_bare_design(stack):
    """The tolerance holds the stack's delays and no more: a setpoint read two loops after
    the latest case fails, and so does the design itself (a stack without its cascade's and
    its setpoint's loops, which no stack is)."""
    late = _cascade_step(stack, _latest(stack, 250.0) + 2, 250.0)
    for reported in (late, _reported(DESIGN.natural_frequency_hz, DESIGN.damping)):
        loops = evaluate({"steps": _steps_flight(reported)}, (), stack=stack).loops
        assert not any(lp.passed for lp in loops), [lp.as_dict() for lp in loops]


def test_prediction_is_between_its_extremes():
    for stack, loop in STACK_LOOPS.items():
        hz, zeta, tol = stack_attitude_prediction(DESIGN.natural_frequency_hz, DESIGN.damping,
                                                  250.0, stack, MOTOR_TAU_S)
        early = _cascade_step(stack, loop.first_loop, 250.0)[0]
        late = _cascade_step(stack, _latest(stack, 250.0), 250.0)[0]
        assert late["identified_hz"] < hz <= early["identified_hz"], stack
        assert late["identified_zeta"] < zeta <= early["identified_zeta"], stack
        assert 0.0 < tol < 0.15, stack


def test_stack_loop_fails_for_the_stocks_slow_loop():
    """PX4's stock cascade (angle P 4 rad/s per rad, rate loop 0.15 × 458 = 69 1/s) is a
    second-order loop of ωn = √(4·69) = 16.6 rad/s (2.6 Hz) and ζ = 69 / (2·16.6) = 2.1."""
    flights = {"steps": _steps_flight([{"axis": "phi", "identified_hz": 2.6,
                                        "identified_zeta": 2.1}])}
    (loop,) = evaluate(flights, (), stack="px4").loops
    assert loop.passed is False


def test_a_stack_flight_without_the_experiment_is_not_checked():
    result = evaluate({"steps": _steps_flight(None)}, (), stack="px4")
    assert not result.all_passed
    assert any("attitude loop through px4" in c.name and c.passed is None
               for c in result.checks)


def test_position_loops_identify_a_log_with_skipped_periods():
    """A companion that skipped periods leaves rows missing (100 Hz through PX4: 151 of
    6000); the identification holds the reference over the gap and still finds the loop."""
    design = STEPS.controller.position
    t = np.arange(0.0, 30.0, 0.01)
    cols = {"t": t}
    for axis, t_step in (("x", 2.0), ("y", 10.0), ("z", 18.0)):
        ref = np.where(t >= t_step, 1.0, 0.0)
        cols[f"{axis}_ref"] = ref
        cols[axis] = second_order_response(t, ref, design.natural_frequency_rad_s,
                                           design.damping)
    keep = np.ones(t.size, bool)
    keep[np.random.default_rng(0).choice(t.size - 2, 80, replace=False) + 1] = False
    flight = Flight(STEPS, {k: v[keep] for k, v in cols.items()}, {"complete": True})
    for lp in position_loops(flight):
        assert lp.passed, lp.as_dict()


def test_fig3_measures_each_response_from_the_reference_s_start():
    """The large flight departs from the small one by 2.5 % of its step at t = 12 s (what
    Fig. 3 measures); the small one started 10 mm off its start pose (a companion's settle
    residual, decaying as the loop's free response). Measured from the reference's start the
    mismatch is that 2.5 % (the residual, 2 % at t = 0, is gone by then); measured from each
    flight's own first sample the residual would stay in every later sample: 4.5 %."""
    design = STEPS.controller.position
    t = np.arange(0.0, 30.0, 0.01)
    wn, zeta = design.natural_frequency_rad_s, design.damping
    step = np.where(t >= 10.0, 1.0, 0.0)
    shape = second_order_response(t, step, wn, zeta)
    free = 1.0 - unit_step_response(t, wn, zeta)  # from 1 at t = 0 to 0, the loop's own
    residual, departure = 0.010, 0.025
    bump = np.exp(-0.5 * ((t - 12.0) / 0.3) ** 2)
    small = {"t": t, "z_ref": 1.0 + 0.5 * step, "z": 1.0 + 0.5 * shape + residual * free}
    large = {"t": t, "z_ref": 1.0 + 5.0 * step,
             "z": 1.0 + 5.0 * (shape + departure * bump)}
    assert normalised_mismatch(small, 0.5, large, 5.0, "z") == pytest.approx(departure,
                                                                           rel=1e-3)
    own_start = (small["z"] - small["z"][0]) / 0.5 - (large["z"] - large["z"][0]) / 5.0
    assert np.max(np.abs(own_start)) == pytest.approx(departure + residual / 0.5, rel=1e-2)


def _bump(t: np.ndarray, at_s: float, width_s: float = 0.3) -> np.ndarray:
    return np.exp(-0.5 * ((t - at_s) / width_s) ** 2)


def _fig3_columns(amplitude_m: float, wobble_m: dict[float, float]) -> dict[str, np.ndarray]:
    """Fig. 3's reference shape (yaw at 2 s, then x at 10 s) with the designed loop's
    response as ideal and actual, plus ``wobble_m`` (time [s] → metres) on actual x."""
    design = STEPS.controller.position
    t = np.arange(0.0, 30.0, 0.004)
    step = np.where(t >= 10.0, 1.0, 0.0)
    shape = second_order_response(t, step, design.natural_frequency_rad_s, design.damping)
    x = amplitude_m * shape + sum((m * _bump(t, at) for at, m in wobble_m.items()),
                                  np.zeros_like(t))
    zero = np.zeros_like(t)
    return {"t": t, "x": x, "x_ref": amplitude_m * step, "x_ideal": amplitude_m * shape,
            "y": zero, "y_ref": zero, "y_ideal": zero, "z": zero + 1.0, "z_ref": zero + 1.0,
            "z_ideal": zero + 1.0, "psi_ref": np.where(t >= 2.0, np.pi / 3, 0.0)}


def test_hover_noise_is_read_only_where_the_vehicle_hovers():
    """Between the yaw step's settling (2 s + YAW_SETTLE_S) and the first position step
    (10 s): the yaw transient before it and the step after it are responses, not noise."""
    cols = _fig3_columns(0.5, {3.0: 0.008, 7.0: 0.003, 12.0: 0.020})
    assert hover_noise_m(cols, "x") == pytest.approx(0.003, rel=1e-3)
    assert hover_noise_m(cols, "y") == 0.0
    no_yaw = {**cols, "psi_ref": np.zeros_like(cols["t"])}  # from the start + YAW_SETTLE_S
    assert hover_noise_m(no_yaw, "x") == pytest.approx(0.008, rel=1e-2)
    gap = {**cols, "x": cols["x"].copy()}
    gap["x"][(cols["t"] > 6.0) & (cols["t"] < 6.1)] = np.nan  # periods without a sample
    assert hover_noise_m(gap, "x") == pytest.approx(0.003, rel=1e-3)


def _fig3_flights(departure: float, small_hover_noise_m: float) -> dict[str, Flight]:
    """Fig. 3's two flights: the 5 m one departs from the ideal by ``departure`` of its step
    at 12 s; the 0.5 m one wobbles by ``small_hover_noise_m`` while hovering at 7 s."""
    flights = {}
    for run, amp, wobble in (("steps_small", 0.5, {7.0: small_hover_noise_m}),
                             ("steps_large", 5.0, {12.0: departure * 5.0})):
        metrics = {"complete": True, "axes": {a: {"amplitude_m": amp,
                                                  "rms_fraction": 0.0, "max_fraction": 0.0}
                                              for a in "xyz"}}
        flights[run] = Flight(load_mission(MISSIONS / f"{run}.yaml"),
                              _fig3_columns(amp, wobble), metrics)
    return flights


def _fig3_x(flights: dict[str, Flight]) -> bool | None:
    return next(c.passed for c in figure_checks(FIG3, flights) if c.name.startswith("x:"))


def test_fig3_allows_for_each_flight_s_hover_noise_at_its_amplitude():
    """2 mm of hover noise on the 0.5 m flight reads 0.4 % of its step whatever the loop
    does: a 3.3 % mismatch passes with it (limit 3.4 %) and fails without it; 3.6 % fails
    with it."""
    assert _fig3_x(_fig3_flights(0.033, 0.002)) is True
    assert _fig3_x(_fig3_flights(0.033, 0.0)) is False
    assert _fig3_x(_fig3_flights(0.036, 0.002)) is False


def test_paper_flies_a_stack_uncapped_at_the_mission_s_rate(tmp_path, monkeypatch):
    """``paper --stack`` gives each ``qfsitl run --stack`` flight no speed cap (as fast as the
    machine allows: the companion is in the lockstep), the mission's own control rate (the
    paper's 250 Hz) and the paper profile of the stack's loop rates, not run's 50 Hz and fast
    rates; ``--stack-speed 1`` caps it at real time."""
    import argparse

    from qfsitl.apps import paper as app

    seen: list[list[str]] = []

    class _Done:
        returncode = 0

    def fake_run(cmd, **_kw):
        seen.append(list(cmd))
        return _Done()

    monkeypatch.setattr(app.subprocess, "run", fake_run)
    parser = argparse.ArgumentParser()
    app.register(parser.add_subparsers())
    for extra, speed in (([], None), (["--stack-speed", "1"], "1.0")):
        args = parser.parse_args(["paper", "--stack", "px4", "--out", str(tmp_path), *extra])
        app.fly_process(MISSIONS / "steps_small.yaml", tmp_path / "run", args, STEPS)
        cmd = seen[-1]
        assert float(cmd[cmd.index("--rate") + 1]) == STEPS.controller.rate_hz == 250.0
        assert cmd[cmd.index("--stack-rates") + 1] == PAPER_STACK_RATES
        if speed is None:
            assert "--stack-speed" not in cmd
        else:
            assert cmd[cmd.index("--stack-speed") + 1] == speed


FIG2 = next(f for f in FIGURES if f.number == 2)


def _fig2_flight(run: str, t_end_s: float, error_m, exit_status: int) -> Flight:
    """A Fig. 2 flight to ``t_end_s`` whose x departs from the ideal by ``error_m(t)``,
    ended with ``exit_status`` (complete when 0)."""
    t = np.arange(0.0, t_end_s, 0.004)
    zero = np.zeros_like(t)
    psi_ref = np.where(t >= 2.0, np.pi / 3, 0.0)
    cols = {"t": t, "x": error_m(t), "x_ideal": zero, "y": zero, "y_ideal": zero,
            "psi": psi_ref, "psi_ref": psi_ref}
    axes = {a: {"amplitude_m": 1.0, "rms_fraction": 0.001, "max_fraction": 0.002}
            for a in "xyz"}
    return Flight(load_mission(MISSIONS / f"{run}.yaml"), cols,
                  {"complete": exit_status == EXIT_OK, "exit_status": exit_status, "axes": axes})


def _with(t_s: np.ndarray) -> np.ndarray:
    """The compensated flight's error: 1 cm until 20 s, then 10 cm (late steps gone wrong)."""
    return np.where(t_s < 20.0, 0.01, 0.10)


def _ratio_check(without: Flight, with_exit: int = EXIT_OK):
    flights = {"steps": _fig2_flight("steps", 60.0, _with, with_exit),
               "steps_no_yaw_compensation": without}
    checks = figure_checks(FIG2, flights, stack="ardupilot")
    return [c for c in checks if c.name.startswith("without compensator")], checks


def test_fig2_judges_a_flight_without_the_compensator_to_where_the_vehicle_was_lost():
    """The design says that flight can lose the vehicle (its mode at 60° grows). Ended with
    the vehicle lost (exit 3: no estimate; exit 4: the stack's failsafe took its mode) after
    its error grew, it is judged on what it flew, against the other flight over the same
    time; one that ended before its error grew fails; one that ended any other way
    (interrupted, a crash of ours), one never flown, and a flight that must run to its end
    (with the compensator) and did not, are not judged."""
    (run,) = [r for r in FIG2.runs if r.key == "steps_no_yaw_compensation"]
    assert run.may_lose and all(r.may_lose is None for f in FIGURES for r in f.runs
                                if r is not run)
    grows = lambda t: 0.01 * np.exp(np.maximum(t - 10.0, 0.0) / 5.0)  # noqa: E731
    for code in sorted(LOSS_EXITS):
        lost = _fig2_flight("steps_no_yaw_compensation", 45.0, grows, code)
        assert lost.lost_at_s == pytest.approx(45.0, abs=0.004)
        (ratio,), _ = _ratio_check(lost)
        assert ratio.passed is True, ratio
        assert f"over t ≤ 45.00 s, where that flight ended with the vehicle lost (exit {code})" \
            in ratio.name
    # over the same time: lost at 19 s 0.5 m off, against the other flight's 1 cm until then
    # (50x), not against its whole flight's RMS, 8 cm with its 10 cm after 20 s (6x)
    windowed = _fig2_flight("steps_no_yaw_compensation", 19.0, lambda t: 0.5 + 0 * t,
                            EXIT_VEHICLE_LOST)
    (ratio,), _ = _ratio_check(windowed)
    assert ratio.passed is True and ratio.measured == "50.0×", ratio
    before = _fig2_flight("steps_no_yaw_compensation", 9.0, lambda t: 0.01 + 0 * t,
                          EXIT_VEHICLE_LOST)  # lost before its error could grow
    (ratio,), _ = _ratio_check(before)
    assert ratio.passed is False, ratio
    complete = _fig2_flight("steps_no_yaw_compensation", 60.0, lambda t: 1.0 + 0 * t, EXIT_OK)
    (ratio,), _ = _ratio_check(complete)
    assert ratio.passed is True and "lost" not in ratio.name and complete.lost_at_s is None
    for other in (EXIT_INTERRUPTED, EXIT_CHECK_FAILED, EXIT_BAD_INPUT):
        cut = _fig2_flight("steps_no_yaw_compensation", 45.0, grows, other)
        assert cut.lost_at_s is None
        assert _ratio_check(cut)[1] == [c for c in _ratio_check(cut)[1] if c.passed is None]
        assert "steps_no_yaw_compensation did not complete" in _ratio_check(cut)[1][0].name
    grew = _fig2_flight("steps_no_yaw_compensation", 45.0, grows, EXIT_VEHICLE_LOST)
    _, checks = _ratio_check(grew, with_exit=EXIT_VEHICLE_LOST)
    assert all(c.passed is None and "steps did not complete" in c.name for c in checks)
    never = Flight(load_mission(MISSIONS / "steps_no_yaw_compensation.yaml"), {},
                   {"complete": False, "exit_status": EXIT_VEHICLE_LOST})
    assert [c.passed for c in _ratio_check(never)[1]] == [None]
