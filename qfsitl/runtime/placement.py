"""CPU placement of the lockstep processes: each on a core of its own.

In lockstep the vehicle and the offboard controller hand the turn to each other every
period and busy-poll their socket for a moment before sleeping (``SPIN_S``), because a
sleeping virtual CPU takes tens of µs to wake. That is the fast path only while the two run
on different cores: when the scheduler puts both on one core (which it does now and then on a
two-core machine once a third busy process, e.g. ``qfsitl record``, runs), the one that spins
holds the core the other needs, and the run drops from ~25× to ~4× real time (measured with
``bench/telemetry.py``). ``qfsitl run`` therefore pins the two to different cores, and
``qfsitl vehicle`` / ``qfsitl offboard`` take ``--cpu N`` for the same when started apart.
Linux only (``os.sched_setaffinity``); elsewhere pinning is skipped.
"""

from __future__ import annotations

import contextlib
import os


def available_cpus() -> list[int]:
    """The CPUs this process may run on, sorted (empty where the OS does not say)."""
    getter = getattr(os, "sched_getaffinity", None)
    return sorted(getter(0)) if getter is not None else []


def lockstep_cpus(instance: int) -> tuple[int, int] | None:
    """CPUs for (vehicle, offboard) of ``instance``: two different ones, the next pair for
    the next instance (wrapping around); None when fewer than two CPUs are available."""
    cpus = available_cpus()
    if len(cpus) < 2:
        return None
    first = (2 * instance) % len(cpus)
    return cpus[first], cpus[(first + 1) % len(cpus)]


def cpu_options(instance: int) -> tuple[list[str], list[str]]:
    """Command-line options (``--cpu N``) for the vehicle and the offboard of ``instance``,
    as :func:`lockstep_cpus` places them; empty lists when there is nothing to separate."""
    cpus = lockstep_cpus(instance)
    if cpus is None:
        return [], []
    return ["--cpu", str(cpus[0])], ["--cpu", str(cpus[1])]


#: the CPUs this process could use before ``pin_process`` (None: never pinned)
_before_pin: list[int] | None = None


def pin_process(cpu: int) -> None:
    """Run this process, every thread it has and every thread it starts, on ``cpu`` only.

    Raises ValueError if ``cpu`` is not one this process may use (naming the ones it may).
    """
    global _before_pin
    cpus = available_cpus()
    setter = getattr(os, "sched_setaffinity", None)
    if setter is None:
        return
    if cpu not in cpus:
        raise ValueError(f"--cpu {cpu}: this process may run on CPUs {cpus}")
    if _before_pin is None:
        _before_pin = cpus
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = [0]
    for tid in tids:
        with contextlib.suppress(ProcessLookupError):  # a thread that just ended
            setter(tid, {cpu})


def unpin_child() -> None:
    """In a child forked from a pinned process (a plot worker): run on the CPUs the process
    could use before it was pinned, not on its parent's one core (the two plot workers of a
    pinned offboard drew one after the other: 0.5 s more of ``qfsitl run``'s files)."""
    setter = getattr(os, "sched_setaffinity", None)
    if _before_pin is not None and setter is not None:
        with contextlib.suppress(OSError):
            setter(0, set(_before_pin))
