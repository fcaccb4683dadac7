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

import math
from collections.abc import Callable

import numpy as np

from qfsitl.math.jit import kernel

MAX_BUCKETS = 500  # about the plots' width in pixels: each bucket draws as a min-max bar

Signals = Callable[[np.ndarray], np.ndarray]  # rows (n × m) → signals (n × s)


@kernel
def _mark_extremes(index, values, bucket_rows, keep):  # noqa: ANN001
    """``keep[r] = True`` for the first minimum and first maximum of each column in each
    bucket (rows of equal ``index // bucket_rows``, consecutive); non-finite values skipped."""
    n, s = values.shape
    i = 0
    while i < n:
        b = index[i] // bucket_rows
        j = i + 1
        while j < n and index[j] // bucket_rows == b:
            j += 1
        for c in range(s):
            lo = -1
            hi = -1
            for r in range(i, j):
                v = values[r, c]
                if not math.isfinite(v):
                    continue
                if lo < 0 or v < values[lo, c]:
                    lo = r
                if hi < 0 or v > values[hi, c]:
                    hi = r
            if lo >= 0:
                keep[lo] = True
                keep[hi] = True
        i = j


def extreme_rows(index: np.ndarray, values: np.ndarray, bucket_rows: int) -> np.ndarray:
    """Mask of the rows holding, in their bucket (``index // bucket_rows``), the first
    minimum or the first maximum of any column of ``values`` (n × s; NaN ignored)."""
    keep = np.zeros(len(index), dtype=bool)
    if len(index):
        _mark_extremes(np.ascontiguousarray(index, dtype=np.int64),
                       np.ascontiguousarray(values, dtype=np.float64), bucket_rows, keep)
    return keep


class Decimator:
    """Feed blocks of rows (``add``), get the kept rows (``rows``) in order.

    The kept rows live in one array allocated for the cap (and the rows of a block beyond
    it), filled and thinned in place: a long flight does not allocate a new copy of them at
    every block (the allocator's heap then grows in steps, never given back)."""

    def __init__(self, signals: Signals, max_buckets: int = MAX_BUCKETS) -> None:
        self.signals, self.max_buckets = signals, max_buckets
        self.bucket_rows = 1
        self.rows_seen = 0
        self._index = np.zeros(0, dtype=np.int64)  # capacity-sized; the first _n are kept
        self._rows: np.ndarray | None = None
        self._n = 0
        self._cap = 0  # kept rows above which they are thinned: 2 × buckets × signals

    def add(self, rows: np.ndarray) -> None:
        """The next rows (n × m) of the run."""
        if not len(rows):
            return
        idx = np.arange(self.rows_seen, self.rows_seen + len(rows))
        self.rows_seen += len(rows)
        while self.rows_seen > self.max_buckets * self.bucket_rows:
            self.bucket_rows *= 2
        rows = np.asarray(rows, dtype=float)
        sig = self.signals(rows)
        keep = extreme_rows(idx, sig, self.bucket_rows)
        k = int(np.count_nonzero(keep))
        if self._rows is None:
            self._cap = 2 * self.max_buckets * sig.shape[1]
            self._alloc(self._cap + k, rows.shape[1])
        assert self._rows is not None
        if self._n + k > len(self._rows):
            self._thin()
            if self._n + k > len(self._rows):  # a block larger than the cap: room for it
                self._alloc(self._n + k, rows.shape[1])
        self._index[self._n:self._n + k] = idx[keep]
        self._rows[self._n:self._n + k] = rows[keep]
        self._n += k
        if self._n > self._cap:
            self._thin()

    def _alloc(self, capacity: int, m: int) -> None:
        index, rows = np.zeros(capacity, dtype=np.int64), np.zeros((capacity, m))
        if self._rows is not None:
            index[:self._n], rows[:self._n] = self._index[:self._n], self._rows[:self._n]
        self._index, self._rows = index, rows

    def _thin(self) -> None:
        assert self._rows is not None
        n = self._n
        keep = np.flatnonzero(extreme_rows(self._index[:n], self.signals(self._rows[:n]),
                                           self.bucket_rows))
        k = len(keep)  # keep[i] >= i: moved down in order, in place
        self._index[:k] = self._index[keep]
        self._rows[:k] = self._rows[keep]
        self._n = k

    def rows(self) -> np.ndarray:
        """The kept rows, in order (n_kept × m)."""
        if self._rows is None:
            return np.zeros((0, 0))
        self._thin()
        return self._rows[:self._n].copy()
