"""The approach to the mission's start pose (``qfsitl.apps.offboard.approach``): the settle
rule, the navigator's leg as its reference, the decision "at the start already", and the
approach's loop flown in process against the simulated vehicle from the ground.

Figures: the settle rule is the offboard's (0.1 m, 0.1 m/s, 2 s), the stack companion's start
rule 1 cm, 2 cm/s; the leg's timing follows from the navigator's takeoff limits (a
trapezoid: d/v + v/a, or the yaw turn at its rate limit, whichever is longer); Fig. 5's PD
offset is g (m/m̂ - 1)/kp (missions/mass_low_pd.yaml).
"""

from __future__ import annotations

import math

import pytest

from qfsitl.apps.offboard import app, approach, companion
from qfsitl.apps.offboard.approach import (
    SETTLE_S,
    SETTLE_TIMEOUT_S,
    Approach,
    SettleRule,
    approach_config,
    approach_limits,
    at_start,
    start_rule,
)
from qfsitl.compose import blocks
from qfsitl.compose.vehicle import VehicleSetup
from qfsitl.control.controller import FlatnessController
from qfsitl.control.gains import PoleSpec, position_gains
from qfsitl.mission import load_mission
from sim_vehicle.flightstack.navigator import NavigatorConfig
from tests.conftest import MISSIONS

DT_S = 1.0 / load_mission(MISSIONS / "steps.yaml").controller.rate_hz  # a control period
START_M = (0.0, 0.0, 1.0)
ZERO = (0.0, 0.0, 0.0)


def _feed(rule: SettleRule, t0_s: float, t1_s: float, pos_m: tuple, vel_m_s: tuple = ZERO,
          target_m: tuple = START_M) -> list[bool]:
    """The rule's answers for one estimate per control period from t0 to t1 (exclusive)."""
    n = round((t1_s - t0_s) / DT_S)
    return [rule.update(t0_s + i * DT_S, pos_m, vel_m_s, target_m) for i in range(n)]


def test_the_rule_is_the_companions_one_definition() -> None:
    assert companion.start_rule is approach.start_rule and app.SettleRule is approach.SettleRule
    rule = SettleRule()
    assert (rule.pos_m, rule.vel_m_s, rule.hold_s) == (0.1, 0.1, 2.0)
    assert not hasattr(companion, "SETTLE_S")  # no second copy of the figures


def test_a_stack_companion_starts_the_mission_within_its_finest_bounds() -> None:
    """The companion's start rule: a residual that would not fit Fig. 3's 0.5 m steps (the
    missions' RMS bound, 2 % = 10 mm) does not start the mission, nor a speed whose
    transient (≈ v / ωn of the position loop) would be more; the 47 mm a PX4 flight once
    started with inside the 0.1 m rule is refused."""
    small = load_mission(MISSIONS / "steps_small.yaml")
    amplitude = 0.5
    bound_m = small.check.rms_fraction * amplitude
    rule = start_rule()
    assert rule.pos_m <= bound_m and rule.hold_s == SETTLE_S
    wn = 2 * math.pi * small.controller.position.natural_frequency_hz
    assert rule.vel_m_s / wn <= 1.5 * bound_m
    assert not any(_feed(rule, 0.0, 2 * SETTLE_S, (0.0, 0.0, 1.047)))
    assert any(_feed(SettleRule(), 0.0, 2 * SETTLE_S, (0.0, 0.0, 1.047)))  # the loose rule
    assert _feed(start_rule(), 0.0, 2 * SETTLE_S, (0.003, -0.004, 1.005))[-1]


def test_settled_after_two_unbroken_seconds_within_the_bounds() -> None:
    rule = SettleRule()
    near = (0.05, 0.0, 1.05)  # 0.071 m off
    answers = _feed(rule, 0.0, SETTLE_S + 2 * DT_S, near, (0.05, 0.05, 0.0))  # 0.071 m/s
    first = answers.index(True)
    assert first * DT_S == pytest.approx(SETTLE_S)  # not a period earlier
    assert all(answers[first:])


@pytest.mark.parametrize(("pos_m", "vel_m_s"), [
    ((0.0, 0.0, 1.1), ZERO),  # 0.1 m off: not within (strict)
    ((0.0, 0.0, 0.5), ZERO),  # far
    (START_M, (0.0, 0.0, 0.1)),  # at the pose, too fast
])
def test_outside_a_bound_never_settles(pos_m: tuple, vel_m_s: tuple) -> None:
    rule = SettleRule()
    assert not any(_feed(rule, 0.0, 3 * SETTLE_S, pos_m, vel_m_s))
    assert not rule.within


def test_one_sample_outside_starts_the_clock_again() -> None:
    rule = SettleRule()
    assert not any(_feed(rule, 0.0, 1.5, START_M))
    assert not rule.update(1.5, START_M, (0.2, 0.0, 0.0), START_M)  # a gust
    late = _feed(rule, 1.5 + DT_S, 1.5 + DT_S + SETTLE_S + DT_S, START_M)
    assert late.index(True) * DT_S == pytest.approx(SETTLE_S)  # 2 s from after the gust


def test_at_start_needs_settled_and_the_start_yaw() -> None:
    rule = SettleRule()
    _feed(rule, 0.0, SETTLE_S + DT_S, START_M)  # held at the start ("on the rail")
    assert at_start(rule, 0.0, 0.0)
    assert at_start(rule, math.radians(5.0), 0.0)  # within START_YAW_RAD
    assert not at_start(rule, math.radians(10.0), 0.0)  # the approach turns it
    assert at_start(rule, math.pi - 0.01, -math.pi + 0.01)  # wrapped: 1.1 deg apart
    brief = SettleRule()
    _feed(brief, 0.0, 1.0, START_M)  # within, but not for 2 s yet
    assert brief.within and not at_start(brief, 0.0, 0.0)
    ground = SettleRule()
    _feed(ground, 0.0, 3.0, ZERO)  # on the ground, 1 m below
    assert not ground.within and not at_start(ground, 0.0, 0.0)


def test_the_reference_is_the_navigators_takeoff_leg() -> None:
    cfg = NavigatorConfig()
    lim = approach_limits()
    assert lim.speed_up_m_s == cfg.takeoff_speed_m_s  # MPC_TKO_SPEED
    assert lim.acc_z_m_s2 == cfg.acc_z_m_s2
    plan = Approach.plan(10.0, ZERO, 0.0, START_M, 0.0)
    v, a = cfg.takeoff_speed_m_s, cfg.acc_z_m_s2
    assert plan.duration_s == pytest.approx(1.0 / v + v / a)  # trapezoid: v*v/a < d
    assert plan.reference(10.0) == (ZERO, ZERO, ZERO, 0.0)  # from where it is, at rest
    ts = [10.0 + i * DT_S for i in range(round(plan.duration_s / DT_S) + 1)]
    speeds = [math.dist(plan.reference(t)[1], ZERO) for t in ts]
    assert max(speeds) == pytest.approx(v)
    assert plan.reference(10.0 + plan.duration_s + DT_S) == (START_M, ZERO, ZERO, 0.0)
    assert not plan.arrived(10.0 + plan.duration_s - DT_S)
    assert plan.arrived(10.0 + plan.duration_s + 1e-9)
    turn = Approach.plan(0.0, ZERO, 0.0, START_M, math.radians(90.0))
    assert turn.duration_s == pytest.approx(90.0 / cfg.yaw_rate_deg_s)  # yaw is longer


def test_settled_counts_from_the_arrival_only() -> None:
    plan = Approach.plan(0.0, (0.0, 0.0, 0.95), 0.0, START_M, math.radians(90.0))  # 2 s turn
    rule = SettleRule()
    n = round((plan.duration_s + SETTLE_S) / DT_S)
    answers = [plan.settled(rule, i * DT_S, START_M, ZERO) for i in range(n + 1)]
    assert answers.index(True) * DT_S == pytest.approx(plan.duration_s + SETTLE_S)


def _fly_from_the_ground(mission_name: str, *, approach_loop: bool, duration_s: float
                         ) -> tuple[float | None, list[float]]:
    """The approach from the ground (``qfsitl vehicle`` without a mission: home, noisy
    sensors) to the mission's start, in process: (when settled or None, |error| per period)."""
    mission = load_mission(MISSIONS / f"{mission_name}.yaml")
    side = blocks.build_control_side(mission)
    ctrl = FlatnessController(approach_config(side.config), side.controller.estimates) \
        if approach_loop else side.controller
    ctrl.reset()
    setup = VehicleSetup()
    veh = setup.build_vehicle()
    n_sub = round(setup.physics_rate_hz / setup.control_rate_hz)
    start_m, _, _, start_psi = side.rows[0]
    meas = veh.measure()
    plan = Approach.plan(0.0, meas.pos_m, meas.euler_rad[2], start_m, start_psi)
    rule = SettleRule()
    errors = []
    for k in range(round(duration_s / side.dt_s)):
        t = k * side.dt_s
        meas = veh.measure()
        errors.append(math.dist(veh.state().pos_m, start_m))
        if plan.settled(rule, t, meas.pos_m, meas.vel_m_s):
            return t, errors
        p, v, a, psi = plan.reference(t)
        out = ctrl.update(p, v, a, psi, meas.pos_m, meas.vel_m_s, meas.euler_rad,
                          meas.omega_body_rad_s)
        veh.advance(out.omega_cmd_rad_s, n_sub)
    return None, errors


def _position_spec(mission_name: str) -> PoleSpec:
    """The mission's position-loop design (ωn, ζ)."""
    pos = load_mission(MISSIONS / f"{mission_name}.yaml").controller.position
    return PoleSpec(pos.natural_frequency_hz, pos.damping)


def test_nominal_approach_settles_as_the_reference_arrives() -> None:
    """Nominal estimates: feedforward linearization makes the tracking error zero but for
    noise and motor lag, so the rule's clock starts at the arrival: settled after the leg
    (1.17 s) + 2 s, within four time constants 1/(ζ ωn) of the mission's position loop, and
    then (truth, not the estimate) within the rule's radius."""
    spec = _position_spec("steps_short")
    leg = Approach.plan(0.0, ZERO, 0.0, START_M, 0.0).duration_s
    t, errors = _fly_from_the_ground("steps_short", approach_loop=True, duration_s=20.0)
    assert t is not None
    assert leg + SETTLE_S <= t <= leg + SETTLE_S + 4.0 / (spec.damping * spec.omega_n_rad_s)
    assert errors[-1] < SettleRule().pos_m


def test_approach_settles_with_fig5s_mass_estimate_where_pd_hangs_low() -> None:
    """missions/mass_low_pd.yaml: m̂ = 0.8 m, PD. Its own loop hangs g (m/m̂ - 1)/kp = 0.85 m
    below the start and never settles; the approach's loop (integral on every axis) settles
    there before the offboard's timeout. After 20 s (≈ 30 time constants 1/(ζ ωn)) the PD's
    transient is gone; the 5 % is the position sensor's noise on the last sample."""
    mission = load_mission(MISSIONS / "mass_low_pd.yaml")
    kp = position_gains(_position_spec("mass_low_pd"), integral=False).kp
    g_m_s2 = VehicleSetup().params.gravity_m_s2
    offset_m = g_m_s2 * (1 / mission.controller.estimates.mass_scale - 1) / kp
    t_pd, errors_pd = _fly_from_the_ground("mass_low_pd", approach_loop=False, duration_s=20.0)
    assert t_pd is None
    assert errors_pd[-1] == pytest.approx(offset_m, rel=0.05)
    leg = Approach.plan(0.0, ZERO, 0.0, START_M, 0.0).duration_s
    t, errors = _fly_from_the_ground("mass_low_pd", approach_loop=True,
                                     duration_s=leg + SETTLE_TIMEOUT_S)
    assert t is not None, min(errors)
    assert errors[-1] < SettleRule().pos_m
