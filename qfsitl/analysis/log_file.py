"""The run log written as the flight goes: ``timeseries.csv`` (or ``.parquet``), streamed.

Rows (laid out as ``timeseries.COLUMNS``) come in blocks; the writer holds at most one
flush's worth (and at most ``MAX_HELD_ROWS``) and writes them at least every ``flush_s`` of
wall time, so memory does not grow with the flight and a process killed mid-flight leaves
its log up to its last flush.

- CSV: the bytes of ``timeseries.write_csv`` (the file's definition), a block at a time
  (``qfsitl.math.printf_g`` formats them, compiled); flushed to the OS at every flush.
  A line cut short by a kill is left out by ``timeseries.read_csv``.
- Parquet (``--format parquet``): float64 columns, the values the CSV has before rounding
  to 9 digits; ``timeseries.parquet`` is a directory of complete part files and, while
  flying, a journal of the rows since the last part, flushed at every flush
  (``qfsitl.analysis.parquet_log``): a killed writer's log reads up to its last flush too.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import IO

import numpy as np

from qfsitl.analysis.log_formats import LOG_FORMATS
from qfsitl.analysis.parquet_log import ParquetLogWriter, read_parquet_log
from qfsitl.analysis.timeseries import COLUMNS, CSV_DELIMITER, columns_of, read_csv
from qfsitl.math.printf_g import RowFormatter

FORMATS = LOG_FORMATS
FLUSH_S = 1.0  # wall time between flushes, at most
_BLOCK_ROWS = 4096  # rows kept as Python tuples before they become an array
MAX_HELD_ROWS = 65_536  # rows held before a flush comes due anyway (≈ 19 MB)


def timeseries_path(out_dir: str | Path, fmt: str = "csv") -> Path:
    """Where a run's log lives in its output directory."""
    return Path(out_dir) / f"timeseries.{fmt}"


class TimeseriesWriter:
    """Append rows (``append`` a block, ``append_row`` one tuple); ``close`` when done."""

    def __init__(self, path: str | Path, fmt: str = "csv", *, flush_s: float = FLUSH_S) -> None:
        if fmt not in FORMATS:
            raise ValueError(f"format must be one of {', '.join(FORMATS)}, got {fmt!r}")
        self.path, self.fmt, self.flush_s = Path(path), fmt, flush_s
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.rows_written = 0
        self._tuples: list[tuple[float, ...]] = []
        self._blocks: list[np.ndarray] = []  # waiting for the next flush
        self._held = 0
        self._next_flush = time.monotonic() + flush_s
        self._fh: IO[bytes] | None = None
        self._pq: ParquetLogWriter | None = None
        self._text = RowFormatter()
        if fmt == "csv":
            self._fh = open(self.path, "wb")  # closed in close()
            self._fh.write((CSV_DELIMITER.join(COLUMNS) + "\n").encode())
            self._fh.flush()
        else:
            self._pq = ParquetLogWriter(self.path, COLUMNS)

    def append_row(self, row: tuple[float, ...]) -> None:
        """One row (``timeseries.log_row``)."""
        self._tuples.append(row)
        if len(self._tuples) >= _BLOCK_ROWS:
            self._take_tuples()
        self._maybe_flush()

    def append(self, rows: np.ndarray, *, copy: bool = True) -> None:
        """A block of rows (n × len(COLUMNS)); the writer keeps its own copy until written
        (``copy=False``: the caller's array, which it no longer changes)."""
        self._take_tuples()
        if len(rows):
            self._blocks.append(np.array(rows, dtype=float, copy=True) if copy
                                else np.asarray(rows, dtype=float))
            self._held += len(rows)
        self._maybe_flush()

    def _take_tuples(self) -> None:
        if self._tuples:
            self._blocks.append(np.asarray(self._tuples, dtype=float).reshape(-1, len(COLUMNS)))
            self._held += len(self._tuples)
            self._tuples = []

    def _maybe_flush(self) -> None:
        if self._held >= MAX_HELD_ROWS or time.monotonic() >= self._next_flush:
            self.flush()

    def flush(self) -> None:
        """Write what is held and hand it to the OS (Parquet: whole parts, the rest to the
        journal)."""
        self._take_tuples()
        self._next_flush = time.monotonic() + self.flush_s
        if not self._blocks:
            return
        blocks, self._blocks, self._held = self._blocks, [], 0
        if self._fh is not None:
            for b in blocks:
                self._fh.write(self._text.format(b))
            self._fh.flush()
        elif self._pq is not None:
            for b in blocks:
                self._pq.append(b)
            self._pq.flush()
        self.rows_written += sum(len(b) for b in blocks)

    def close(self) -> Path:
        """Write the rest and close the file; its path."""
        self.flush()
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        elif self._pq is not None:
            self._pq.close()
            self._pq = None
        return self.path


def read_parquet(path: str | Path) -> dict[str, np.ndarray]:
    """Columns of a Parquet run log (its directory of parts and journal, or one file)."""
    return read_parquet_log(path)


def read_timeseries(path: str | Path) -> dict[str, np.ndarray]:
    """A run log's columns: a ``timeseries.csv`` / ``.parquet`` file, or an output directory
    holding one (CSV first)."""
    p = Path(path)
    if p.is_dir() and p.suffix != ".parquet":
        for fmt in FORMATS:
            if timeseries_path(p, fmt).exists():
                return read_timeseries(timeseries_path(p, fmt))
        raise FileNotFoundError(f"{p}: no timeseries.csv or timeseries.parquet in it")
    return read_parquet(p) if p.suffix == ".parquet" else read_csv(p)


def rows_of(columns: dict[str, np.ndarray]) -> np.ndarray:
    """The rows (n × len(COLUMNS)) of whole-run columns; columns a log lacks are NaN."""
    n = len(next(iter(columns.values()))) if columns else 0
    return np.column_stack([columns.get(c, np.full(n, np.nan)) for c in COLUMNS])


__all__ = ["FLUSH_S", "FORMATS", "TimeseriesWriter", "columns_of", "read_timeseries",
           "rows_of", "timeseries_path"]
