"""``sim_vehicle.pace.Pace``: a simulated clock held to ``speed`` × the wall clock,
never made to catch up after it fell behind (PX4's ``--lockstep-speed``, the gate's real
time after a stand-down)."""

from __future__ import annotations

import time

import pytest

from sim_vehicle import pace as pace_mod
from sim_vehicle.pace import Pace


@pytest.mark.parametrize("speed", [1.0, 4.0])
def test_the_clock_runs_no_faster_than_the_speed(speed: float) -> None:
    p = Pace(speed)
    start = time.monotonic()
    t = 0.0
    while t < 0.4:  # 0.4 s of simulated time in 4 ms steps
        p.hold(t)
        t += 0.004
    p.hold(t)
    waited = time.monotonic() - start
    assert waited >= 0.4 / speed - 0.004  # a lower bound: the first hold sets the origin
    assert p.slept_s >= 0.4 / speed - 0.05  # (the loop's own time need not be slept)


def test_a_clock_far_behind_does_not_catch_up(monkeypatch) -> None:
    now = [100.0]
    slept: list[float] = []
    monkeypatch.setattr(pace_mod.time, "monotonic", lambda: now[0])
    monkeypatch.setattr(pace_mod.time, "sleep", slept.append)
    p = Pace(1.0)
    p.hold(0.0)
    now[0] += 2.0  # the clock stalled: 2 s of wall time for 0.1 s of simulated time
    p.hold(0.1)  # behind by 1.9 s > BEHIND_S: a new origin, no burst afterwards
    p.hold(0.2)  # 0.1 s ahead of the new origin: slept, capped
    assert slept == [pytest.approx(0.1)]
    p.restart()
    p.hold(5.0)  # a restart: a new origin, nothing slept
    assert len(slept) == 1
