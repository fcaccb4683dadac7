"""The companion in the lockstep: the bridged stack's clock waits for the companion.

``qfsitl run --stack`` flies a real flight stack in lockstep with the bridge (the stack's
clock is the simulator's, as fast as both go) and a companion (``qfsitl offboard --stack``)
that answers the stack's estimates on the wall clock. Without a gate, a loaded machine
delays the companion in wall time while the stack runs on: its answers come periods late
in simulated time and the closed loop changes with the machine's load. The gate puts the
companion in the lockstep: the simulated clock may not run more than ``limit_s`` ahead of
the newest estimate the companion has answered.

**The bound.** The design has the companion answer each estimate within one control period
``dt``: the answer to estimate k (stack time T_k) is due when estimate k + 1 (T_k + dt) is.
The gate holds the clock at most ``GATE_AHEAD_PERIODS`` = 1.5 periods ahead of the newest
answered estimate T_k-1: the stack may run on while the companion computes answer k, up to
T_k + dt/2, and never reaches T_k + dt, where it would send estimate k + 1 before answer k
is in. So the companion has one estimate to answer at a time (it skips none, whatever the
load), and each answer comes about half a period after its estimate at the latest, plus the
stamps' jitter (seen ≤ 21 ms at 50 Hz) — the slack: more than that jitter (ms stamps, the
stack's stream scheduling), less than a period (no estimate is ever skipped). Slower
companions cost wall time, not simulated time.

**The wire.** After each estimate it is done with (answered, or dropped as a duplicate), the
companion sends ``SYSTEM_TIME`` to ``vehicle_gate_port(N)``: the companion's clock in the
lockstep is the stack's, so ``time_boot_ms`` is the stack time of that estimate (the
estimate's own ``time_boot_ms``) and ``time_unix_usec`` 0 (not known). When it leaves the
loop (mission over, mode lost, stopped) it sends a ``HEARTBEAT`` with ``system_status``
MAV_STATE_STANDBY: the gate stands down until the next ``SYSTEM_TIME``, and until then holds
the clock to real time (``gate_paced_ms``): nothing flies the stack faster any more, and a
stack running on as fast as it can would take the two cores from the companion writing its
files (PX4's files took 2.8 s so, against ArduCopter's 1.0 s). While it waits with
nothing new (20 ms of wall time), it sends the newest time again: heard while the gate holds
the stack, that says the stack's next estimate may lie beyond the bound (its stream came
late: PX4's at 250 Hz), and the clock gets one step more (``gate_waiting``), up to a quarter
period in all, instead of sitting out the timeout. A step, not a period: a loaded PX4 can
also be slow to send an estimate that is due (seen 0.1-0.25 s), and a period more then let
the next one out before the answer; a quarter period is less than the shortest interval
between estimates, so each answer still comes within the bound of the one before. Stack time
is the bridge's simulated time for both stacks (PX4: ``time_boot_ms`` = hrt time = the
HIL_SENSOR ``time_usec`` that set it; ArduPilot: ``AP_HAL::millis`` = the JSON ``timestamp``
sum): ``t_s = time_boot_ms / 1000``.

**The rule** (``GateRule``, no sockets): idle until the first ``SYSTEM_TIME`` (a bridged
vehicle with no companion, and the stack's boot, run as before); then, before the stack is
given the state at ``t_s``, hold while ``t_s - answered_s > limit_s``: busy-poll the gate's
socket ``spin_s``, then block on it. The period is the companion's control period or, if
longer, the upper quartile of the intervals between its last answered estimates: a stack
that streams its estimate slower than asked is not held short of its next one. A hold that
sees no progress for ``timeout_s`` of wall time gives up (``gate_timeouts``: a dead
companion never freezes the vehicle) and the gate idles until a ``SYSTEM_TIME`` newer than
the one it had. A time that goes back, or lies more than ``limit_s`` after the clock (the
companion cannot have answered an estimate the stack has not made), is refused and counted;
nothing raises.

Counters (in the vehicle's counters line): ``gate_messages``, ``gate_refused``,
``gate_releases``, ``gate_waits``, ``gate_timeouts``, ``gate_wait_ms`` (wall ms held),
``gate_waiting`` (steps a waiting companion gave), ``gate_paced_ms`` (wall ms held to
real time after a stand-down), ``gate_grown`` (periods doubled for a
stream slower than the period: ``WAIT_GROW_S``), ``gate_late`` (answers that came more
than a period after their estimate), ``gate_max_lag_ms`` (the largest lag of an answer,
simulated ms after its estimate, measured to a physics step once an answer is half a period
old) and ``gate_max_lag_at_ms`` (that estimate's stack time), ``gate_untimed`` (answers
whose lag is not the gate's: their estimates were stamped before the clock the gate
engaged at, sent while the stack ran free) and ``gate_period_us`` (the period in force at the end).

``GatedPartner`` wraps a bridge (``sim_vehicle.links.contract.Partner``): the process's loop
is unchanged, the gate holds in ``send_state`` before the bridge hands the stack the state.
With ``hold`` False the gate only watches (counts lags, never holds): the comparison figure.
"""

from __future__ import annotations

import math
import select
import socket
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.lean import Layout
from qfsitl.mavlink.lean_stream import FrameReader
from qfsitl.mavlink.ports import LOOPBACK, vehicle_gate_port
from sim_vehicle.links.contract import Partner, Step
from sim_vehicle.lockstep import SPIN_S
from sim_vehicle.pace import Pace

#: the clock runs at most this many control periods ahead of the newest answered estimate
GATE_AHEAD_PERIODS = 1.5
#: wall s a hold waits without progress before the vehicle runs on (and counts it)
GATE_TIMEOUT_S = 1.0
#: the most a waiting companion gives the clock beyond the bound, in periods: less than the
#: shortest interval between estimates (half a period and more), so that an answer still
#: comes within the bound of the one before (and the next estimate but one stays held)
WAITING_CAP_PERIODS = 0.25
#: a hold that has given a waiting companion its quarter period and still waits this long
#: [wall s] takes the stream for slower than the period and doubles the period (up to
#: ``MAX_PERIOD_S``; the intervals of the answers that follow set it again): ArduCopter at
#: ``paper --stack``'s 250 Hz streamed its estimate at ≈ 30 Hz now and then, and a clock
#: held 1.75 periods past each answer never let the next one out (it crawled at 1 ms of
#: stack time per 20 ms of wall time). Long: a loaded PX4 takes 0.1-1 s to send an estimate
#: already due, and a period grown then let the stack run ahead of the companion
WAIT_GROW_S = 3.0
MAX_PERIOD_S = 1.0
#: the longest single blocking wait of a hold (a stop is seen within it)
_MAX_POLL_S = 0.1
_READ = 4096
#: an idle gate looks at its socket this often [wall s]: a companion's first answer is
#: heard within it
LOOK_S = 0.01
SYSTEM_TIME = Layout(mavlink.MAVLink_system_time_message)
HEARTBEAT = Layout(mavlink.MAVLink_heartbeat_message)
#: the gate's counters, in the vehicle's counters line
GATE_COUNTER_NAMES: tuple[str, ...] = (
    "gate_messages", "gate_refused", "gate_releases", "gate_waits", "gate_timeouts",
    "gate_wait_ms", "gate_waiting", "gate_paced_ms", "gate_grown", "gate_late", "gate_max_lag_ms",
    "gate_max_lag_at_ms", "gate_untimed", "gate_period_us",
)
#: the period is the ``INTERVAL_RANK``-th shortest of the last ``INTERVALS`` intervals
#: between answered estimates (their upper quartile: a stream that alternates two intervals,
#: PX4's at 250 Hz 4 and 8 ms, is held to the longer; one gap moves nothing)
INTERVALS = 9
INTERVAL_RANK = 6


@dataclass
class GateRule:
    """The gate's rule, no sockets: simulated times in s, the stack's clock = the bridge's.

    ``nominal_period_s``: the companion's control period. The period the rule uses,
    ``period_s``, is that or, if longer, the upper quartile of the last ``INTERVALS``
    intervals between answered estimates (a stack that streams its estimate slower than the
    companion asked would otherwise be held short of its next one until the timeout). ``limit_s`` =
    ``ahead_periods`` × ``period_s``: how far the clock may run ahead of the newest answered
    estimate; an answer later than ``period_s`` after its estimate counts ``gate_late``."""

    nominal_period_s: float
    ahead_periods: float = GATE_AHEAD_PERIODS
    answered_s: float = -math.inf  # the newest answered estimate's stack time
    engaged_at_s: float = -math.inf  # the clock when the gate engaged last
    extra_s: float = 0.0  # periods the waiting companion gave the clock beyond the bound
    engaged: bool = False  # a companion is gating (else the clock runs free)
    stood_down: bool = False  # the companion gating last left the loop: real time
    counters: dict[str, int] = field(
        default_factory=lambda: dict.fromkeys(GATE_COUNTER_NAMES, 0))
    intervals: deque[float] = field(default_factory=lambda: deque(maxlen=INTERVALS))

    def __post_init__(self) -> None:
        self._set_period(self.nominal_period_s)

    @classmethod
    def for_rate(cls, control_rate_hz: float,
                 ahead_periods: float = GATE_AHEAD_PERIODS) -> GateRule:
        """The rule of a companion at ``control_rate_hz`` [Hz]."""
        return cls(1.0 / control_rate_hz, ahead_periods)

    def _set_period(self, period_s: float) -> None:
        self.period_s = period_s
        self.limit_s = self.ahead_periods * period_s
        #: an answer is looked for once the newest answered estimate is this old: half a
        #: period before the next estimate is due (2 periods less the limit), so its lag is
        #: measured to a step from then on
        self.look_s = max(2.0 * period_s - self.limit_s, 0.0)
        self.counters["gate_period_us"] = round(period_s * 1e6)

    def holds(self, t_s: float) -> bool:
        """The stack may not be given the state at ``t_s`` [s] yet."""
        return self.engaged and t_s - self.answered_s > self.limit_s + self.extra_s

    def waiting(self, step_s: float, waited_s: float = 0.0) -> None:
        """The companion, held, says it is done with the newest estimate and waits for the
        next: the stack may not have sent it within the bound (its stream came late). One
        more step of ``step_s`` [s] for the clock (``extra_s``, until the next answer; at
        most ``WAITING_CAP_PERIODS``), counted ``gate_waiting``; once that is given and the
        hold has lasted ``waited_s`` > ``WAIT_GROW_S`` of wall time, the period doubles
        (``gate_grown``): the stream is slower than it."""
        self.counters["gate_waiting"] += 1
        cap = WAITING_CAP_PERIODS * self.period_s
        if self.extra_s >= cap and waited_s > WAIT_GROW_S and self.period_s < MAX_PERIOD_S:
            self.counters["gate_grown"] += 1
            self._set_period(min(2.0 * self.period_s, MAX_PERIOD_S))
            return
        self.extra_s = min(self.extra_s + step_s, cap)

    def answered(self, t_answer_s: float, t_s: float, timed: bool = True) -> bool:
        """The companion is done with the estimate of stack time ``t_answer_s`` [s], heard
        when the clock is at ``t_s`` [s]; False if refused (not finite, back in time, or
        beyond the clock by more than ``limit_s``). ``timed`` False: heard by an idle gate's
        look, later than it came (its lag is not counted)."""
        c = self.counters
        c["gate_messages"] += 1
        if not (math.isfinite(t_answer_s) and t_answer_s <= t_s + self.limit_s):
            c["gate_refused"] += 1
            return False
        if t_answer_s < self.answered_s:
            c["gate_refused"] += 1
            return False
        if t_answer_s > self.answered_s:
            if self.engaged:
                self._interval(t_answer_s - self.answered_s)
                if timed and t_answer_s <= self.engaged_at_s:
                    c["gate_untimed"] += 1  # its estimate came while the clock ran free
                elif timed:
                    lag_s = t_s - t_answer_s
                    lag_ms = round(lag_s * 1e3)
                    if lag_ms > c["gate_max_lag_ms"]:
                        c["gate_max_lag_ms"] = lag_ms
                        c["gate_max_lag_at_ms"] = round(t_answer_s * 1e3)
                    if lag_s > self.period_s + 1e-9:
                        c["gate_late"] += 1
            else:
                self.engaged_at_s = t_s  # estimates stamped up to here were not held
            self.engaged = True  # (again, after a release or a timeout)
            self.stood_down = False
            self.extra_s = 0.0
        self.answered_s = t_answer_s
        return True

    def _interval(self, interval_s: float) -> None:
        """One more interval between answered estimates: the period anew."""
        ivs = self.intervals
        ivs.append(interval_s)
        if len(ivs) < INTERVALS:  # a few are not the stream's period yet
            return
        period = max(self.nominal_period_s, sorted(ivs)[INTERVAL_RANK])
        if period != self.period_s:
            self._set_period(period)

    def released(self) -> None:
        """The companion left the loop: idle until its next answer, the clock held to real
        time until then (``stood_down``; not after a timeout, whose companion may be slow,
        not gone)."""
        self.counters["gate_releases"] += 1
        self.stood_down = self.stood_down or self.engaged
        self.engaged = False

    def timed_out(self) -> None:
        """A hold saw no progress for the timeout: idle until the next answer."""
        self.counters["gate_timeouts"] += 1
        self.engaged = False


class CompanionGate:
    """The rule on a UDP socket (``vehicle_gate_port(instance)``, loopback): ``hold(t_s)``
    before the stack is given the state at ``t_s``; ``hold`` False: watch only."""

    def __init__(self, rule: GateRule, instance: int = 0, port: int | None = None,
                 hold: bool = True, timeout_s: float = GATE_TIMEOUT_S,
                 spin_s: float = SPIN_S) -> None:
        self.rule = rule
        self.hold_enabled = hold
        self.timeout_s = timeout_s
        self.spin_s = spin_s
        self.stopped: Callable[[], bool] = lambda: False
        self.reader = FrameReader((SYSTEM_TIME, HEARTBEAT))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, vehicle_gate_port(instance) if port is None else port))
        self.sock.setblocking(False)
        self.address: tuple[str, int] = self.sock.getsockname()
        #: the real-time pace after a stand-down (restarted at each stand-down)
        self._pace = Pace(1.0)

    @property
    def counters(self) -> dict[str, int]:
        """The rule's counters (the live dict)."""
        return self.rule.counters

    def drain(self, t_s: float, holding: bool = False, step_s: float = 0.0,
              waited_s: float = 0.0) -> bool:
        """Read every waiting datagram, the clock at ``t_s`` [s]; True if one answered or
        (``holding``: heard during a hold, which has lasted ``waited_s`` of wall time) said
        it waits."""
        progress = False
        rule = self.rule
        timed = rule.engaged  # an idle gate hears answers late: their lags are not measured
        while True:
            try:
                data = self.sock.recv(_READ)
            except OSError:  # BlockingIOError: nothing (more) waiting
                return progress
            msg: Any
            for msg in self.reader.feed(data):
                if msg.get_msgId() == SYSTEM_TIME.msgid:
                    t_answer = msg.time_boot_ms * 1e-3
                    if holding and rule.engaged and t_answer == rule.answered_s:
                        rule.waiting(step_s, waited_s)  # the same again, held: it waits
                        progress = True
                        continue
                    before = rule.answered_s
                    if rule.answered(t_answer, t_s, timed) and rule.answered_s > before:
                        progress = True
                elif msg.system_status != mavlink.MAV_STATE_ACTIVE:
                    rule.released()
                    self._pace.restart()  # real time from the stand-down on

    def hold(self, t_s: float, given_s: float) -> None:
        """Before the state at ``t_s`` [s] goes to the stack, whose clock is at ``given_s``
        [s] (the state given last; an answer's lag is measured on it): wait while the rule
        holds (watch only: just take the answers), giving up after ``timeout_s`` without
        progress."""
        rule = self.rule
        if not rule.engaged:
            if rule.stood_down and self.hold_enabled:
                self._pace.hold(t_s)
                rule.counters["gate_paced_ms"] = round(self._pace.slept_s * 1e3)
            return
        if t_s - rule.answered_s <= rule.look_s:  # the fast path: nothing due yet
            return
        self.drain(given_s)
        if not self.hold_enabled or not rule.holds(t_s):
            return
        c = rule.counters
        c["gate_waits"] += 1
        step_s = t_s - given_s if t_s - given_s < rule.period_s else rule.period_s
        start = time.monotonic()
        spin_end = time.perf_counter() + self.spin_s
        while time.perf_counter() < spin_end:
            self.drain(given_s)
            if not rule.holds(t_s):
                c["gate_wait_ms"] += round((time.monotonic() - start) * 1e3)
                return
        limit = time.monotonic() + self.timeout_s
        while rule.holds(t_s) and not self.stopped():
            left = limit - time.monotonic()
            if left <= 0.0:
                rule.timed_out()
                break
            try:
                select.select([self.sock], [], [], min(left, _MAX_POLL_S))
            except (OSError, ValueError):
                break
            if self.drain(given_s, True, step_s, time.monotonic() - start):
                limit = time.monotonic() + self.timeout_s  # progress: the timeout anew
        c["gate_wait_ms"] += round((time.monotonic() - start) * 1e3)

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()


class GatedPartner:
    """A bridge (``Partner``) with the companion gate: everything is the bridge's but
    ``send_state``, which holds first, and the counters, which add the gate's."""

    def __init__(self, inner: Partner, gate: CompanionGate) -> None:
        self.inner = inner
        self.gate = gate
        self.rule = inner.rule
        self.wall_period_s = inner.wall_period_s
        self.time_s = inner.time_s
        self._wall_duties = inner.wall_duties
        self.answered = inner.answered
        self.poll = inner.poll
        self.resend = inner.resend
        self.timed_out = inner.timed_out
        self.paced = inner.paced
        self.command: Callable[[], Step | None] = inner.command
        self._send_state = inner.send_state
        self._hold = gate.hold
        self._given_s = -math.inf  # the time of the state the stack got last

    @property
    def lockstep(self) -> bool:
        """The bridge's lockstep."""
        return self.inner.lockstep

    def wall_duties(self, now: float, wall_s: float) -> float:
        """The bridge's, and the gate's look at its socket every ``LOOK_S`` of wall time
        while it idles (how it hears the companion's first answer)."""
        gate = self.gate
        if not gate.rule.engaged:
            gate.drain(self._given_s)
        return min(self._wall_duties(now, wall_s), now + LOOK_S)

    def send_state(self) -> None:
        """Hold while the companion is behind, then the bridge sends the state."""
        t = self.time_s(0)
        self._hold(t, self._given_s)
        self._send_state()
        self._given_s = t

    def status(self) -> dict[str, object]:
        """The bridge's status and the gate's counters."""
        return {**self.inner.status(), "gate": dict(self.gate.counters)}

    def counters(self) -> dict[str, object]:
        """The bridge's counters and the gate's."""
        return {**self.inner.counters(), **self.gate.counters}

    def close(self) -> None:
        """Close the bridge and the gate."""
        self.inner.close()
        self.gate.close()


__all__ = [
    "GATE_AHEAD_PERIODS",
    "GATE_COUNTER_NAMES",
    "GATE_TIMEOUT_S",
    "INTERVALS",
    "INTERVAL_RANK",
    "CompanionGate",
    "GateRule",
    "GatedPartner",
]
