"""Metrics of a run: actual against the ideal response, per flat output.

One implementation for ``simulate``, ``offboard`` and the tools that read recordings.
The amplitude of an axis is the range of its reference over the run (a 0 → 1 → 0 m step
sequence has amplitude 1 m); tolerances are fractions of it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from qfsitl.analysis.timeseries import Columns

AXES = ("x", "y", "z")
STEADY_WINDOW_S = 2.0


def axis_metrics(columns: Columns, axis: str, steady_window_s: float = STEADY_WINDOW_S
                 ) -> dict[str, float]:
    """RMS and max of actual - ideal (m), steady-state error ref - actual (m), amplitude (m)."""
    t = columns["t"]
    act, ideal, ref = columns[axis], columns[f"{axis}_ideal"], columns[f"{axis}_ref"]
    err = act - ideal
    amp = float(ref.max() - ref.min()) if ref.size else 0.0
    tail = t >= t[-1] - steady_window_s if t.size else np.zeros(0, dtype=bool)
    out = {
        "rms_m": float(np.sqrt(np.mean(err**2))) if err.size else 0.0,
        "max_m": float(np.max(np.abs(err))) if err.size else 0.0,
        "steady_state_error_m": float(np.mean(ref[tail] - act[tail])) if tail.any() else 0.0,
        "amplitude_m": amp,
    }
    out["rms_fraction"] = out["rms_m"] / amp if amp > 0 else 0.0
    out["max_fraction"] = out["max_m"] / amp if amp > 0 else 0.0
    return out


def yaw_metrics(columns: Columns) -> dict[str, float]:
    """RMS and max of the yaw tracking error ψ_ref - ψ (rad, wrapped)."""
    e = np.angle(np.exp(1j * (columns["psi_ref"] - columns["psi"])))
    return {"rms_rad": float(np.sqrt(np.mean(e**2))), "max_rad": float(np.max(np.abs(e)))}


def compute_metrics(columns: Columns, *, wall_time_s: float | None = None,
                    extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The metrics.json content of a run."""
    t = columns["t"]
    sim_time = float(t[-1] - t[0]) + (float(t[1] - t[0]) if t.size > 1 else 0.0)
    out: dict[str, Any] = dict(extra or {})
    out["axes"] = {a: axis_metrics(columns, a) for a in AXES}
    out["yaw"] = yaw_metrics(columns)
    out["sim_time_s"] = sim_time
    if wall_time_s is not None:
        out["wall_time_s"] = wall_time_s
        out["real_time_factor"] = sim_time / wall_time_s if wall_time_s > 0 else float("inf")
    return out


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
