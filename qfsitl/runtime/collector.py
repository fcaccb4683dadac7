"""Python's cyclic garbage collector around start-up and flights.

A full collection walks every object alive: after the imports of an app (numpy, numba's
registries, pymavlink, matplotlib) that is 1e5-2e5 objects and 50-500 ms, which fell into
imports, into the kernels' registry loads and, through the stacks, into control periods.
Objects loaded for good (modules, registries, compiled kernels, the mission's tables) are
never garbage, so each process takes them out of the collector's view (``gc.freeze``): later
collections scan only what the flight makes.
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager


def hold_collector() -> None:
    """Collect now and freeze every object alive (``gc.freeze``): later collections scan only
    what the flight makes. Without it a full collection over everything loaded (pymavlink,
    numpy, the compiled loops: 1.2e5 objects) fell into a control period, typically where a
    window of the reference and ideal response is built (``ControlSide.window_at``, every
    2500 periods, 10 s at 250 Hz): 133 ms instead of 5 ms in process, and 44-300 ms
    without an answer through the stacks on the loaded machine, the stack holding the old
    setpoint, e.g. through the first 76 ms of Fig. 3's 5 m step at t = 10 s."""
    gc.collect()
    gc.freeze()


@contextmanager
def collector_paused() -> Iterator[None]:
    """Run the block (an app's imports) with the collector off, then freeze what it loaded:
    imports make objects that live as long as the process and almost no garbage, and the
    collections they would trigger walk all of them (three full ones, 45-510 ms each on
    the loaded machine, in ``qfsitl offboard``'s imports and numba's registry load)."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        gc.freeze()
        if enabled:
            gc.enable()
