"""Plot workers forked before the flight: matplotlib is imported while the run flies.

``PlotWorkers()`` forks (POSIX) a child that imports matplotlib — a third of ``simulate``'s
imports — on the other core while this process loads its kernels and flies, then forks a
second child from itself (matplotlib inherited, not imported again); the two wait, each on a
pipe of its own, for the run's plot rows. ``draw(...)`` hands them over (one pickle, written
to both pipes): the first child draws the overview, the second the per-axis figures, side by
side. ``join()`` says whether both succeeded; ``close()`` without ``draw`` lets them exit
without drawing. Where there is no ``fork``, or it fails, ``started`` is False and the
caller draws as it would without them (``qfsitl.runtime.output.write_results``).
"""

from __future__ import annotations

import contextlib
import os
import pickle
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from qfsitl.runtime.background import JOIN_TIMEOUT_S, wait_child


def _read_all(fd: int) -> bytes:
    chunks = []
    while chunk := os.read(fd, 1 << 16):
        chunks.append(chunk)
    os.close(fd)
    return b"".join(chunks)


def _write_all(fd: int, data: bytes) -> bool:
    """All of ``data`` to ``fd``, then closed; False if the reader is gone."""
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
        return True
    except OSError:  # BrokenPipeError: the worker died
        return False
    finally:
        with contextlib.suppress(OSError):
            os.close(fd)


def _draw(fd: int, overview: bool) -> int:
    """The plots asked for on ``fd`` (nothing if it closes empty): exit status 0 if drawn."""
    from qfsitl.analysis.plots import plot_run

    data = _read_all(fd)
    if not data:
        return 0
    cols, out, title, others = pickle.loads(data)
    plot_run(cols, out, title=title, others=others, per_axis=not overview, overview=overview)
    return 0


def _serve(overview_fd: int, per_axis_fd: int) -> int:
    """The first child: import matplotlib, fork the second, draw the overview, wait for it."""
    from qfsitl.analysis.plots import _pyplot

    _pyplot()
    try:
        pid = os.fork()
    except OSError:  # draw both here, one after the other
        return _draw(overview_fd, True) or _draw(per_axis_fd, False)
    if pid == 0:
        code = 1
        try:
            os.close(overview_fd)
            code = _draw(per_axis_fd, False)
        finally:
            os._exit(code)
    os.close(per_axis_fd)
    code = _draw(overview_fd, True)
    _, status = os.waitpid(pid, 0)
    return code or int(os.waitstatus_to_exitcode(status) != 0)


class PlotWorkers:
    """Two forked plot drawers, ready before the flight (see the module docstring)."""

    def __init__(self) -> None:
        self.pid: int | None = None
        self._fds: tuple[int, int] | None = None
        if not hasattr(os, "fork"):
            return
        overview_r, overview_w = os.pipe()
        per_axis_r, per_axis_w = os.pipe()
        sys.stdout.flush()
        sys.stderr.flush()
        try:
            pid = os.fork()
        except OSError:
            for fd in (overview_r, overview_w, per_axis_r, per_axis_w):
                os.close(fd)
            return
        if pid == 0:  # the child: never returns into the caller
            code = 1
            try:
                os.close(overview_w)
                os.close(per_axis_w)
                code = _serve(overview_r, per_axis_r)
            finally:
                os._exit(code)
        os.close(overview_r)
        os.close(per_axis_r)
        self.pid = pid
        self._fds = (overview_w, per_axis_w)

    @property
    def started(self) -> bool:
        """True while the workers wait for ``draw``."""
        return self._fds is not None

    def draw(self, cols: Mapping[str, Any], out_dir: str | Path, *, title: str,
             others: Mapping[str, Mapping[str, Any]] | None = None) -> bool:
        """Hand the plot columns to the workers (``plot_run``'s arguments); False if they
        cannot take them (then ``join`` is False too)."""
        if self._fds is None:
            return False
        data = pickle.dumps((dict(cols), str(out_dir), title, dict(others or {})),
                            protocol=pickle.HIGHEST_PROTOCOL)
        fds, self._fds = self._fds, None
        return all([_write_all(fd, data) for fd in fds])

    def close(self) -> None:
        """Let workers that were not given a ``draw`` exit (no plots), and reap them."""
        if self._fds is not None:
            for fd in self._fds:
                os.close(fd)
            self._fds = None
        self.join()

    def join(self, timeout_s: float = JOIN_TIMEOUT_S) -> bool:
        """Wait for the workers: True if both drew what ``draw`` gave them."""
        pid, self.pid = self.pid, None
        return pid is not None and wait_child(pid, timeout_s)
