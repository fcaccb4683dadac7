"""Work in a forked child while this process goes on: the plots drawn beside the rest.

``Forked(fn)`` forks (POSIX) and runs ``fn()`` in the child, which ends with ``os._exit``
(no atexit handler, no buffered output of the parent written twice); ``join()`` says whether
it succeeded. Where there is no ``fork``, or it fails, ``fn`` runs in ``join()`` instead: the
work is always done, in parallel when it can be.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import time
from collections.abc import Callable

#: wall seconds ``join`` waits for the child before it kills it and does the work itself
JOIN_TIMEOUT_S = 120.0


class Forked:
    """``fn()`` in a forked child (or, failing that, in ``join``)."""

    def __init__(self, fn: Callable[[], object]) -> None:
        self.fn = fn
        self.pid: int | None = None
        if not hasattr(os, "fork"):
            return
        sys.stdout.flush()
        sys.stderr.flush()
        try:
            pid = os.fork()
        except OSError:
            return
        if pid == 0:  # the child: do it, never return into the caller
            code = 1
            try:
                fn()
                code = 0
            finally:
                os._exit(code)
        self.pid = pid

    def join(self, timeout_s: float = JOIN_TIMEOUT_S) -> None:
        """Wait for the child; if it failed (or there is none) do the work here."""
        if self.pid is not None and self._wait(self.pid, timeout_s):
            return
        self.fn()

    @staticmethod
    def _wait(pid: int, timeout_s: float) -> bool:
        """True when child ``pid`` ended with status 0 within ``timeout_s`` (else it is
        killed)."""
        limit = time.monotonic() + timeout_s
        while True:
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                return os.waitstatus_to_exitcode(status) == 0
            if time.monotonic() > limit:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
                return False
            time.sleep(0.005)
