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
    def sleep(s: float) -> None:
        slept.append(s)
        now[0] += s

    monkeypatch.setattr(pace_mod.time, "sleep", sleep)
    p = Pace(1.0)
    p.hold(0.0)
    now[0] += 2.0  # the clock stalled: 2 s of wall time for 0.1 s of simulated time
    p.hold(0.1)  # behind by 1.9 s > BEHIND_S: a new origin, no burst afterwards
    p.hold(0.2)  # 0.1 s ahead of the new origin: slept, capped
    assert slept == [pytest.approx(0.1)]
    p.restart()
    p.hold(5.0)  # a restart: a new origin, nothing slept
    assert len(slept) == 1


def test_a_hold_longer_than_one_sleep_is_slept_whole_and_a_stop_ends_it(monkeypatch) -> None:
    """A low speed (a period's hold above MAX_SLEEP_S) is held in full, in pieces; a stop
    (``stopped()``) ends the hold at the next piece."""
    now = [0.0]
    slept: list[float] = []

    def sleep(s: float) -> None:
        slept.append(s)
        now[0] += s

    monkeypatch.setattr(pace_mod.time, "monotonic", lambda: now[0])
    monkeypatch.setattr(pace_mod.time, "sleep", sleep)
    p = Pace(0.01)  # 4 ms of simulated time: 0.4 s of wall time
    p.hold(0.0)
    p.hold(0.004)
    assert now[0] == pytest.approx(0.4) and max(slept) <= pace_mod.MAX_SLEEP_S
    stop = [False]

    def stopped() -> bool:
        if len(slept) >= 6:
            stop[0] = True
        return stop[0]

    q = Pace(0.01, stopped=stopped)
    q.hold(0.0)
    q.hold(0.004)
    assert stop[0] and len(slept) == 6  # two pieces of this hold, then the stop
