"""Every rate derived from its one setting (issue 21): what happens once a simulated second
follows the mission's control rate, and the identification experiment steps its vehicle at
the mission's physics rate (not a default of its own). In process, no processes."""

from __future__ import annotations

import pytest

from qfsitl.compose import blocks
from qfsitl.compose.identification import identify_attitude_loop
from qfsitl.mission import Mission, load_mission
from sim_vehicle.params import VehicleParams
from tests.conftest import MISSIONS

STEPS = load_mission(MISSIONS / "steps.yaml")


def _with(mission: Mission, *, rate_hz: float | None = None,
          physics_rate_hz: float | None = None) -> Mission:
    """``mission`` with another control and/or physics rate."""
    ctrl = mission.controller.model_copy(update={"rate_hz": rate_hz or mission.controller.rate_hz})
    veh = mission.vehicle.model_copy(
        update={"physics_rate_hz": physics_rate_hz or mission.vehicle.physics_rate_hz})
    return mission.model_copy(update={"controller": ctrl, "vehicle": veh})


@pytest.mark.parametrize("rate_hz", [100.0, 200.0, 500.0])
def test_once_a_second_is_the_control_rate_in_periods(rate_hz: float) -> None:
    side = blocks.build_control_side(_with(STEPS, rate_hz=rate_hz))
    assert side.periods_per_s == round(rate_hz)
    ticks = sum(1 for k in range(side.n_steps) if k % side.periods_per_s == 0)
    assert ticks == pytest.approx(STEPS.duration_s, abs=1)  # one a simulated second


@pytest.mark.parametrize("physics_rate_hz", [1000.0, 2000.0])
def test_identification_steps_the_vehicle_at_the_missions_physics_rate(
        physics_rate_hz: float) -> None:
    """The designed attitude loop (4.24 Hz, ζ 1: §V, the mission's) whatever the physics
    rate: a vehicle stepped at a rate of its own would stretch the simulated time by the
    ratio of the two, and the loop would identify that much slower."""
    mission = _with(STEPS, physics_rate_hz=physics_rate_hz)
    wn_hz, zeta = identify_attitude_loop(mission, 0, 0.1, params=VehicleParams.default())
    design = mission.controller.attitude
    assert wn_hz == pytest.approx(design.natural_frequency_hz, rel=0.05)
    assert zeta == pytest.approx(design.damping, rel=0.05)
