"""A campaign's report (``qfsitl.campaign.report``): its plots drawn by workers forked before
the flight, here when they died; the bands' matrices reshaped equal to the pivot."""

from __future__ import annotations

import os
import signal

import numpy as np
import pandas as pd
import pytest

from qfsitl.campaign import plots, report
from qfsitl.campaign.table import CHECK_PASSED, FAILED, METRIC_COLUMNS, OK, RUN, T


def _tables(runs: int = 6, samples: int = 20) -> tuple[pd.DataFrame, pd.DataFrame]:
    """A campaign's ``runs`` and sorted ``trajectories`` frames (one varied field)."""
    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 4.0, samples)
    traj = {RUN: np.repeat(np.arange(runs), samples), T: np.tile(t, runs)}
    for axis in ("x", "y", "z"):
        traj[axis] = rng.normal(size=runs * samples)
        traj[f"{axis}_ideal"] = np.tile(np.sin(t), runs)
    table = {RUN: np.arange(runs), OK: np.ones(runs, bool), FAILED: np.arange(runs) == 2,
             CHECK_PASSED: np.arange(runs) != 2,
             "controller.estimates.mass_scale": rng.uniform(0.7, 1.0, runs)}
    for col in METRIC_COLUMNS:
        table[col] = rng.uniform(0.0, 0.01, runs)
    return pd.DataFrame(table), pd.DataFrame(traj)


def _pivoted(traj: pd.DataFrame, column: str) -> tuple[np.ndarray, np.ndarray]:
    wide = traj.pivot(index=RUN, columns=T, values=column)
    return wide.columns.to_numpy(dtype=float), wide.to_numpy(dtype=float)


@pytest.mark.parametrize("cut", ["whole", "a run short", "unsorted"])
def test_the_bands_matrix_is_the_pivot(cut: str) -> None:
    _, traj = _tables()
    if cut == "a run short":  # not rectangular: NaN where run 3 has no sample
        traj = traj.drop(index=traj.index[(traj[RUN] == 3) & (traj[T] > 3.0)])
    elif cut == "unsorted":
        traj = traj.iloc[::-1]
    t, m = plots._matrix(traj, "x")
    want_t, want = _pivoted(traj, "x")
    assert t.tobytes() == want_t.tobytes()
    assert m.shape == want.shape
    assert np.array_equal(m, want, equal_nan=True)
    assert (cut == "a run short") == bool(np.isnan(m).any())


def _drawn_files(out) -> dict[str, bytes]:
    return {name: (out / name).read_bytes() for name in (plots.BANDS_FILE,
                                                         plots.SENSITIVITY_FILE)}


def test_the_workers_draw_the_plots_and_a_dead_one_is_replaced_here(tmp_path, monkeypatch):
    runs, traj = _tables()
    varied = ["controller.estimates.mass_scale"]
    here: list[int] = []
    real = plots.plot_bands

    def spy(*args, **kwargs):
        here.append(os.getpid())
        return real(*args, **kwargs)

    monkeypatch.setattr(report, "plot_bands", spy)
    for d in ("direct", "workers", "dead"):
        (tmp_path / d).mkdir()
    _, direct = report.write_report(tmp_path / "direct", runs, traj, varied, "t")
    assert here == [os.getpid()]

    workers = report.report_workers()
    assert workers.started
    summary, paths = report.write_report(tmp_path / "workers", runs, traj, varied, "t",
                                         workers=workers)
    assert here == [os.getpid()]  # drawn by the workers
    assert [p.name for p in paths] == [p.name for p in direct]
    assert _drawn_files(tmp_path / "workers") == _drawn_files(tmp_path / "direct")
    assert summary["runs"] == len(runs)

    dead = report.report_workers()
    assert dead.pid is not None
    os.kill(dead.pid, signal.SIGKILL)
    report.write_report(tmp_path / "dead", runs, traj, varied, "t", workers=dead)
    assert here == [os.getpid()] * 2  # drawn here
    assert _drawn_files(tmp_path / "dead") == _drawn_files(tmp_path / "direct")
