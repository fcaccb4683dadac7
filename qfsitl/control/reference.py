"""Trajectory generation: the flat outputs x, y, z, ψ with first and second derivatives.

References are pure functions of time, sampled on an array of times in one vectorised call
(the loops then read row k at control step k). Three kinds:

- ``StepReference``: piecewise-constant steps like the paper's; the derivatives are zero, so
  the ideal response is the designed second-order step response (optionally with each yaw
  step smoothed into a minimum-jerk turn of a given duration, where a yaw step saturates the
  rotors);
- ``SplineReference``: a quintic spline through timed waypoints (C⁴, at rest at both ends);
  its velocity and acceleration feed the feedforward term ξ̇°;
- ``MinJerkReference``: rest-to-rest minimum-jerk quintics between waypoints.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class FlatSamples:
    """Flat outputs on a time grid; paper E-frame (z up). Shapes (N, 3) and (N,)."""

    t_s: np.ndarray
    pos_m: np.ndarray
    vel_m_s: np.ndarray
    acc_m_s2: np.ndarray
    psi_rad: np.ndarray
    psi_rate_rad_s: np.ndarray
    psi_acc_rad_s2: np.ndarray

    def rows(self) -> list[tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...], float]]:
        """Every row as plain floats, (pos, vel, acc, ψ): the loops' per-step lookup."""
        return list(zip(
            map(tuple, self.pos_m.tolist()), map(tuple, self.vel_m_s.tolist()),
            map(tuple, self.acc_m_s2.tolist()), self.psi_rad.tolist(), strict=True,
        ))


class FlatReference(Protocol):
    """Anything that yields flat outputs and derivatives at given times."""

    def sample(self, t_s: np.ndarray) -> FlatSamples:
        """Flat outputs at times ``t_s``."""
        ...


class StepReference:
    """Steps: from each time t_k on, the listed outputs jump to new values (others hold)."""

    def __init__(self, start: tuple[float, float, float, float],
                 steps: list[tuple[float, dict[str, float]]], *,
                 yaw_turn_s: float = 0.0) -> None:
        """``start`` = (x, y, z, ψ rad); ``steps`` = [(t_s, {"x"|"y"|"z"|"psi": value})].

        ``yaw_turn_s`` > 0 turns each yaw step into a minimum-jerk turn of that duration
        starting at the step's time (ψ, ψ̇ and ψ̈ continuous); 0 keeps the paper's steps.
        """
        if not (yaw_turn_s >= 0.0 and np.isfinite(yaw_turn_s)):
            raise ValueError(f"yaw_turn_s must be finite and >= 0, got {yaw_turn_s!r}")
        self.yaw_turn_s = float(yaw_turn_s)
        self.times = np.array([t for t, _ in steps], dtype=float)
        values = [list(start)]
        index = {"x": 0, "y": 1, "z": 2, "psi": 3}
        for _, change in steps:
            row = list(values[-1])
            for key, val in change.items():
                row[index[key]] = val
            values.append(row)
        self.values = np.array(values, dtype=float)  # row j holds after step j-1

    def sample(self, t_s: np.ndarray) -> FlatSamples:
        """Piecewise constant, derivatives zero; yaw turns smoothed when ``yaw_turn_s`` > 0."""
        t = np.asarray(t_s, dtype=float)
        seg = np.searchsorted(self.times, t, side="right")
        v = self.values[seg]
        z3 = np.zeros((t.size, 3))
        if self.yaw_turn_s <= 0.0:
            z1 = np.zeros(t.size)
            return FlatSamples(t, v[:, :3].copy(), z3, z3.copy(), v[:, 3].copy(), z1, z1.copy())
        psi, rate, acc = self._smooth_yaw(t)
        return FlatSamples(t, v[:, :3].copy(), z3, z3.copy(), psi, rate, acc)

    def _smooth_yaw(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """ψ, ψ̇, ψ̈: the start value plus one minimum-jerk turn per yaw step (superposed,
        so turns closer than ``yaw_turn_s`` still sum to the steps' values)."""
        h = self.yaw_turn_s
        psi = np.full(t.size, self.values[0, 3])
        rate = np.zeros(t.size)
        acc = np.zeros(t.size)
        for t_k, d_psi in zip(self.times, np.diff(self.values[:, 3]), strict=True):
            if d_psi == 0.0:
                continue
            s, ds, dds = min_jerk_profile((t - t_k) / h, h)
            psi += d_psi * s
            rate += d_psi * ds
            acc += d_psi * dds
        return psi, rate, acc

    def amplitudes(self) -> np.ndarray:
        """Largest single step per output (x, y, z, ψ): the scale of the tolerances."""
        d = np.abs(np.diff(self.values, axis=0))
        return d.max(axis=0) if d.size else np.zeros(4)


def min_jerk_profile(tau: np.ndarray, duration_s: float | np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ for τ = (t − t0)/T clipped to [0, 1], and ds/dt, d²s/dt²
    (zero outside the segment) for a segment of ``duration_s`` = T."""
    raw = np.asarray(tau, dtype=float)
    x = np.clip(raw, 0.0, 1.0)
    inside = (raw > 0.0) & (raw < 1.0)
    s = x**3 * (10 - 15 * x + 6 * x**2)
    ds = np.where(inside, 30 * x**2 * (1 - x) ** 2 / duration_s, 0.0)
    dds = np.where(inside, 60 * x * (1 - x) * (1 - 2 * x) / duration_s**2, 0.0)
    return s, ds, dds


def _waypoint_arrays(waypoints: list[tuple[float, float, float, float, float]]
                     ) -> tuple[np.ndarray, np.ndarray]:
    wp = np.array(waypoints, dtype=float)
    t, q = wp[:, 0], wp[:, 1:5].copy()
    q[:, 3] = np.unwrap(q[:, 3])
    return t, q


class SplineReference:
    """Quintic spline through (t, x, y, z, ψ) waypoints, zero velocity/acceleration at the ends."""

    def __init__(self, waypoints: list[tuple[float, float, float, float, float]]) -> None:
        t, q = _waypoint_arrays(waypoints)
        self.t0, self.t1 = float(t[0]), float(t[-1])
        self.q0, self.q1 = q[0], q[-1]
        k = 5 if len(t) >= 6 else 3
        bc = [(1, np.zeros(4)), (2, np.zeros(4))][: (k - 1) // 2]
        from scipy.interpolate import make_interp_spline  # a quarter second: splines only

        self.spline = make_interp_spline(t, q, k=k, bc_type=(bc, bc), axis=0)

    def sample(self, t_s: np.ndarray) -> FlatSamples:
        """Spline inside [t0, t1], at rest outside."""
        t = np.asarray(t_s, dtype=float)
        tc = np.clip(t, self.t0, self.t1)
        inside = ((t >= self.t0) & (t <= self.t1))[:, None]
        p = self.spline(tc)
        v = np.where(inside, self.spline(tc, 1), 0.0)
        a = np.where(inside, self.spline(tc, 2), 0.0)
        return FlatSamples(t, p[:, :3], v[:, :3], a[:, :3], p[:, 3], v[:, 3], a[:, 3])


class MinJerkReference:
    """Rest-to-rest minimum-jerk segments: s(τ) = 10τ³ - 15τ⁴ + 6τ⁵ between waypoints."""

    def __init__(self, waypoints: list[tuple[float, float, float, float, float]]) -> None:
        self.t, self.q = _waypoint_arrays(waypoints)

    def sample(self, t_s: np.ndarray) -> FlatSamples:
        """Piecewise quintic, at rest at every waypoint."""
        t = np.asarray(t_s, dtype=float)
        tw, q = self.t, self.q
        j = np.clip(np.searchsorted(tw, t, side="right") - 1, 0, len(tw) - 2)
        h = tw[j + 1] - tw[j]
        s, ds, dds = min_jerk_profile((t - tw[j]) / h, h)
        moving = ((t > tw[0]) & (t < tw[-1]))[:, None]
        dq = q[j + 1] - q[j]
        p = q[j] + dq * s[:, None]
        v = np.where(moving, dq * ds[:, None], 0.0)
        a = np.where(moving, dq * dds[:, None], 0.0)
        return FlatSamples(t, p[:, :3], v[:, :3], a[:, :3], p[:, 3], v[:, 3], a[:, 3])
