"""Work beside this process's own: the plots drawn in a forked child, a log kept by a thread.

``Behind(fn)`` runs ``fn(item)`` in a thread of its own on each item ``put``, in order (the
run log's blocks while the flight goes on). ``Forked(fn)`` forks (POSIX) and runs ``fn()``
in the child, which ends with ``os._exit`` (no atexit handler, no buffered output of the
parent written twice); ``join()`` says whether it succeeded. Where there is no ``fork``, or
it fails, ``fn`` runs in ``join()`` instead: the work is always done, in parallel when it
can be.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Generic, TypeVar

T = TypeVar("T")

#: wall seconds ``join`` waits for the child before it kills it and does the work itself
JOIN_TIMEOUT_S = 120.0


class Behind(Generic[T]):
    """One thread that runs ``fn`` on each item ``put``, in order; at most ``depth`` items
    wait (``put`` blocks beyond: memory stays bounded). An error in ``fn`` is raised by the
    next ``put`` or by ``close`` (the items after it are dropped). ``close`` before a
    fork: a thread does not survive one."""

    def __init__(self, fn: Callable[[T], object], depth: int = 2, *,
                 name: str = "behind") -> None:
        self._fn = fn
        self._queue: queue.Queue[tuple[T] | None] = queue.Queue(maxsize=depth)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while (item := self._queue.get()) is not None:
            if self._error is None:
                try:
                    self._fn(item[0])
                except BaseException as exc:  # handed to the caller's thread
                    self._error = exc

    def _raise(self) -> None:
        if self._error is not None:
            raise self._error

    def put(self, item: T) -> None:
        """Hand ``item`` to the thread."""
        self._raise()
        self._queue.put((item,))

    def close(self) -> None:
        """Wait until every item is done; the thread ends (again: nothing more)."""
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join()
        self._raise()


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
        return wait_child(pid, timeout_s)


#: Linux's ``prctl`` option: the signal a process gets when its parent dies
PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """In a child: SIGKILL when its parent (the thread that forked it) dies (Linux
    ``prctl(PR_SET_PDEATHSIG)``; elsewhere nothing): a child that its parent's killer could
    not reach ends with it."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)


def wait_child(pid: int, timeout_s: float) -> bool:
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
