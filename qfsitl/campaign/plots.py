"""A campaign's PNG plots: percentile bands of x, y, z around the ideal, and each metric
against each varied field (failed runs in red). matplotlib is imported when a figure is drawn
(a campaign's client forks its drawers before the flight: ``qfsitl.campaign.report``)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from qfsitl.analysis.metrics import AXES
from qfsitl.analysis.plots import _pyplot
from qfsitl.campaign.table import FAILED, OK, RUN, T

BANDS_FILE = "bands.png"
SENSITIVITY_FILE = "sensitivity.png"
BANDS = ((5, 95, 0.18), (25, 75, 0.35))  # (low, high percentile, opacity)
# (column, scale, unit) of each row of the sensitivity plot: actual - ideal, RMS, in mm
SENSITIVITY_METRICS = tuple((f"{a}.rms_m", 1000.0, "mm") for a in AXES)


def _matrix(traj: pd.DataFrame, column: str) -> tuple[np.ndarray, np.ndarray]:
    """Times (s) and a runs x times matrix of ``column`` (NaN where a run has no sample).
    Rows sorted by (run, time) with every run at the same times (a campaign's
    ``trajectories.parquet``) are that matrix already, reshaped; any others are pivoted
    (the same matrix; the pivot took 0.2 s a column of a 1000-run campaign)."""
    runs = traj[RUN].to_numpy()
    t = traj[T].to_numpy(dtype=float)
    first = np.flatnonzero(np.r_[True, runs[1:] != runs[:-1]]) if len(runs) else runs
    n = len(first)
    if n and len(t) % n == 0:
        width = len(t) // n
        grid = t[:width]
        if (np.array_equal(first, np.arange(n) * width) and np.all(np.diff(runs[first]) > 0)
                and np.all(np.diff(grid) > 0) and np.array_equal(t.reshape(n, width),
                                                                np.broadcast_to(grid, (n, width)))):
            return grid.copy(), traj[column].to_numpy(dtype=float).reshape(n, width).copy()
    wide = traj.pivot(index=RUN, columns=T, values=column)
    return wide.columns.to_numpy(dtype=float), wide.to_numpy(dtype=float)


def _percentile(m: np.ndarray, q: float | None) -> np.ndarray:
    """Per column (time) the ``q`` % percentile of ``m`` over the runs (None: the median),
    NaN ignored. numpy's ``nanpercentile`` and ``nanmedian`` go column by column in Python
    (2 s of a 1000-run campaign's plot), and give what ``percentile`` and ``median`` give
    when there is no NaN: only a matrix with NaN takes them."""
    nan = bool(np.isnan(m).any())
    if q is None:
        return np.nanmedian(m, axis=0) if nan else np.median(m, axis=0)
    return np.nanpercentile(m, q, axis=0) if nan else np.percentile(m, q, axis=0)


def plot_bands(traj: pd.DataFrame, runs: pd.DataFrame, out: Path, title: str) -> Path:
    """x, y, z of the runs that flew: median and 5–95 / 25–75 % bands, with the ideal."""
    plt = _pyplot()
    flown = traj[traj[RUN].isin(runs.loc[runs[OK], RUN])]
    fig, axes = plt.subplots(len(AXES), 1, figsize=(9, 7.5), sharex=True)
    for ax, axis in zip(axes, AXES, strict=True):
        if flown.empty:
            ax.text(0.5, 0.5, "no run flew", transform=ax.transAxes, ha="center")
            continue
        t, actual = _matrix(flown, axis)
        _, ideal = _matrix(flown, f"{axis}_ideal")
        for low, high, alpha in BANDS:
            ax.fill_between(t, _percentile(actual, low), _percentile(actual, high),
                            color="tab:red", alpha=alpha, lw=0, label=f"{low}–{high} %")
        ax.plot(t, _percentile(actual, None), "-", color="tab:red", lw=1.0, label="median")
        ax.plot(t, _percentile(ideal, None), "--", color="tab:blue", lw=1.2, label="ideal")
        ax.set_ylabel(f"{axis} [m]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"{title}: {int(runs[OK].sum())} of {len(runs)} runs flew")
    fig.tight_layout()
    path = out / BANDS_FILE
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def sensitivity_fields(runs: pd.DataFrame, varied: Sequence[str]) -> list[str]:
    """The varied fields ``plot_sensitivity`` draws (numeric, not bool): none, no figure."""
    return [v for v in varied if pd.api.types.is_numeric_dtype(runs[v])
            and not pd.api.types.is_bool_dtype(runs[v])]


def plot_sensitivity(runs: pd.DataFrame, varied: Sequence[str], out: Path, title: str,
                     metrics: Sequence[tuple[str, float, str]] = SENSITIVITY_METRICS
                     ) -> Path | None:
    """One panel per (metric, varied field): the metric of each run against the field's value."""
    numeric = sensitivity_fields(runs, varied)
    if not numeric:
        return None
    plt = _pyplot()
    fig, axes = plt.subplots(len(metrics), len(numeric), squeeze=False,
                             figsize=(3.6 * len(numeric) + 1, 2.4 * len(metrics) + 0.6))
    good, bad = runs[~runs[FAILED]], runs[runs[FAILED]]
    for j, field in enumerate(numeric):
        for i, (metric, scale, unit) in enumerate(metrics):
            ax = axes[i][j]
            ax.plot(good[field], good[metric] * scale, ".", ms=3, color="tab:blue",
                    label="check passed")
            ax.plot(bad[field], bad[metric] * scale, ".", ms=4, color="tab:red", label="failed")
            ax.grid(True, alpha=0.3)
            if j == 0:
                ax.set_ylabel(f"{metric} [{unit}]", fontsize=8)
            if i == len(metrics) - 1:
                ax.set_xlabel(field, fontsize=8)
            ax.tick_params(labelsize=7)
    axes[0][0].legend(fontsize=7, loc="best")
    fig.suptitle(f"{title}: metric against each varied field")
    fig.tight_layout()
    path = out / SENSITIVITY_FILE
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
