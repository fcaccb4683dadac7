"""A simulated clock held to at most ``speed`` × the wall clock (no sockets).

A bridge's lockstep runs as fast as the stack answers; ``Pace.hold(t_s)`` before the stack
gets the state at simulated time ``t_s`` sleeps while the clock is ahead of ``speed`` × the
wall time since the pace's origin (the first ``hold`` after ``restart``). A clock that fell
far behind (a loaded moment) is not made to catch up: the origin moves to now. A hold is
slept in pieces of at most ``MAX_SLEEP_S``, and ends early once ``stopped()`` says so. Used by
the vehicle process's own lockstep and PX4's bridge (``--lockstep-speed``) and by the
companion gate after a stand-down (real time)."""

from __future__ import annotations

import time
from collections.abc import Callable

#: the longest single sleep [wall s] (a stop is seen within it; a longer hold sleeps again)
MAX_SLEEP_S = 0.1
#: a clock this far behind the pace [wall s] starts it anew instead of catching up
BEHIND_S = 0.5


def _never() -> bool:
    return False


class Pace:
    """``speed`` × real time at most; ``slept_s`` is the wall time held in all."""

    def __init__(self, speed: float = 1.0, stopped: Callable[[], bool] | None = None) -> None:
        self.speed = speed
        self._stopped = _never if stopped is None else stopped
        self.slept_s = 0.0
        self._origin: tuple[float, float] | None = None  # (wall s, simulated s)

    def restart(self) -> None:
        """The next ``hold`` sets the origin (a pace that was off, or is starting anew)."""
        self._origin = None

    def hold(self, t_s: float) -> None:
        """Before the state at simulated time ``t_s`` [s] goes out: sleep while ahead."""
        now = time.monotonic()
        if self._origin is None:
            self._origin = (now, t_s)
            return
        wall0, sim0 = self._origin
        due = wall0 + (t_s - sim0) / self.speed  # wall time the state at t_s is due
        ahead_s = due - now
        if ahead_s < -BEHIND_S:
            self._origin = (now, t_s)
            return
        stopped = self._stopped
        while ahead_s > 0.0 and not stopped():
            sleep_s = min(ahead_s, MAX_SLEEP_S)
            time.sleep(sleep_s)
            self.slept_s += sleep_s
            ahead_s = due - time.monotonic()


__all__ = ["BEHIND_S", "MAX_SLEEP_S", "Pace"]
