"""The columns of a campaign's tables: one row per run, and the runs' sampled trajectories.

``runs.parquet``: ``run`` (index), one column per varied field named by its path (and
``seed``), ``ok`` (the run flew to its end with finite metrics), ``error`` (why not, else
empty), ``check_passed`` (the mission's ``check`` tolerances held), ``failed`` (not ok or
check failed), then the metrics of ``metrics.json`` flattened as ``<axis>.<metric>``
(``x.rms_fraction``, ``z.steady_state_error_m``, ``yaw.max_rad``, ``wall_time_s``: the
run's flight, s; for a run flown in a batch, its share of the batch's compiled call).

``trajectories.parquet``: ``run``, ``t_s`` every :data:`TRAJECTORY_PERIOD_S` and the columns
of :data:`TRAJECTORY_COLUMNS` (float32), for the percentile bands.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from qfsitl.analysis.metrics import AXES

RUN = "run"
OK = "ok"
ERROR = "error"
CHECK_PASSED = "check_passed"
FAILED = "failed"
AXIS_METRICS = ("rms_m", "max_m", "steady_state_error_m", "amplitude_m", "rms_fraction",
                "max_fraction")
YAW_METRICS = ("rms_rad", "max_rad")
METRIC_COLUMNS = (*(f"{a}.{m}" for a in AXES for m in AXIS_METRICS),
                  *(f"yaw.{m}" for m in YAW_METRICS), "wall_time_s")

TRAJECTORY_PERIOD_S = 0.1
TRAJECTORY_COLUMNS = (*AXES, *(f"{a}_ideal" for a in AXES))
T = "t_s"


def metric_row(metrics: Mapping[str, Any] | None) -> dict[str, float]:
    """The metric columns of one run (NaN throughout for a run without metrics)."""
    if metrics is None:
        return dict.fromkeys(METRIC_COLUMNS, math.nan)
    row = {f"{a}.{m}": float(metrics["axes"][a][m]) for a in AXES for m in AXIS_METRICS}
    row.update({f"yaw.{m}": float(metrics["yaw"][m]) for m in YAW_METRICS})
    row["wall_time_s"] = float(metrics.get("wall_time_s", math.nan))
    return row


def metrics_finite(row: Mapping[str, Any]) -> bool:
    """True when every metric column of ``row`` except the wall time is a finite number."""
    return all(math.isfinite(row[c]) for c in METRIC_COLUMNS if c != "wall_time_s")


def run_row(index: int, values: Mapping[str, Any], metrics: Mapping[str, Any] | None,
            error: str, check_failures: Sequence[str]) -> dict[str, Any]:
    """The ``runs.parquet`` row of one run."""
    row: dict[str, Any] = {RUN: index, **values}
    metric = metric_row(metrics)
    if not error and not metrics_finite(metric):
        error = "non-finite metrics (vehicle lost)"
    row[OK] = not error
    row[ERROR] = error
    row[CHECK_PASSED] = bool(row[OK] and not check_failures)
    row[FAILED] = not row[CHECK_PASSED]
    row.update(metric)
    return row


def sample_trajectory(index: int, columns: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The ``trajectories.parquet`` rows of one run: every TRAJECTORY_PERIOD_S of its log."""
    t = np.asarray(columns["t"], dtype=float)
    if t.size == 0:
        return {RUN: np.zeros(0, np.int64), T: np.zeros(0),
                **{c: np.zeros(0, np.float32) for c in TRAJECTORY_COLUMNS}}
    grid = np.arange(0.0, t[-1] + 1e-9, TRAJECTORY_PERIOD_S)
    idx = np.clip(np.searchsorted(t, grid - 1e-9), 0, t.size - 1)
    out: dict[str, np.ndarray] = {RUN: np.full(idx.size, index, np.int64),
                                  T: np.round(t[idx], 6)}
    for c in TRAJECTORY_COLUMNS:
        out[c] = np.asarray(columns[c])[idx].astype(np.float32)
    return out


def trajectory_table(trajectories: Sequence[Mapping[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The ``trajectories.parquet`` columns of several runs (``sample_trajectory``'s), one
    array per column, the runs in the order given."""
    names = (RUN, T, *TRAJECTORY_COLUMNS)
    if not trajectories:
        return sample_trajectory(0, {"t": np.zeros(0)})
    return {c: np.concatenate([t[c] for t in trajectories]) for c in names}
