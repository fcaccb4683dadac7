"""The run log as Parquet that survives a kill: a directory dataset with a journal.

A Parquet file's index (its footer) is written only when the file is closed, so one file
written through a flight reads nothing if the writer is killed. ``timeseries.parquet`` is
therefore a directory (what pyarrow, pandas, polars, DuckDB and Spark read as one table)::

    timeseries.parquet/part-00000.parquet   rows 0 … PART_ROWS − 1, a complete file
    timeseries.parquet/part-00001.parquet   the next PART_ROWS rows
    timeseries.parquet/_tail-00002.arrows   the rows since: an Arrow IPC stream journal

- Each part is written whole, as ``.part-NNNNN.parquet.tmp``, then renamed: a part on disk
  is always complete.
- The journal is appended a record batch at every flush (at least once a second of wall
  time) and flushed to the OS; when its rows make a part, the part is written first, then
  the journal of that part's number removed: a journal whose part exists is stale (a kill
  came between the two) and is not read.
- ``close`` writes the last rows as the last part and removes the journal: a finished run
  leaves parts only.

Names starting with ``.`` or ``_`` are skipped by the dataset readers (pyarrow's default
``ignore_prefixes``), so other tools read a killed flight's parts; :func:`read_parquet_log`
also reads the journal, up to its last complete batch. Values are float64, as flown.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import IO, Any

import numpy as np

PART_ROWS = 65_536  # rows per part file (≈ 19 MB of float64 columns, 262 s at 250 Hz)
PART = "part-{:05d}.parquet"
TAIL = "_tail-{:05d}.arrows"


def _part_number(name: str, prefix: str) -> int | None:
    stem = name[len(prefix):].split(".", 1)[0]
    return int(stem) if name.startswith(prefix) and stem.isdigit() else None


class ParquetLogWriter:
    """Rows (n × len(columns) float64 blocks) in; parts and a journal out (module doc)."""

    def __init__(self, path: str | Path, columns: tuple[str, ...]) -> None:
        import pyarrow as pa

        self.path = Path(path)
        self.columns = columns
        self.schema = pa.schema([(c, pa.float64()) for c in columns])
        if self.path.is_file():  # a single-file log of an earlier run: replaced
            self.path.unlink()
        self.path.mkdir(parents=True, exist_ok=True)
        for old in self.path.iterdir():  # an earlier run's parts in the same directory
            if old.is_file() and (_part_number(old.name, "part-") is not None
                                  or _part_number(old.name, "_tail-") is not None
                                  or old.name.startswith(".part-")):
                old.unlink()
        self.part = 0  # the number of the part being gathered
        self.rows_written = 0  # rows in complete parts
        self._held: list[np.ndarray] = []  # rows since the last part
        self._held_rows = 0
        self._journaled = 0  # of those, rows already in the journal
        self._fh: IO[bytes] | None = None
        self._stream: Any = None

    @property
    def held_rows(self) -> int:
        """Rows not yet in a part (in memory; in the journal once flushed)."""
        return self._held_rows

    def append(self, rows: np.ndarray) -> None:
        """Keep a block (float64; it becomes the writer's: the caller must not change it)."""
        if len(rows):
            self._held.append(np.asarray(rows, dtype=np.float64))
            self._held_rows += len(rows)

    def flush(self) -> None:
        """Whole parts out, the rest into the journal, flushed to the OS."""
        while self._held_rows >= PART_ROWS:
            self._write_part(PART_ROWS)
        if self._held_rows > self._journaled:
            data = self._data()
            self._journal(data[self._journaled:])
            self._journaled = self._held_rows

    def close(self) -> Path:
        """The last rows as the last part (an empty part when no row came); the journal
        removed. The directory's path."""
        while self._held_rows >= PART_ROWS:
            self._write_part(PART_ROWS)
        if self._held_rows or self.part == 0:
            self._write_part(self._held_rows)
        self._close_journal()
        return self.path

    def _data(self) -> np.ndarray:
        if len(self._held) > 1:
            self._held = [np.concatenate(self._held)]
        return self._held[0] if self._held else np.zeros((0, len(self.columns)))

    def _table(self, data: np.ndarray) -> Any:
        import pyarrow as pa

        return pa.table({c: data[:, j] for j, c in enumerate(self.columns)}, schema=self.schema)

    def _write_part(self, n: int) -> None:
        import pyarrow.parquet as pq

        data = self._data()
        tmp = self.path / f".{PART.format(self.part)}.tmp"
        pq.write_table(self._table(data[:n]), tmp)
        os.replace(tmp, self.path / PART.format(self.part))
        self._close_journal()
        self.part += 1
        self.rows_written += n
        rest = data[n:]
        self._held = [rest] if len(rest) else []
        self._held_rows = len(rest)
        self._journaled = 0

    def _journal(self, rows: np.ndarray) -> None:
        import pyarrow as pa

        if self._stream is None or self._fh is None:
            self._fh = open(self.path / TAIL.format(self.part), "wb")  # closed in _close_journal
            self._stream = pa.ipc.new_stream(self._fh, self.schema)
        self._stream.write_table(self._table(rows))
        self._fh.flush()

    def _close_journal(self) -> None:
        if self._stream is not None:
            self._stream.close()
            self._stream = None
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        (self.path / TAIL.format(self.part)).unlink(missing_ok=True)


def _read_journal(path: Path) -> list[Any]:
    """The complete record batches of a journal (a batch cut short by a kill is left out)."""
    import pyarrow as pa

    batches = []
    try:
        with pa.ipc.open_stream(pa.BufferReader(path.read_bytes())) as reader:
            while True:
                batches.append(reader.read_next_batch())
    except StopIteration:
        pass
    except (pa.ArrowInvalid, OSError, EOFError):  # cut short (or only its schema begun)
        pass
    return batches


def read_parquet_log(path: str | Path) -> dict[str, np.ndarray]:
    """Columns of a Parquet run log: a directory of parts (and a journal, when the writer
    was killed) or a single Parquet file; float64 in the order flown."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    p = Path(path)
    if p.is_file():
        tables = [pq.read_table(p)]
    else:
        parts: dict[int, Path] = {}
        tails: dict[int, Path] = {}
        for f in p.iterdir():
            for prefix, found in (("part-", parts), ("_tail-", tails)):
                k = _part_number(f.name, prefix)
                if k is not None:
                    found[k] = f
        tables = [pq.read_table(parts[k]) for k in sorted(parts)]
        for k in sorted(tails):
            if k not in parts and k > max(parts, default=-1):
                tables += [pa.Table.from_batches([b]) for b in _read_journal(tails[k])]
    if not tables:
        raise ValueError(f"{p}: no part and no journal in it")
    table = pa.concat_tables(tables)
    return {c: table[c].to_numpy().astype(float) for c in table.column_names}


__all__ = ["PART_ROWS", "ParquetLogWriter", "read_parquet_log"]
