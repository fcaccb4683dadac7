"""The one lockstep rule of the vehicle process's one loop (``VehicleProcess.run``), whoever
its partner is (``sim_vehicle.links.contract.Partner``): the onboard flight stack's
offboard, PX4 (``sim_vehicle.bridge.px4_hil``) or ArduPilot SITL
(``sim_vehicle.bridge.ardupilot_json``). Each partner gives its settings (``Lockstep``); the
process waits by them and counts a timeout (``lockstep_timeouts``); the partner's fallback
answers it.

A state goes out; simulated time advances only when the partner's answer to it has come.
The wait polls the partner's link (busy-polling ``spin_s`` first: the answer usually comes
within it, and a sleeping CPU of a virtual machine wakes slowly), asks again every
``resend_s`` (a lost state or answer costs a resend, not the lockstep), and gives up after
``timeout_s`` of wall time: a *lockstep timeout*. The fallbacks: the offboard's vehicle runs
on in real time (and fails safe) until answers resume; the PX4 bridge steps once and waits
again (PX4 stalls, it never deadlocks both sides).

ArduPilot's JSON backend has the same rule from the other side: SITL is the clock, each
servo packet answers the state sent last, and a lost one is SITL's to resend (a repeated
``frame_count``, answered with the reply sent last), so the bridge never steps on its own:
its rule has no timeout, and its poll is the blocking receive of the next packet (0.1 s at
most, so a stop is seen).

Wall times in s (``time.monotonic``); the timeouts' defaults are here, one place each.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

#: the vehicle process: wall s without an offboard answer before it runs on in real time
VEHICLE_TIMEOUT_S = 0.5
#: the vehicle process: wall s without an answer before the state is sent again
VEHICLE_RESEND_S = 0.002
#: the PX4 bridge: wall s without PX4's answer before it steps once anyway
PX4_TIMEOUT_S = 0.25
#: busy-poll this long for the answer before sleeping in the wait
SPIN_S = 300e-6


@dataclass(frozen=True)
class Lockstep:
    """The rule's settings: ``timeout_s`` before giving up, ``resend_s`` between requests
    for the answer (inf: never), ``spin_s`` of busy polling first, ``max_poll_s`` the
    longest single poll (so a stop flag set by another thread is seen within it)."""

    timeout_s: float
    resend_s: float = math.inf
    spin_s: float = 0.0
    max_poll_s: float = math.inf
    _blocking: bool = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_blocking", self.timeout_s == math.inf
                           and self.resend_s == math.inf and self.spin_s <= 0.0)

    def wait(self, answered: Callable[[], bool], poll: Callable[[float], None],
             stopped: Callable[[], bool], resend: Callable[[], None] | None = None) -> bool:
        """Poll (``poll(timeout_s)`` waits for input and handles it) until ``answered()``:
        True; or ``stopped()``: True; or ``timeout_s`` has passed: False (a lockstep timeout).
        ``resend()`` is called every ``resend_s`` meanwhile."""
        if self._blocking:
            # no timeout, no resend (ArduPilot: SITL is the clock): wait, seeing a stop
            # within ``max_poll_s``, and spare the clock reads of the general case (this
            # wait turns SIM_RATE_HZ × speed-up times a second)
            while not answered():
                if stopped():
                    return True
                poll(self.max_poll_s)
            return True
        now = time.monotonic()
        limit = now + self.timeout_s
        resend_s = self.resend_s if resend is not None else math.inf
        resend_at = now + resend_s
        if self.spin_s > 0.0:
            end = time.perf_counter() + self.spin_s
            while not answered() and time.perf_counter() < end:
                poll(0.0)
        while not answered() and not stopped():
            now = time.monotonic()
            left = limit - now
            if left <= 0.0:
                return False
            if now >= resend_at and resend is not None:
                resend()
                resend_at = now + resend_s
            poll(min(left, resend_at - now, self.max_poll_s))
        return True
