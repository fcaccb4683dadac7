"""A run's log as it is flown: streamed to its file, metrics kept up to date, a decimated
copy for the plots. What ``simulate``, the offboard and the companion hold of a flight,
whatever its duration: a second of rows, running sums and the plots' extremes.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from qfsitl.analysis.decimate import Decimator
from qfsitl.analysis.log_file import FLUSH_S, TimeseriesWriter, timeseries_path
from qfsitl.analysis.metrics import RunningMetrics
from qfsitl.analysis.plots import plotted_signals
from qfsitl.analysis.timeseries import COLUMNS, Columns, columns_of
from qfsitl.math.printf_g import RowFormatter
from qfsitl.runtime.background import Behind

_BLOCK_ROWS = 4096  # rows appended one by one, taken as a block at most this many at a time


class RunLog:
    """Rows in (``append`` a block, ``append_row`` one), files and figures out. The file is
    created with the first row (a flight that logged none leaves none). With ``out_dir``
    None nothing is written (a compared run: metrics and plot rows only). ``background``:
    a thread of the log's own formats and writes the file while the caller flies on
    (``simulate``; the metrics and plot rows are the caller's); the same bytes, complete at
    ``close``."""

    def __init__(self, out_dir: str | Path | None, fmt: str = "csv", *,
                 flush_s: float = FLUSH_S, background: bool = False) -> None:
        self.path = None if out_dir is None else timeseries_path(out_dir, fmt)
        self.fmt = fmt
        self.writer: TimeseriesWriter | None = None
        self.metrics = RunningMetrics()
        self.decimator = Decimator(plotted_signals)
        self.flush_s = flush_s
        self._tuples: list[tuple[float, ...]] = []
        self._next = time.monotonic() + flush_s
        self._behind: Behind[np.ndarray] | None = Behind(
            self._write, name="run-log") if background and self.path is not None else None

    @property
    def rows(self) -> int:
        """Rows logged so far (those of ``append_row`` once taken)."""
        return self.metrics.rows + len(self._tuples)

    def append(self, rows: np.ndarray) -> None:
        """A block of rows (n × len(COLUMNS)); not kept after the call."""
        self._take()
        self._add(rows)

    def append_row(self, row: tuple[float, ...]) -> None:
        """One row (``timeseries.log_row``); written within ``flush_s`` of wall time."""
        self._tuples.append(row)
        if len(self._tuples) >= _BLOCK_ROWS or time.monotonic() >= self._next:
            self._take()

    def _take(self) -> None:
        self._next = time.monotonic() + self.flush_s
        if self._tuples:
            rows = np.asarray(self._tuples, dtype=float).reshape(-1, len(COLUMNS))
            self._tuples = []
            self._add(rows)

    def _add(self, rows: np.ndarray) -> None:
        if not len(rows):
            return
        if self.writer is None and self.path is not None:
            self.writer = TimeseriesWriter(self.path, self.fmt, flush_s=self.flush_s)
        if self._behind is not None:
            self._behind.put(np.array(rows, dtype=float, copy=True))
        elif self.writer is not None:
            self.writer.append(rows)
        self.metrics.add(columns_of(rows))
        self.decimator.add(rows)

    def _write(self, rows: np.ndarray) -> None:
        """The writer's part of a block (the thread's, with ``background``)."""
        assert self.writer is not None
        self.writer.append(rows, copy=False)

    def close(self) -> Path | None:
        """Write what is held and close the file; its path (None without ``out_dir``)."""
        self._take()
        if self._behind is not None:
            self._behind.close()
        return None if self.writer is None else self.writer.close()

    def result(self, *, wall_time_s: float | None = None,
               extra: dict[str, Any] | None = None) -> dict[str, Any]:
        """The metrics of every row logged (``close`` first)."""
        return self.metrics.result(wall_time_s=wall_time_s, extra=extra)

    def plot_columns(self) -> Columns:
        """The rows kept for the plots (every extreme of the plotted signals), as columns."""
        rows = self.decimator.rows()
        return columns_of(rows) if rows.size else {c: np.zeros(0) for c in COLUMNS}


def warm_up() -> None:
    """Load the compiled code a log runs at its first flush (running metrics, plot rows, the
    CSV formatter) on a throwaway row: before a flight that cannot wait for it. A companion
    against a free-running stack stalled for seconds in its first periods on a cold numba
    cache, while the stack flew on with its last target (the stack test's divergence)."""
    row = np.zeros((1, len(COLUMNS)))
    RunningMetrics().add(columns_of(row))
    Decimator(plotted_signals).add(row)
    RowFormatter().format(row)

