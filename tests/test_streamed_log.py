"""Long flights: the run log streamed, not held (issue 23).

- the streamed CSV equals, byte for byte, the whole-run writer (``timeseries.write_csv``,
  the file's definition) on every shipped mission, and the metrics equal the whole run's;
- a run flown in blocks (and its reference/ideal computed in windows) gives the rows of one
  whole-run block, bit for bit;
- Parquet holds the same float64 values; the compiled ``%.9g`` is C's, byte for byte;
- the writer flushes within its interval (a fake clock: no wall-time threshold);
- the decimated plot rows keep every bucket's extremes;
- ``qfsitl report`` reads an output directory.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from qfsitl import cli
from qfsitl.analysis import log_file, parquet_log
from qfsitl.analysis.decimate import Decimator
from qfsitl.analysis.log_file import TimeseriesWriter, read_parquet, read_timeseries, rows_of
from qfsitl.analysis.metrics import compute_metrics
from qfsitl.analysis.plots import plotted_signals
from qfsitl.analysis.timeseries import COLUMNS, read_csv, rows_to_columns, write_csv
from qfsitl.compose import blocks, closed_loop
from qfsitl.compose.closed_loop import fly, run_extra, simulate
from qfsitl.math.printf_g import format_rows
from qfsitl.mission import load_mission
from qfsitl.runtime.run_log import RunLog

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted(p.stem for p in (ROOT / "missions").glob("*.yaml"))


def _streamed(mission, out: Path, fmt: str = "csv") -> tuple[Path, dict]:
    log = RunLog(out, fmt, background=True)  # as simulate streams it
    wall = fly(mission, log.append, progress=False)
    path = log.close()
    return path, log.result(wall_time_s=wall, extra=run_extra(mission))


def _without_wall(m: dict) -> dict:
    return {k: v for k, v in m.items() if k not in ("wall_time_s", "real_time_factor")}


@pytest.mark.parametrize("name", SHIPPED)
def test_the_streamed_csv_equals_the_whole_run_writer(tmp_path, name):
    """Every shipped mission: the file streamed during the flight is the bytes
    ``write_csv`` writes from the whole run held in memory, and the running metrics equal
    ``compute_metrics`` of the whole run."""
    mission = load_mission(ROOT / "missions" / f"{name}.yaml")
    whole = simulate(mission, progress=False)
    write_csv(whole.columns, tmp_path / "whole.csv")
    path, metrics = _streamed(mission, tmp_path / "streamed")
    assert path == tmp_path / "streamed" / "timeseries.csv"
    assert path.read_bytes() == (tmp_path / "whole.csv").read_bytes()
    assert _without_wall(metrics) == _without_wall(whole.metrics)


def test_rows_appended_one_by_one_stream_the_same_file(tmp_path, fly):
    """The offboard's path (one tuple a row, as ``log_row`` makes them) writes the same
    bytes and metrics as the whole-run writer."""
    cols = fly("steps_short").columns
    rows = list(map(tuple, rows_of(cols).tolist()))
    log = RunLog(tmp_path / "rows")
    for r in rows:
        log.append_row(r)
    log.close()
    write_csv(rows_to_columns(rows), tmp_path / "whole.csv")
    assert (tmp_path / "rows" / "timeseries.csv").read_bytes() == (
        tmp_path / "whole.csv").read_bytes()
    assert log.result() == compute_metrics(cols)


@pytest.mark.parametrize("name, compiled", [("steps", True), ("figure8", True),
                                            ("steps_short", False)])
def test_blocks_and_windows_do_not_change_a_single_bit(monkeypatch, name, compiled):
    """One block for the whole run (and one reference/ideal window) against odd-sized
    blocks and windows that cut the run everywhere: the same rows, bit for bit."""
    mission = load_mission(ROOT / "missions" / f"{name}.yaml")
    n = round(mission.duration_s * mission.controller.rate_hz)
    runs = []
    for block, window in ((n, n), (997, 613)):
        monkeypatch.setattr(closed_loop, "BLOCK_PERIODS", block)
        monkeypatch.setattr(blocks, "WINDOW_PERIODS", window)
        got: list[np.ndarray] = []
        fly(mission, lambda r, got=got: got.append(r.copy()), progress=False,
            compiled=compiled)
        assert max(len(g) for g in got) <= block
        runs.append(np.concatenate(got))
    assert runs[0].shape == (n, len(COLUMNS))
    assert runs[0].tobytes() == runs[1].tobytes()


def test_parquet_holds_the_csv_values_unrounded(tmp_path, fly):
    """``--format parquet``: the whole run's float64 values exactly; printed as the CSV
    prints them, the CSV's bytes."""
    mission = load_mission(ROOT / "missions" / "steps.yaml")
    pq_path, pq_metrics = _streamed(mission, tmp_path / "pq", "parquet")
    csv_path, csv_metrics = _streamed(mission, tmp_path / "csv", "csv")
    assert pq_path.suffix == ".parquet"
    cols = read_parquet(pq_path)
    whole = fly("steps").columns
    assert list(cols) == list(COLUMNS)
    for c in COLUMNS:
        assert cols[c].tobytes() == whole[c].tobytes(), c
    body = csv_path.read_bytes().split(b"\n", 1)[1]
    assert format_rows(rows_of(cols)) == body
    assert _without_wall(pq_metrics) == _without_wall(csv_metrics)


def test_parquet_parts_stream(tmp_path, monkeypatch):
    """Rows beyond a part are written as complete files before the end, the rest journaled
    at every flush; after ``close`` only parts remain, and the directory reads whole (by
    the log reader and by pyarrow's own dataset reader)."""
    import pyarrow.parquet as pq

    monkeypatch.setattr(parquet_log, "PART_ROWS", 1000)
    rows = np.random.default_rng(3).standard_normal((2500, len(COLUMNS)))
    w = TimeseriesWriter(tmp_path / "t.parquet", "parquet")
    w.append(rows[:1500])
    w.append(rows[1500:])
    w.flush()
    assert sorted(p.name for p in (tmp_path / "t.parquet").iterdir()) == [
        "_tail-00002.arrows", "part-00000.parquet", "part-00001.parquet"]
    assert rows_of(read_parquet(tmp_path / "t.parquet")).tobytes() == rows.tobytes()
    w.close()
    assert sorted(p.name for p in (tmp_path / "t.parquet").iterdir()) == [
        "part-00000.parquet", "part-00001.parquet", "part-00002.parquet"]
    assert rows_of(read_parquet(tmp_path / "t.parquet")).tobytes() == rows.tobytes()
    table = pq.read_table(tmp_path / "t.parquet")
    assert table.column_names == list(COLUMNS) and table.num_rows == len(rows)


def test_a_killed_parquet_log_reads_up_to_its_last_flush(tmp_path, monkeypatch):
    """The writer dropped without ``close`` (what a kill leaves), its journal's last batch
    cut short: the parts and every whole journal batch read, in order; a journal whose part
    was already written (a kill between the part and the journal's removal) is not read
    twice; a journal cut inside its schema reads as no rows."""
    monkeypatch.setattr(parquet_log, "PART_ROWS", 1000)
    rows = np.random.default_rng(4).standard_normal((2300, len(COLUMNS)))
    folder = tmp_path / "t.parquet"
    w = TimeseriesWriter(folder, "parquet")
    for a, b in ((0, 1200), (1200, 1250), (1250, 1300)):
        w.append(rows[a:b])
        w.flush()
    tail = folder / "_tail-00001.arrows"
    whole = tail.read_bytes()
    tail.write_bytes(whole[:-100])  # the kill in the middle of the last batch
    assert rows_of(read_timeseries(folder)).tobytes() == rows[:1250].tobytes()
    tail.write_bytes(whole)
    assert rows_of(read_timeseries(folder)).tobytes() == rows[:1300].tobytes()
    w.append(rows[1300:])
    w.flush()  # part 1 written, its journal removed, part 2's journal begun
    stale = folder / "_tail-00001.arrows"
    stale.write_bytes(whole)  # as if killed before the removal
    assert rows_of(read_timeseries(folder)).tobytes() == rows.tobytes()
    (folder / "_tail-00002.arrows").write_bytes(b"\xff\xff")  # schema cut short
    assert rows_of(read_timeseries(folder)).tobytes() == rows[:2000].tobytes()


def _c_format(values: np.ndarray) -> bytes:
    return "".join(",".join("%.9g" % v for v in row) + "\n"  # noqa: UP031
                   for row in values.tolist()).encode()


def test_the_compiled_format_is_cs_g9():
    """Random magnitudes over the whole double range, random bit patterns, rounding ties,
    powers of ten and the special values: the bytes of Python's (C's) ``%.9g``."""
    rng = np.random.default_rng(7)
    mags = rng.standard_normal(40_000) * 10.0 ** rng.integers(-320, 308, 40_000)
    bits = rng.integers(0, 2**64 - 1, 40_000, dtype=np.uint64).view(np.float64)  # NaNs too
    ties = np.concatenate([(rng.integers(1e8, 1e9, 2000) + 0.5) * 10.0 ** k
                           for k in range(-12, 6)])
    special = np.array([0.0, -0.0, np.nan, np.inf, -np.inf, 5e-324, 1e-310, 1.7976931348623157e308,
                        1e-5, 1e-4, 0.0001, 9.999999995, 999999999.5, 1e9, 1e16, 0.5, 2.5,
                        123456789.0, 1234567890.0, 1e-290, 1e290, 0.1, 1 / 3, math.pi])
    powers = np.array([10.0**k for k in range(-300, 300)] + [-(10.0**k) for k in range(-20, 20)])
    subnormal = rng.integers(1, 2**52, 40_000, dtype=np.uint64).view(np.float64)
    near_tiny = rng.random(40_000) * 10.0 ** rng.integers(-308, -270, 40_000)
    for values in (mags, bits, ties, special, powers, subnormal, near_tiny):
        data = values[: len(values) - len(values) % 8].reshape(-1, 8)
        assert format_rows(data) == _c_format(data)


def test_the_writer_flushes_within_its_interval(tmp_path, monkeypatch):
    """Rows are on disk (readable by another process) once ``flush_s`` has passed since
    the last flush, not at the end; a clock of the test's own, no wall time."""
    now = [100.0]
    monkeypatch.setattr(log_file.time, "monotonic", lambda: now[0])
    w = TimeseriesWriter(tmp_path / "t.csv", flush_s=1.0)
    rows = np.arange(30 * len(COLUMNS), dtype=float).reshape(30, len(COLUMNS))
    w.append(rows[:10])
    assert len(read_csv(tmp_path / "t.csv")["t"]) == 0  # within the interval: held
    now[0] += 1.0
    w.append(rows[10:20])
    assert len(read_csv(tmp_path / "t.csv")["t"]) == 20  # the interval passed: on disk
    now[0] += 0.5
    for r in rows[20:]:
        w.append_row(tuple(r))
    assert len(read_csv(tmp_path / "t.csv")["t"]) == 20
    now[0] += 0.5
    w.append_row(tuple(rows[-1]))
    assert len(read_csv(tmp_path / "t.csv")["t"]) == 31


def test_a_line_cut_short_reads_up_to_the_last_whole_row(tmp_path):
    rows = np.random.default_rng(1).standard_normal((50, len(COLUMNS)))
    w = TimeseriesWriter(tmp_path / "t.csv")
    w.append(rows)
    w.close()
    data = (tmp_path / "t.csv").read_bytes()
    (tmp_path / "t.csv").write_bytes(data[:-40])  # a kill in the middle of the last row
    cols = read_csv(tmp_path / "t.csv")
    assert rows_of(cols).shape == (49, len(COLUMNS))
    assert format_rows(rows_of(cols)) == format_rows(rows[:49])


def _bucket_extremes_kept(rows: np.ndarray, kept: np.ndarray, bucket_rows: int) -> None:
    sig, ksig = plotted_signals(rows), plotted_signals(kept)
    kt = kept[:, 0]
    for b0 in range(0, len(rows), bucket_rows):
        s = sig[b0:b0 + bucket_rows]
        t0, t1 = rows[b0, 0], rows[min(b0 + bucket_rows, len(rows)) - 1, 0]
        ks = ksig[(kt >= t0) & (kt <= t1)]
        for j in range(s.shape[1]):
            col = s[:, j][np.isfinite(s[:, j])]
            if col.size:
                assert col.max() in ks[:, j] and col.min() in ks[:, j], (b0, j)


def test_decimation_keeps_every_extreme(fly):
    """A long synthetic run (an hour of noise, steps and a one-row spike), fed in blocks of
    odd sizes: the kept rows are few, and each bucket's min and max of every plotted
    signal (actual − ideal included) are among them, with their times."""
    rng = np.random.default_rng(5)
    n = 900_000
    rows = np.zeros((n, len(COLUMNS)))
    rows[:, 0] = np.arange(n) / 250.0
    c = {name: i for i, name in enumerate(COLUMNS)}
    for a in ("x", "y", "z", "psi"):
        rows[:, c[f"{a}_ref"]] = np.where((np.arange(n) // 5000) % 2 == 0, 0.0, 1.0)
        rows[:, c[a]] = rows[:, c[f"{a}_ref"]] + 1e-3 * rng.standard_normal(n)
        if a != "psi":
            rows[:, c[f"{a}_ideal"]] = rows[:, c[f"{a}_ref"]]
    rows[123_457, c["x"]] += 0.5  # a one-row spike: the step's peak must not be lost
    rows[: n // 2, c["omega1"]] = np.nan  # NaN columns (an attitude-mode log) are ignored
    d = Decimator(plotted_signals, max_buckets=500)
    i = 0
    for size in (1, 7, 4096, 100_003, 250, 33_333) * 10 + (n,):
        d.add(rows[i:i + size])
        i += size
        if i >= n:
            break
    kept = d.rows()
    assert d.rows_seen == n
    assert len(kept) <= 500 * 2 * plotted_signals(kept[:1]).shape[1]
    assert len(kept) < n / 50
    assert rows[123_457].tobytes() in {r.tobytes() for r in kept}
    _bucket_extremes_kept(rows, kept, d.bucket_rows)


def test_a_short_run_plots_every_row(fly):
    """At or below ``max_buckets`` rows nothing is dropped."""
    rows = rows_of(fly("steps_short").columns)[:1000]
    d = Decimator(plotted_signals, max_buckets=1000)
    d.add(rows)
    assert d.rows().tobytes() == rows.tobytes()


def test_report_reads_an_output_directory(tmp_path, capsys):
    """``qfsitl simulate`` then ``qfsitl report DIR --json``: the metrics of the streamed
    file, equal (within the CSV's 9 digits) to those metrics.json holds."""
    out = tmp_path / "run"
    assert cli.main(["simulate", "--mission", str(ROOT / "missions" / "steps_short.yaml"),
                     "--out", str(out), "--quiet", "--format", "parquet"]) == 0
    capsys.readouterr()
    assert cli.main(["report", str(out), "--json"]) == 0
    reported = json.loads(capsys.readouterr().out)
    written = json.loads((out / "metrics.json").read_text())
    assert reported["mission"] == written["mission"]
    for a in "xyz":  # parquet: full precision, the same numbers
        assert reported["axes"][a] == written["axes"][a]
    rate_hz = load_mission(ROOT / "missions" / "steps_short.yaml").controller.rate_hz
    assert read_timeseries(out)["t"].size == round(written["sim_time_s"] * rate_hz)


def test_a_background_log_raises_its_writers_error(tmp_path, monkeypatch):
    """``RunLog(background=True)``: the thread's rows are the caller's (the file equals the
    synchronous one), and an error while writing reaches the caller at ``close``."""
    rows = np.random.default_rng(2).standard_normal((3000, len(COLUMNS)))
    for background in (False, True):
        log = RunLog(tmp_path / str(background), background=background)
        for a in range(0, 3000, 700):
            log.append(rows[a:a + 700])
        log.close()
    assert (tmp_path / "True" / "timeseries.csv").read_bytes() == (
        tmp_path / "False" / "timeseries.csv").read_bytes()

    def disk_full(self, rows, copy=True):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(log_file.TimeseriesWriter, "append", disk_full)
    log = RunLog(tmp_path / "full", background=True)
    log.append(rows)
    with pytest.raises(OSError, match="No space"):
        log.close()
