"""``qfsitl.runtime.plot_workers``: no drawer outlives a ``join`` that said False, so the
caller may draw the same files itself (``qfsitl paper``, ``simulate``, ``campaign``).

The first worker forks the others; a timeout of ``join`` kills the first, and the others die
with it (``background.die_with_parent``); a drawer of the first that raises still waits for
the others before it exits.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from qfsitl.runtime.plot_workers import PlotWorkers

#: tier (see pyproject.toml): forked workers sleeping up to a few seconds
pytestmark = pytest.mark.slow


def _gone(pid: int, within_s: float = 10.0) -> bool:
    """True once process ``pid`` has ended and been reaped (by whoever its parent is)."""
    limit = time.monotonic() + within_s
    while time.monotonic() < limit:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (FileNotFoundError, ProcessLookupError):
            return True
        if state in ("Z", "X"):  # ended, its parent not yet reaped it: not drawing
            return True
        time.sleep(0.05)
    return False


def _note_pid_then_sleep(out: str) -> None:
    Path(out, "second.pid").write_text(str(os.getpid()))
    time.sleep(60.0)


def _sleep(out: str) -> None:
    time.sleep(60.0)


def test_a_join_that_times_out_leaves_no_drawer_behind(tmp_path):
    workers = PlotWorkers(drawers=(_sleep, _note_pid_then_sleep), prepare=lambda: None)
    assert workers.started and workers.pid is not None
    first = workers.pid
    assert workers.hand(str(tmp_path))
    pid_file = tmp_path / "second.pid"
    limit = time.monotonic() + 20.0
    while not pid_file.exists() and time.monotonic() < limit:
        time.sleep(0.02)
    second = int(pid_file.read_text())
    assert second not in (first, os.getpid())
    assert workers.join(timeout_s=0.5) is False
    assert _gone(first) and _gone(second)


def _raise(out: str) -> None:
    raise RuntimeError("a drawer that fails")


def _draw_late(out: str) -> None:
    time.sleep(1.0)
    Path(out, "late.png").write_bytes(b"drawn")


def test_a_failing_first_drawer_still_waits_for_the_others(tmp_path):
    workers = PlotWorkers(drawers=(_raise, _draw_late), prepare=lambda: None)
    assert workers.hand(str(tmp_path))
    assert workers.join() is False  # the first failed ...
    # ... and exited only once the second had drawn: nothing draws after join
    assert (tmp_path / "late.png").read_bytes() == b"drawn"
