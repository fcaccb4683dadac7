"""An opt-in trace of the lockstep's period in the real processes (``bench/sitl_lockstep.py``).

With ``QFSITL_PERIOD_TRACE=PATH`` in the environment, the vehicle and the offboard note
``(point, time.perf_counter_ns())`` at the points of each period (``POINTS``) in memory and
write them to ``PATH.<process>`` when the process exits; both clocks are the machine's
monotonic clock, so the bench merges the two files into one timeline and splits each period
into its segments (``SEGMENTS``). Without the variable :func:`stamp` is a function that does
nothing (a call of a few tens of ns, six times a period).
"""

from __future__ import annotations

import atexit
import functools
import os
import time
from collections.abc import Callable

ENV = "QFSITL_PERIOD_TRACE"

#: The points of a period in their order on the critical path, and who notes them.
POINTS = {
    "A": "vehicle: the period begins (its state is built)",
    "S": "vehicle: the estimate is sent",
    "R": "offboard: a datagram is read",
    "E": "offboard: the answer is sent",
    "Q": "vehicle: a datagram of the offboard link is read",
    "B": "vehicle: the lockstep's wait ends (answered)",
}
#: What each interval between consecutive points (and from B to the next A) holds. The
#: processes take turns: the period is their sum. The vehicle's truth, flight-stack update
#: and telemetry come after S, while the offboard works (RE); the offboard's log row and
#: telemetry after E, while the vehicle works (QB, BA, AS).
SEGMENTS = {
    "AS": "vehicle: sensors, estimate frame, send",
    "SR": "UDP to the offboard",
    "RE": "offboard: decode, controller, answer frame, send",
    "EQ": "UDP to the vehicle",
    "QB": "vehicle: answer decoded, checked, taken",
    "BA": "vehicle: command in force, physics to the next period",
}


def _nothing(point: str) -> None:
    """``stamp`` without the variable."""


def _tracer(path: str, process: str) -> Callable[[str], None]:
    notes: list[tuple[str, int]] = []
    note, clock = notes.append, time.perf_counter_ns

    def stamp(point: str) -> None:
        note((point, clock()))

    def dump() -> None:
        with open(f"{path}.{process}", "w", encoding="ascii") as f:
            f.writelines(f"{point} {t}\n" for point, t in notes)

    atexit.register(dump)
    return stamp


@functools.cache
def tracer(process: str) -> Callable[[str], None]:
    """The ``stamp(point)`` of ``process`` ("vehicle" or "offboard"; one per process): a
    no-op unless ``QFSITL_PERIOD_TRACE`` is set."""
    path = os.environ.get(ENV)
    return _tracer(path, process) if path else _nothing


def read(path: str, process: str) -> list[tuple[int, str]]:
    """The (time [ns], point) notes ``process`` wrote to ``PATH.<process>``."""
    with open(f"{path}.{process}", encoding="ascii") as f:
        return [(int(t), point) for point, t in (line.split() for line in f if line.strip())]


def periods(notes: list[tuple[int, str]]) -> list[dict[str, int]]:
    """The whole periods of the merged, time-ordered notes: for each, the time [ns] of each
    point in ``POINTS``' order and of the next period's A (``"A+"``); a period with a point
    missing or out of order (a resend, a lost datagram, the preflight) is left out."""
    order = list(POINTS)
    out: list[dict[str, int]] = []
    cur: dict[str, int] = {}
    for t, point in sorted(notes):
        if point == "A":
            if len(cur) == len(order):
                out.append({**cur, "A+": t})
            cur = {"A": t}
        elif cur and point not in cur and order[len(cur)] == point:
            cur[point] = t
    return out
