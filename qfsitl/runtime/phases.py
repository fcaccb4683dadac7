"""An opt-in phase timer: where the wall time of a start-up goes (``bench/startup.py``).

With ``QFSITL_PHASES=FILE`` in the environment every process of a run (the ``qfsitl run``
launcher, the vehicle, the offboard) appends one line per phase it ends to FILE::

    <time.time()> <pid> <process> <phase>

``phase`` names the phase that ended at that moment (``PHASES``); the bench orders the lines
of all processes by time and gives each interval to the phase that ended it. Without the
variable :func:`mark` costs one dictionary look-up and writes nothing.
"""

from __future__ import annotations

import os
import time

ENV = "QFSITL_PHASES"

#: The phases, in the order of a run, and what each holds.
PHASES = {
    "imports": "interpreter and imports",
    "kernels": "kernel loads (numba cache)",
    "zenoh": "zenoh sessions",
    "sockets": "sockets and handshake",
    "heartbeats": "preflight: first heartbeat",
    "setpoints": "preflight: setpoint streaming, OFFBOARD, arming",
    "flight": "the flight",
    "handover": "vehicle handed back (AUTO.LOITER acked)",
    "metrics": "metrics",
    "files": "writing CSV/JSON/plots",
    "shutdown": "shutdown",
}


def mark(process: str, phase: str) -> None:
    """Note that ``process`` ended ``phase`` now (only with ``QFSITL_PHASES`` set)."""
    path = os.environ.get(ENV)
    if not path:
        return
    line = f"{time.time():.6f} {os.getpid()} {process} {phase}\n"
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:  # one write of one short line: lines of several processes do not interleave
        os.write(fd, line.encode())
    finally:
        os.close(fd)
