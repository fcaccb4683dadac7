"""A long run's rows thinned for plotting, every extreme kept.

The rows are cut into buckets of consecutive rows; of each bucket only the rows where one
of the plotted signals (``signals``) takes its minimum or its maximum are kept, whole.
A step's overshoot, a spike of the error, each is the extreme of its bucket: it stays,
exactly, with its time. The bucket doubles (and the kept rows are thinned again, which
keeps the extremes of the merged buckets: they are among the kept rows) whenever more
than ``max_buckets`` would be needed, so what is kept stays below
``max_buckets`` × 2 × (signals) rows whatever the length of the run. A short run
(rows ≤ ``max_buckets``) is kept whole.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

MAX_BUCKETS = 500  # about the plots' width in pixels: each bucket draws as a min-max bar

Signals = Callable[[np.ndarray], np.ndarray]  # rows (n × m) → signals (n × s)


def extreme_rows(index: np.ndarray, values: np.ndarray, bucket_rows: int) -> np.ndarray:
    """Mask of the rows holding, in their bucket (``index // bucket_rows``), the first
    minimum or the first maximum of any column of ``values`` (n × s; NaN ignored)."""
    n = len(index)
    keep = np.zeros(n, dtype=bool)
    if n == 0:
        return keep
    bucket = index // bucket_rows
    starts = np.flatnonzero(np.r_[True, bucket[1:] != bucket[:-1]])
    counts = np.diff(np.r_[starts, n])
    for col in values.T:
        finite = np.isfinite(col)
        if not finite.any():
            continue
        for reduce, fill in ((np.minimum, np.inf), (np.maximum, -np.inf)):
            v = np.where(finite, col, fill)
            best = reduce.reduceat(v, starts)
            hit = np.flatnonzero((v == np.repeat(best, counts)) & finite)
            _, first = np.unique(bucket[hit], return_index=True)
            keep[hit[first]] = True
    return keep


class Decimator:
    """Feed blocks of rows (``add``), get the kept rows (``rows``) in order."""

    def __init__(self, signals: Signals, max_buckets: int = MAX_BUCKETS) -> None:
        self.signals, self.max_buckets = signals, max_buckets
        self.bucket_rows = 1
        self.rows_seen = 0
        self._index = np.zeros(0, dtype=np.int64)
        self._rows: np.ndarray | None = None

    def add(self, rows: np.ndarray) -> None:
        """The next rows (n × m) of the run."""
        if not len(rows):
            return
        idx = np.arange(self.rows_seen, self.rows_seen + len(rows))
        self.rows_seen += len(rows)
        while self.rows_seen > self.max_buckets * self.bucket_rows:
            self.bucket_rows *= 2
        new = np.array(rows, dtype=float, copy=True)
        keep = extreme_rows(idx, self.signals(new), self.bucket_rows)
        idx, new = idx[keep], new[keep]
        if self._rows is None:
            self._index, self._rows = idx, new
        else:
            self._index = np.concatenate([self._index, idx])
            self._rows = np.concatenate([self._rows, new])
        if len(self._rows) > 2 * self.max_buckets * self.signals(new[:1]).shape[1]:
            self._thin()

    def _thin(self) -> None:
        assert self._rows is not None
        keep = extreme_rows(self._index, self.signals(self._rows), self.bucket_rows)
        self._index, self._rows = self._index[keep], self._rows[keep]

    def rows(self) -> np.ndarray:
        """The kept rows, in order (n_kept × m)."""
        if self._rows is None:
            return np.zeros((0, 0))
        self._thin()
        return self._rows
