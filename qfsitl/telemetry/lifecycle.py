"""Run-until-signal helper shared by the telemetry commands."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from types import FrameType


@contextlib.contextmanager
def stop_on_signals() -> Iterator[threading.Event]:
    """Yield an event that SIGINT (Ctrl-C) or SIGTERM sets; restore the handlers on exit.

    Outside the main thread (where signal handlers cannot be installed) the event is only
    set by the caller.
    """
    stop = threading.Event()

    def handler(_signum: int, _frame: FrameType | None) -> None:
        stop.set()

    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def wait(stop: threading.Event, timeout_s: float | None = None) -> None:
    """Block until ``stop`` is set or ``timeout_s`` [s] passed (None: no limit).

    Waits in short slices so signal handlers run promptly.
    """
    remaining = timeout_s
    while not stop.is_set():
        step = 0.2 if remaining is None else min(0.2, remaining)
        if step <= 0:
            return
        stop.wait(step)
        if remaining is not None:
            remaining -= step
