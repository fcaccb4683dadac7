"""Plot workers forked before the flight: matplotlib is imported while the run flies.

``PlotWorkers()`` forks (POSIX) a child that imports matplotlib — a third of ``simulate``'s
imports — on the other core while this process loads its kernels and flies, then forks a
second child from itself (matplotlib inherited, not imported again); the two wait, each on a
pipe of its own, for the run's plot rows. ``draw(...)`` hands them over (one pickle, written
to both pipes): the first child draws the overview, the second the per-axis figures, side by
side. ``join()`` says whether both succeeded; ``close()`` without ``draw`` lets them exit
without drawing. Where there is no ``fork``, or it fails, ``started`` is False and the
caller draws as it would without them (``qfsitl.runtime.output.write_results``).

``PlotWorkers(drawers, prepare)`` does the same for other figures (a campaign's bands and
sensitivity, ``qfsitl.campaign.report``): ``prepare`` runs once in the first child, one
child per drawer, each called with what ``hand`` gave; fork before any thread is started.
"""

from __future__ import annotations

import contextlib
import gc
import os
import pickle
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from qfsitl.runtime import placement
from qfsitl.runtime.background import JOIN_TIMEOUT_S, die_with_parent, wait_child

#: One figure (or several) drawn from what ``PlotWorkers.hand`` gave.
Drawer = Callable[[Any], object]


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


def _draw(fd: int, drawer: Drawer) -> int:
    """``drawer`` of what is asked for on ``fd`` (nothing if it closes empty): exit status 0
    if drawn."""
    data = _read_all(fd)
    if not data:
        return 0
    drawer(pickle.loads(data))
    return 0


def _run_plots(payload: Any, overview: bool) -> None:
    from qfsitl.analysis.plots import plot_run

    cols, out, title, others = payload
    plot_run(cols, out, title=title, others=others, per_axis=not overview, overview=overview)


def draw_overview(payload: Any) -> None:
    """A run's overview figure (``PlotWorkers.draw``'s payload)."""
    _run_plots(payload, True)


def draw_per_axis(payload: Any) -> None:
    """A run's per-axis figures (``PlotWorkers.draw``'s payload)."""
    _run_plots(payload, False)


def import_pyplot() -> None:
    """matplotlib's pyplot on the Agg backend, imported (the run plots' ``prepare``)."""
    from qfsitl.analysis.plots import _pyplot

    _pyplot()


def _serve(fds: Sequence[int], drawers: Sequence[Drawer], prepare: Callable[[], object]
           ) -> int:
    """The first child: ``prepare``, fork one child per further drawer, draw the first,
    wait for the others. The children draw once and exit: no cyclic collection in them
    (their full collections walked matplotlib's 1e5 objects, 130-280 ms each)."""
    gc.disable()
    placement.unpin_child()  # the drawers run side by side, not on a pinned parent's core
    prepare()
    children: dict[int, int] = {}  # drawer index -> pid
    for i in range(1, len(fds)):
        try:
            pid = os.fork()
        except OSError:  # drawn here, after the first
            continue
        if pid == 0:
            code = 1
            try:
                die_with_parent()  # killed with the first child (``join``'s timeout)
                for j, fd in enumerate(fds):
                    if j != i:
                        os.close(fd)
                code = _draw(fds[i], drawers[i])
            finally:
                os._exit(code)
        children[i] = pid
        os.close(fds[i])
    code = 0
    try:
        for i, fd in enumerate(fds):
            if i not in children:
                code = _draw(fd, drawers[i]) or code
    finally:  # a drawer of this child that raised: the others still reaped before it ends
        for pid in children.values():
            _, status = os.waitpid(pid, 0)
            code = code or int(os.waitstatus_to_exitcode(status) != 0)
    return code


class PlotWorkers:
    """Forked plot drawers, ready before the flight (see the module docstring): by default
    a run's overview and its per-axis figures."""

    def __init__(self, drawers: Sequence[Drawer] = (draw_overview, draw_per_axis),
                 prepare: Callable[[], object] = import_pyplot) -> None:
        self.pid: int | None = None
        self._fds: tuple[int, ...] | None = None
        if not hasattr(os, "fork") or not drawers:
            return
        pipes = [os.pipe() for _ in drawers]
        sys.stdout.flush()
        sys.stderr.flush()
        try:
            pid = os.fork()
        except OSError:
            for fd in (fd for pair in pipes for fd in pair):
                os.close(fd)
            return
        if pid == 0:  # the child: never returns into the caller
            code = 1
            try:
                for _, w in pipes:
                    os.close(w)
                code = _serve([r for r, _ in pipes], drawers, prepare)
            finally:
                os._exit(code)
        for r, _ in pipes:
            os.close(r)
        self.pid = pid
        self._fds = tuple(w for _, w in pipes)

    @property
    def started(self) -> bool:
        """True while the workers wait for ``draw``."""
        return self._fds is not None

    def draw(self, cols: Mapping[str, Any], out_dir: str | Path, *, title: str,
             others: Mapping[str, Mapping[str, Any]] | None = None) -> bool:
        """Hand the plot columns to the workers (``plot_run``'s arguments); False if they
        cannot take them (then ``join`` is False too)."""
        return self.hand((dict(cols), str(out_dir), title, dict(others or {})))

    def hand(self, payload: Any) -> bool:
        """Give ``payload`` (picklable) to every drawer; False if they cannot take it
        (then ``join`` is False too)."""
        if self._fds is None:
            return False
        data = pickle.dumps(payload, protocol=pickle.HIGHEST_PROTOCOL)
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
        """Wait for the workers: True if both drew what ``draw`` gave them. After a False
        none is left drawing (the first is killed at the timeout, the others die with it),
        so the caller may draw the same files itself."""
        pid, self.pid = self.pid, None
        return pid is not None and wait_child(pid, timeout_s)
