"""``qfsitl paper --stack``'s checks, in process: Fig. 4 is not applicable through a stack
(with its reason, and not counted as a failure), and the stack's attitude loop is judged
against the design seen through the companion's setpoint latency."""

from __future__ import annotations

import numpy as np
import pytest

from qfsitl.analysis.identify import (
    fit_second_order,
    second_order_response,
    unit_step_response,
)
from qfsitl.compose.paper import (
    FIGURES,
    IDENTIFICATION_REL_TOL,
    NOT_THROUGH_A_STACK,
    STACK_STEP_HOLD_S,
    Flight,
    evaluate,
    normalised_mismatch,
    position_loops,
    stack_attitude_prediction,
)
from qfsitl.mission import load_mission
from tests.sitl import MISSIONS

STEPS = load_mission(MISSIONS / "steps.yaml")
DESIGN = STEPS.controller.attitude
FIG4 = next(f for f in FIGURES if f.number == 4)


def _steps_flight(attitude_steps: list[dict] | None) -> Flight:
    metrics: dict = {"complete": False, "rate_hz": 50.0}
    if attitude_steps is not None:
        metrics["attitude_steps"] = attitude_steps
    return Flight(STEPS, {}, metrics)


def _delayed_step(delay_s: float, period_s: float) -> list[dict]:
    """What a stack realising the design exactly, ``delay_s`` late, reports per axis."""
    t = np.arange(0.0, STACK_STEP_HOLD_S, period_s)
    y = unit_step_response(np.clip(t - delay_s, 0.0, None), DESIGN.natural_frequency_rad_s,
                           DESIGN.damping)
    hz, zeta = fit_second_order(t, y, 0.0, 1.0, guess=(3.0, 0.7))
    return [{"axis": a, "identified_hz": hz, "identified_zeta": zeta} for a in
            ("phi", "theta", "psi")]


def test_fig4_is_not_applicable_through_a_stack_and_says_why():
    result = evaluate({}, (FIG4,), stack="px4")
    (check,) = result.checks
    assert check.applicable is False and check.passed is None
    assert NOT_THROUGH_A_STACK[4] in check.measured and "inertia" in check.measured
    assert result.all_passed  # not applicable is not a failure
    # without a stack the same figure with no flights is "not checked": a failure
    assert not evaluate({}, (FIG4,)).all_passed


def test_prediction_is_the_design_when_the_latency_vanishes():
    hz, zeta, tol = stack_attitude_prediction(DESIGN.natural_frequency_hz, DESIGN.damping,
                                              1e5)
    assert hz == pytest.approx(DESIGN.natural_frequency_hz, rel=IDENTIFICATION_REL_TOL)
    assert zeta == pytest.approx(DESIGN.damping, rel=IDENTIFICATION_REL_TOL)
    assert tol < IDENTIFICATION_REL_TOL


@pytest.mark.parametrize("delay_fraction", [0.0, 0.5, 1.0])
def test_stack_loop_passes_for_any_latency_within_a_period(delay_fraction):
    period = 1.0 / 50.0
    flights = {"steps": _steps_flight(_delayed_step(delay_fraction * period, period))}
    result = evaluate(flights, (), stack="ardupilot")
    loops = [lp for lp in result.loops if lp.loop.startswith("attitude")]
    assert [lp.loop for lp in loops] == ["attitude phi", "attitude theta", "attitude psi"]
    assert all(lp.passed for lp in loops), [lp.as_dict() for lp in loops]
    assert "through ardupilot" in loops[0].source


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


def test_paper_flies_a_stack_at_real_time_and_the_mission_s_rate(tmp_path, monkeypatch):
    """``paper --stack`` gives each ``qfsitl run --stack`` flight ``--stack-speed 1`` and
    the mission's own control rate (the paper's 250 Hz), not run's as-fast-as-possible at
    50 Hz (``qfsitl.apps.paper``: the setpoint latency); ``--stack-speed 0`` uncaps it."""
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
    for extra, speed in (([], "1.0"), (["--stack-speed", "0"], None)):
        args = parser.parse_args(["paper", "--stack", "px4", "--out", str(tmp_path), *extra])
        app.fly_process(MISSIONS / "steps_small.yaml", tmp_path / "run", args, STEPS)
        cmd = seen[-1]
        assert float(cmd[cmd.index("--rate") + 1]) == STEPS.controller.rate_hz == 250.0
        if speed is None:
            assert "--stack-speed" not in cmd
        else:
            assert cmd[cmd.index("--stack-speed") + 1] == speed
