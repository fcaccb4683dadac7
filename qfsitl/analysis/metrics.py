"""Metrics of a run: actual against the ideal response, per flat output.

One implementation for ``simulate``, ``offboard`` and the tools that read recordings, fed a
block of rows at a time (``RunningMetrics``) or a whole run (``compute_metrics``).
The amplitude of an axis is the range of its reference over the run (a 0 → 1 → 0 m step
sequence has amplitude 1 m); tolerances are fractions of it.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from qfsitl.analysis.timeseries import Columns

AXES = ("x", "y", "z")
STEADY_WINDOW_S = 2.0
#: Sums run over blocks of this many rows counted from the run's first row, whatever the
#: blocks the rows arrive in: a streamed run and the same run held whole sum the same
#: numbers in the same order (``math.fsum`` of the block sums), so their metrics are equal.
SUM_BLOCK_ROWS = 4096


class _BlockSum:
    """Σ of a series fed in any pieces: exact sum of fixed-size block sums."""

    def __init__(self) -> None:
        self.n = 0
        self._blocks: list[float] = []
        self._pending: list[np.ndarray] = []
        self._held = 0

    def add(self, v: np.ndarray) -> None:
        self.n += v.size
        self._pending.append(v)
        self._held += v.size
        if self._held >= SUM_BLOCK_ROWS:
            data = np.concatenate(self._pending)
            full = len(data) - len(data) % SUM_BLOCK_ROWS
            for i in range(0, full, SUM_BLOCK_ROWS):
                self._blocks.append(float(np.sum(data[i:i + SUM_BLOCK_ROWS])))
            self._pending, self._held = [data[full:]], len(data) - full

    def total(self) -> float:
        rest = [float(np.sum(np.concatenate(self._pending)))] if self._held else []
        return math.fsum(self._blocks + rest)

    def mean(self) -> float:
        return self.total() / self.n if self.n else 0.0


def _wrapped_yaw_error(columns: Columns) -> np.ndarray:
    return np.angle(np.exp(1j * (columns["psi_ref"] - columns["psi"])))


class RunningMetrics:
    """The metrics of a run fed a block of rows at a time (``add``; ``result`` at the end):
    what they need is held in sums, extremes and the last ``steady_window_s`` of errors,
    never the whole run. ``compute_metrics`` feeds a whole run at once: the same numbers."""

    def __init__(self, steady_window_s: float = STEADY_WINDOW_S) -> None:
        self.window_s = steady_window_s
        self._sq = {a: _BlockSum() for a in AXES}
        self._max = dict.fromkeys(AXES, 0.0)
        self._ref_lo = dict.fromkeys(AXES, math.inf)
        self._ref_hi = dict.fromkeys(AXES, -math.inf)
        self._yaw_sq = _BlockSum()
        self._yaw_max = 0.0
        self._t: list[float] = []  # the first two times
        self._t_last = math.nan
        self._tail: list[tuple[np.ndarray, dict[str, np.ndarray]]] = []  # (t, ref − act)

    @property
    def rows(self) -> int:
        """Rows fed so far."""
        return self._yaw_sq.n

    def add(self, columns: Columns) -> None:
        """A block of rows, as columns."""
        t = np.array(columns["t"], dtype=float)  # a copy: the block's buffer may be reused
        if not t.size:
            return
        for a in AXES:
            act, ref = columns[a], columns[f"{a}_ref"]
            err = act - columns[f"{a}_ideal"]
            self._sq[a].add(err**2)
            self._max[a] = max(self._max[a], float(np.max(np.abs(err))))
            self._ref_lo[a] = min(self._ref_lo[a], float(ref.min()))
            self._ref_hi[a] = max(self._ref_hi[a], float(ref.max()))
        e = _wrapped_yaw_error(columns)
        self._yaw_sq.add(e**2)
        self._yaw_max = max(self._yaw_max, float(np.max(np.abs(e))))
        self._t += t[:2 - len(self._t)].tolist() if len(self._t) < 2 else []
        self._t_last = float(t[-1])
        self._tail.append((t, {a: columns[f"{a}_ref"] - columns[a] for a in AXES}))
        while len(self._tail) > 1 and self._tail[1][0][0] < self._t_last - self.window_s:
            self._tail.pop(0)  # a block wholly before the window (the next starts before it)

    def _axis(self, a: str, tail: np.ndarray, diff: np.ndarray) -> dict[str, float]:
        n = self._sq[a].n
        amp = self._ref_hi[a] - self._ref_lo[a] if n else 0.0
        out = {
            "rms_m": float(np.sqrt(self._sq[a].mean())) if n else 0.0,
            "max_m": self._max[a] if n else 0.0,
            "steady_state_error_m": float(np.mean(diff[tail])) if tail.any() else 0.0,
            "amplitude_m": amp,
        }
        out["rms_fraction"] = out["rms_m"] / amp if amp > 0 else 0.0
        out["max_fraction"] = out["max_m"] / amp if amp > 0 else 0.0
        return out

    def result(self, *, wall_time_s: float | None = None,
               extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """The metrics.json content of the rows fed."""
        if not self._t:
            raise ValueError("no rows: a run's metrics need at least one")
        t = np.concatenate([b[0] for b in self._tail])
        tail = t >= self._t_last - self.window_s
        out: dict[str, Any] = dict(extra or {})
        out["axes"] = {a: self._axis(a, tail, np.concatenate([b[1][a] for b in self._tail]))
                       for a in AXES}
        out["yaw"] = {"rms_rad": float(np.sqrt(self._yaw_sq.mean())),
                      "max_rad": self._yaw_max}
        t0 = self._t[0]
        sim_time = (self._t_last - t0) + (self._t[1] - t0 if len(self._t) > 1 else 0.0)
        out["sim_time_s"] = sim_time
        if wall_time_s is not None:
            out["wall_time_s"] = wall_time_s
            out["real_time_factor"] = sim_time / wall_time_s if wall_time_s > 0 else float("inf")
        return out


def compute_metrics(columns: Columns, *, wall_time_s: float | None = None,
                    extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The metrics.json content of a whole run (held in memory)."""
    m = RunningMetrics()
    m.add(columns)
    return m.result(wall_time_s=wall_time_s, extra=extra)


def check_tolerances(metrics: Mapping[str, Any], axes: Sequence[str], rms_fraction: float,
                     max_fraction: float) -> list[str]:
    """Failures of the mission's tolerances (empty when all hold)."""
    failures = []
    for a in axes:
        m = metrics["axes"][a]
        if m["amplitude_m"] <= 0:
            continue
        if m["rms_fraction"] > rms_fraction:
            failures.append(f"{a}: RMS {m['rms_fraction']:.2%} of the step > {rms_fraction:.2%}")
        if m["max_fraction"] > max_fraction:
            failures.append(f"{a}: max {m['max_fraction']:.2%} of the step > {max_fraction:.2%}")
    return failures


def summary(metrics: Mapping[str, Any]) -> str:
    """A short human-readable table."""
    lines = [f"{'axis':<5}{'amp m':>8}{'RMS m':>10}{'RMS %':>8}{'max m':>10}{'max %':>8}"
             f"{'ss err m':>11}"]
    for a, m in metrics["axes"].items():
        lines.append(
            f"{a:<5}{m['amplitude_m']:>8.3f}{m['rms_m']:>10.4f}{m['rms_fraction'] * 100:>7.2f}%"
            f"{m['max_m']:>10.4f}{m['max_fraction'] * 100:>7.2f}%{m['steady_state_error_m']:>11.4f}"
        )
    y = metrics["yaw"]
    lines.append(
        f"yaw  RMS {np.degrees(y['rms_rad']):.2f} deg, max {np.degrees(y['max_rad']):.2f} deg"
    )
    tail = f"simulated {metrics['sim_time_s']:.1f} s"
    if "wall_time_s" in metrics:
        tail += (f" in {metrics['wall_time_s']:.2f} s wall "
                 f"({metrics['real_time_factor']:.1f}x real time)")
    lines.append(tail)
    return "\n".join(lines)


def write_metrics_json(path: Path, metrics: Mapping[str, Any]) -> None:
    """A run's ``metrics.json``: indented, keys sorted, written whole or not at all (a
    temporary file beside it, then renamed: a reader, or a crash, never sees half)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)
