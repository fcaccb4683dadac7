"""The companion gate's rule, in process (``sim_vehicle.bridge.companion_gate``): the simulated
clock is held while the companion is behind, released when it catches up, a dead companion
costs one counted timeout, bad times are refused and counted; and the wire between the
companion's ``GateReport`` and the vehicle's ``CompanionGate`` (loopback UDP, any free port).
"""

from __future__ import annotations

import math
import threading

import pytest

from qfsitl.apps.offboard.gate_report import GateReport
from qfsitl.mavlink import ports
from sim_vehicle.bridge.companion_gate import (
    GATE_AHEAD_PERIODS,
    INTERVALS,
    CompanionGate,
    GatedPartner,
    GateRule,
)
from sim_vehicle.lockstep import Lockstep

RATE_HZ = 50.0
DT = 1.0 / RATE_HZ
LIMIT = GATE_AHEAD_PERIODS * DT


def test_the_bound_lets_the_stack_run_on_but_never_reach_the_next_estimate() -> None:
    """1.5 periods past the newest answered estimate k-1: beyond estimate k (the companion
    works while the stack runs) and short of estimate k + 1 (sent before answer k)."""
    rule = GateRule.for_rate(RATE_HZ)
    assert rule.limit_s == pytest.approx(LIMIT) and rule.period_s == pytest.approx(DT)
    assert DT < rule.limit_s < 2 * DT


def test_the_gate_port_of_instances_0_and_1_is_their_own() -> None:
    """``vehicle_gate_port(N)``: no other UDP port of instance 0 or 1 (qfsitl's, PX4's API
    and GCS links) is it."""
    gate = {ports.vehicle_gate_port(n) for n in (0, 1)}
    others = {f(n) for n in (0, 1) for f in (ports.offboard_port, ports.vehicle_offboard_port,
                                             ports.vehicle_gcs_port, ports.gcs_port,
                                             ports.ardupilot_json_port)}
    assert len(gate) == 2 and not gate & others


def test_idle_until_the_first_answer() -> None:
    """No companion has answered: the clock runs free (a bridged vehicle alone, the boot)."""
    rule = GateRule.for_rate(RATE_HZ)
    assert not rule.holds(1e6)
    assert rule.answered(10.0, 10.5)
    assert rule.engaged


def test_held_while_behind_released_when_caught_up() -> None:
    rule = GateRule.for_rate(RATE_HZ)
    rule.answered(10.0, 10.0)
    assert not rule.holds(10.0 + LIMIT)  # up to the bound: runs on
    assert rule.holds(10.0 + LIMIT + 0.004)  # one step beyond it: held
    assert rule.answered(10.0 + DT, 10.0 + LIMIT)  # the next answer comes
    assert not rule.holds(10.0 + LIMIT + 0.004)
    assert rule.holds(10.0 + DT + LIMIT + 0.001)
    assert rule.counters["gate_refused"] == 0 and rule.counters["gate_late"] == 0


def test_a_stack_streaming_slower_than_asked_is_not_held_short_of_its_next_estimate() -> None:
    """The companion asked for 50 Hz, the stack sends 25 Hz: after a few intervals the
    period is the stack's (the upper quartile of the intervals), and the clock reaches the
    next estimate."""
    rule = GateRule.for_rate(RATE_HZ)
    t = 10.0
    for _ in range(INTERVALS + 1):  # the first engages the gate: no interval yet
        rule.answered(t, t)
        t += 2 * DT
    assert rule.period_s == pytest.approx(2 * DT) and rule.limit_s == pytest.approx(3 * DT)
    assert not rule.holds(t - 2 * DT + 2 * DT)  # the next estimate's time: not held
    assert rule.counters["gate_period_us"] == round(2 * DT * 1e6)


def test_one_long_interval_does_not_move_the_period() -> None:
    rule = GateRule.for_rate(RATE_HZ)
    for k in range(8):
        rule.answered(10.0 + k * DT, 10.0 + k * DT)
    rule.answered(10.0 + 12 * DT, 10.0 + 12 * DT)  # a gap (a timeout, a lost estimate)
    assert rule.period_s == pytest.approx(DT)


def test_an_answer_later_than_a_period_is_counted_late_with_its_lag() -> None:
    rule = GateRule.for_rate(RATE_HZ)
    rule.answered(10.0, 10.0)
    rule.answered(10.0 + DT, 10.0 + DT + 0.010)  # within the period: on time
    assert rule.counters["gate_late"] == 0 and rule.counters["gate_max_lag_ms"] == 10
    rule.answered(10.0 + 2 * DT, 10.0 + 4 * DT)  # two periods after its estimate
    assert rule.counters["gate_late"] == 1 and rule.counters["gate_max_lag_ms"] == 40


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 9.0, 10.0 + 2 * LIMIT])
def test_bad_times_are_refused_and_counted(bad: float) -> None:
    """NaN, infinite, back in time, or beyond the clock by more than the bound (an estimate
    the stack has not made): refused, the newest answer holds."""
    rule = GateRule.for_rate(RATE_HZ)
    rule.answered(9.5, 10.0)
    rule.answered(10.0, 10.0)
    assert not rule.answered(bad, 10.0)
    assert rule.counters["gate_refused"] == 1
    assert rule.answered_s == 10.0 and rule.holds(10.0 + LIMIT + 0.001)


def test_a_timeout_idles_the_gate_until_a_newer_answer() -> None:
    rule = GateRule.for_rate(RATE_HZ)
    rule.answered(10.0, 10.0)
    rule.timed_out()
    assert rule.counters["gate_timeouts"] == 1 and not rule.holds(100.0)
    rule.answered(10.0, 100.0)  # the same answer again: still idle
    assert not rule.holds(100.0)
    rule.answered(99.99, 100.0)  # progress: gating again
    assert rule.engaged and rule.holds(99.99 + LIMIT + 0.001)
    assert rule.counters["gate_late"] == 0  # an idle gate's first answer has no lag


def test_answers_an_idle_gate_heard_late_have_no_lag() -> None:
    """An idle gate looks at its socket on the wall clock: what it finds there came earlier
    than it is heard, its lag is not the companion's."""
    rule = GateRule.for_rate(RATE_HZ)
    rule.answered(10.0, 10.5, timed=False)
    rule.answered(10.02, 10.5, timed=False)
    assert rule.engaged and rule.counters["gate_late"] == 0
    assert rule.counters["gate_max_lag_ms"] == 0


def test_answers_to_estimates_sent_before_the_gate_engaged_have_no_lag_of_the_gate_s() -> None:
    """The gate engages at its first answer with the clock wherever the free-running stack
    got (10.1 s here); the estimates stamped up to there were sent unheld, and the
    companion may answer one of them next (10.06 s, 40 ms before the clock: more than the
    bound, but not the gate's): counted ``gate_untimed``, not as a lag. The first estimate
    sent under the gate has its lag, and the stamp of the largest is kept."""
    rule = GateRule.for_rate(RATE_HZ)
    rule.answered(10.0, 10.1, timed=False)  # the idle gate's look: it engages at 10.1
    assert rule.answered(10.06, 10.1)
    c = rule.counters
    assert c["gate_untimed"] == 1 and c["gate_max_lag_ms"] == 0 and c["gate_late"] == 0
    assert rule.answered(10.12, 10.13)  # sent after the engagement, held by the gate
    assert c["gate_max_lag_ms"] == 10 and c["gate_max_lag_at_ms"] == 10120
    assert c["gate_untimed"] == 1


def test_a_release_idles_the_gate() -> None:
    rule = GateRule.for_rate(RATE_HZ)
    rule.answered(10.0, 10.0)
    rule.released()
    assert not rule.holds(50.0) and rule.counters["gate_releases"] == 1


# --- the wire: GateReport (the companion) -> CompanionGate (the vehicle) ------------------

@pytest.fixture
def wire():
    """A vehicle's gate on a free loopback port and a companion's report aimed at it."""
    gate = CompanionGate(GateRule.for_rate(RATE_HZ), port=0, timeout_s=5.0)
    report = GateReport(0, at_rate=0)  # reporting from start() on
    report.address = gate.address
    yield gate, report
    report.close()
    gate.close()


def _settle(gate: CompanionGate, t_s: float) -> None:
    """Wait for what was sent to arrive (loopback: within the select)."""
    import select
    select.select([gate.sock], [], [], 1.0)
    gate.drain(t_s)


def test_reports_only_between_start_and_release_and_each_time_once(wire) -> None:
    gate, report = wire
    report.done(1000)  # before start: nothing
    report.start()
    report.done(2000)
    report.done(2000)  # again: nothing
    report.done(1990)  # older: nothing
    _settle(gate, 2.0)
    assert gate.counters["gate_messages"] == 1 and gate.rule.answered_s == pytest.approx(2.0)
    report.release()
    report.done(3000)  # after release: nothing
    _settle(gate, 2.0)
    assert gate.counters["gate_releases"] == 1 and not gate.rule.engaged
    assert report.counters() == {"reports": 1, "waits": 0, "errors": 0}


def test_reports_begin_once_the_estimates_come_at_the_control_rate() -> None:
    """ArduCopter, asked at the take-off for a 250 Hz stream, sent ≈ 30 Hz for a while: the
    companion starts reporting only after AT_RATE intervals in a row at its rate (a gate
    engaged on the slow stream never let the next estimate out)."""
    from qfsitl.apps.offboard.gate_report import AT_RATE

    gate = CompanionGate(GateRule.for_rate(250.0), port=0, timeout_s=5.0)
    report = GateReport(0, period_ms=4.0)
    report.address = gate.address
    try:
        report.start()
        t = 10_000
        for _ in range(20):  # the slow stream: nothing reported
            t += 33
            report.done(t)
        _settle(gate, t * 1e-3)
        assert gate.counters["gate_messages"] == 0 and not report.active
        for _ in range(AT_RATE):  # at the rate: reported from the AT_RATE-th interval on
            t += 4
            report.done(t)
        _settle(gate, t * 1e-3)
        assert report.active and gate.counters["gate_messages"] == 1
        assert gate.rule.answered_s == pytest.approx(t * 1e-3)
    finally:
        report.close()
        gate.close()


def test_after_a_stand_down_the_clock_is_held_to_real_time(wire) -> None:
    """The companion left the loop (mission over): the stack's clock runs on no faster than
    the wall clock, so a stack that could run ten times faster leaves the companion the CPU
    for its files; a dead companion's timeout is not a stand-down (the clock runs free)."""
    import time

    gate, report = wire
    report.start()
    report.done(2000)
    _settle(gate, 2.0)
    report.release()
    _settle(gate, 2.0)
    assert gate.rule.stood_down and not gate.rule.engaged
    start = time.monotonic()
    t = 2.0
    while t < 2.2:  # 0.2 s of stack time in 4 ms steps
        t += 0.004
        gate.hold(t, t - 0.004)
    waited = time.monotonic() - start
    assert waited >= 0.2 - 0.004 - 0.002  # the first step only sets the pace's origin
    assert gate.counters["gate_paced_ms"] >= 150 and gate.counters["gate_waits"] == 0
    report.start()  # a companion back in the loop: lockstep again, unpaced
    report.done(2200)
    _settle(gate, 2.2)
    assert gate.rule.engaged and not gate.rule.stood_down


def test_a_timeout_is_no_stand_down_the_clock_runs_free() -> None:
    rule = GateRule.for_rate(RATE_HZ)
    rule.answered(10.0, 10.0)
    rule.timed_out()
    rule.released()  # a release heard after the timeout: the companion was not gating
    assert not rule.stood_down


def test_hold_waits_for_the_companion_s_answer(wire) -> None:
    """The clock is held at 2.0 s + the bound + a step until the companion reports 2.02 s."""
    gate, report = wire
    report.start()
    report.done(2000)
    _settle(gate, 2.0)
    t_next = 2.0 + LIMIT + 0.004
    timer = threading.Timer(0.02, report.done, args=(2020,))
    timer.start()
    gate.hold(t_next, t_next - 0.004)
    timer.join()
    c = gate.counters
    assert c["gate_waits"] == 1 and c["gate_timeouts"] == 0
    assert gate.rule.answered_s == pytest.approx(2.02) and not gate.rule.holds(t_next)


def test_a_dead_companion_costs_one_counted_timeout(wire) -> None:
    gate, report = wire
    gate.timeout_s = 0.05
    report.start()
    report.done(2000)
    _settle(gate, 2.0)
    gate.hold(3.0, 2.996)  # nobody answers
    gate.hold(3.004, 3.0)  # idle now: no second wait
    assert gate.counters["gate_waits"] == 1 and gate.counters["gate_timeouts"] == 1


def test_a_companion_waiting_while_held_gives_the_clock_one_step(wire) -> None:
    """The stack's next estimate lies beyond the bound (its stream came late): the
    companion, done and waiting, says so again, and the held clock gets a step more."""
    gate, report = wire
    report.start()
    report.done(2000)
    _settle(gate, 2.0)
    report.waiting()  # before the hold: only a repeat, no period more
    _settle(gate, 2.0)
    assert gate.rule.extra_s == 0.0
    t_next = 2.0 + LIMIT + 0.004
    timer = threading.Timer(0.02, report.waiting)
    timer.start()
    gate.hold(t_next, t_next - 0.004)
    timer.join()
    c = gate.counters
    assert c["gate_waiting"] == 1 and c["gate_timeouts"] == 0 and c["gate_waits"] == 1
    assert not gate.rule.holds(t_next) and gate.rule.holds(t_next + 0.001)  # one step more
    report.done(2040)  # the next answer: the bound is the plain one again
    _settle(gate, 2.05)
    assert gate.rule.extra_s == 0.0 and gate.rule.holds(2.04 + LIMIT + 0.001)


def test_waiting_gives_at_most_a_quarter_period() -> None:
    rule = GateRule.for_rate(RATE_HZ)
    rule.answered(10.0, 10.0)
    for _ in range(20):
        rule.waiting(0.004)
    assert rule.extra_s == pytest.approx(0.25 * DT)
    assert rule.holds(10.0 + LIMIT + 0.25 * DT + 0.001)


def test_a_stream_slower_than_the_period_grows_the_period_not_a_crawl() -> None:
    """ArduCopter at 250 Hz streamed ≈ 30 Hz now and then: a clock held 1.75 periods past
    each answer never reached the next estimate. A waiting companion's quarter period given,
    a hold past WAIT_GROW_S doubles the period until the next estimate is in reach; the
    answers' intervals then set it again. A shorter wait (a loaded PX4's) gives no more."""
    from sim_vehicle.bridge.companion_gate import WAIT_GROW_S

    rule = GateRule.for_rate(250.0)
    t = 10.0
    rule.answered(t, t)
    for waited in (0.02, 0.25, 0.9):
        rule.waiting(0.001, waited)
    assert rule.counters["gate_grown"] == 0 and rule.period_s == pytest.approx(0.004)
    next_estimate = t + 0.032
    for _ in range(10):
        if not rule.holds(next_estimate):
            break
        for waited in (0.02, 0.04, WAIT_GROW_S + 0.01):
            rule.waiting(0.001, waited)
    assert not rule.holds(next_estimate)  # in reach
    assert rule.counters["gate_grown"] == 3 and rule.period_s == pytest.approx(0.032)
    for k in range(1, 12):  # the stream at its rate again: the period back to 4 ms
        rule.answered(t + 0.032 + 0.004 * k, t + 0.032 + 0.004 * k)
    assert rule.period_s == pytest.approx(0.004)


def test_watch_only_never_holds_but_counts_the_lag(wire) -> None:
    """``--companion-gate watch``: the clock runs on; the answer to 2.1 s, heard with the
    stack at 2.15 s, lagged 50 ms (more than a period: late)."""
    gate, report = wire
    gate.hold_enabled = False
    report.start()
    report.done(2000)
    _settle(gate, 2.0)
    gate.hold(2.5, 2.496)  # far ahead, nothing new: no wait
    report.done(2100)
    import select
    select.select([gate.sock], [], [], 1.0)
    gate.hold(2.154, 2.15)
    c = gate.counters
    assert c["gate_waits"] == 0 and c["gate_max_lag_ms"] == 50 and c["gate_late"] == 1


def test_garbage_on_the_gate_port_is_dropped_never_raised(wire) -> None:
    gate, report = wire
    assert report.sock is not None
    for junk in (b"", b"\xfd", b"\xfd" * 300, bytes(range(256))):
        report.sock.sendto(junk, gate.address)
    _settle(gate, 1.0)
    assert not gate.rule.engaged and gate.counters["gate_messages"] == 0


class _Bridge:
    """The least of a bridge (``Partner``): counts what the process asks of it."""

    rule = Lockstep(math.inf)
    wall_period_s = 0.004
    lockstep = True

    def __init__(self) -> None:
        self.t_s = 0.0
        self.calls: list[str] = []

    def time_s(self, k: int) -> float:
        return self.t_s

    def send_state(self) -> None:
        self.calls.append("send")

    def wall_duties(self, now: float, wall_s: float) -> float:
        return math.inf

    def answered(self) -> bool:
        return True

    def poll(self, timeout_s: float) -> None:
        pass

    def resend(self) -> None:
        pass

    def timed_out(self) -> None:
        pass

    def paced(self) -> None:
        pass

    def command(self) -> None:
        return None

    def status(self) -> dict[str, object]:
        return {"lockstep": True}

    def counters(self) -> dict[str, int]:
        return {"steps": 0}

    def close(self) -> None:
        self.calls.append("close")


def test_the_gated_bridge_holds_before_the_stack_gets_the_state(wire) -> None:
    gate, report = wire
    bridge = _Bridge()
    partner = GatedPartner(bridge, gate)
    holds: list[tuple[float, float]] = []
    partner._hold = lambda t_s, given_s: holds.append((t_s, given_s))
    bridge.t_s = 1.0
    partner.send_state()
    bridge.t_s = 1.004
    partner.send_state()
    assert holds == [(1.0, -math.inf), (1.004, 1.0)] and bridge.calls == ["send", "send"]
    report.start()
    report.done(1000)
    _settle(gate, 1.0)  # what the idle gate's wall-clock look would hear
    assert partner.wall_duties(0.0, 0.0) == pytest.approx(0.01)
    counters = partner.counters()
    assert counters["steps"] == 0 and "gate_waits" in counters
    partner.close()
    assert bridge.calls[-1] == "close"
