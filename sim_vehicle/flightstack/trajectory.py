"""Straight-line trajectories for the navigator: a trapezoidal speed profile from one point to
another, with the speed and acceleration limited per direction (horizontal and vertical, up
and down, like PX4's MPC_XY_CRUISE / MPC_Z_V_AUTO_* / MPC_ACC_*), and yaw rate-limited.

Pure: a ``Segment`` is sampled at simulated time ``t_s`` and returns position, velocity and
acceleration (paper frame, NWU, z up) — the flatness position loop's reference and its
feedforward.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from qfsitl.math.rotations import as_vec3, wrap_pi

Vec3 = tuple[float, float, float]
ZERO: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Limits:
    """Speed [m/s] and acceleration [m/s^2] limits, yaw rate [rad/s]."""

    speed_xy_m_s: float
    speed_up_m_s: float
    speed_down_m_s: float
    acc_xy_m_s2: float
    acc_z_m_s2: float
    yaw_rate_rad_s: float


def _along(unit: Vec3, xy: float, up: float, down: float) -> float:
    """The largest magnitude along ``unit`` whose horizontal and vertical parts respect the
    limits ``xy`` and ``up``/``down``."""
    h = math.hypot(unit[0], unit[1])
    v = unit[2]
    out = math.inf
    if h > 1e-9:
        out = xy / h
    if abs(v) > 1e-9:
        out = min(out, (up if v > 0 else down) / abs(v))
    return out


@dataclass(frozen=True)
class Segment:
    """From ``start_m`` (at rest) to ``end_m`` (at rest), leaving at ``t0_s``; yaw from
    ``psi_start_rad`` to ``psi_end_rad`` the short way round at the yaw rate limit."""

    start_m: Vec3
    end_m: Vec3
    t0_s: float
    limits: Limits
    psi_start_rad: float = 0.0
    psi_end_rad: float = 0.0

    @property
    def length_m(self) -> float:
        """Distance from start to end [m]."""
        return math.dist(self.start_m, self.end_m)

    def _profile(self) -> tuple[Vec3, float, float, float, float]:
        """(unit direction, peak speed, acceleration, acceleration time, total time)."""
        d = self.length_m
        if d < 1e-9:
            return ZERO, 0.0, 0.0, 0.0, 0.0
        unit = as_vec3((e - s) / d for s, e in zip(self.start_m, self.end_m, strict=True))
        lim = self.limits
        v = _along(unit, lim.speed_xy_m_s, lim.speed_up_m_s, lim.speed_down_m_s)
        a = _along(unit, lim.acc_xy_m_s2, lim.acc_z_m_s2, lim.acc_z_m_s2)
        if v * v / a > d:  # triangle: the peak speed is never reached
            v = math.sqrt(a * d)
        ta = v / a
        total = 2.0 * ta + (d - v * ta) / v
        return unit, v, a, ta, total

    @property
    def duration_s(self) -> float:
        """Time from start to end [s] (position; yaw may take longer, see ``yaw_time_s``)."""
        return max(self._profile()[4], self.yaw_time_s)

    @property
    def yaw_time_s(self) -> float:
        """Time the yaw change takes at the yaw rate limit [s]."""
        return abs(wrap_pi(self.psi_end_rad - self.psi_start_rad)) / self.limits.yaw_rate_rad_s

    def psi_at(self, t_s: float) -> float:
        """Yaw reference [rad] at ``t_s``."""
        delta = wrap_pi(self.psi_end_rad - self.psi_start_rad)
        step = self.limits.yaw_rate_rad_s * max(t_s - self.t0_s, 0.0)
        return wrap_pi(self.psi_start_rad + math.copysign(min(abs(delta), step), delta))

    def sample(self, t_s: float) -> tuple[Vec3, Vec3, Vec3]:
        """(position [m], velocity [m/s], acceleration [m/s^2]) at ``t_s``."""
        unit, v, a, ta, total = self._profile()
        tau = t_s - self.t0_s
        d = self.length_m
        if total <= 0.0 or tau >= total:
            return self.end_m, ZERO, ZERO
        if tau <= 0.0:
            return self.start_m, ZERO, ZERO
        if tau < ta:
            s, sd, sdd = 0.5 * a * tau * tau, a * tau, a
        elif tau < total - ta:
            s, sd, sdd = 0.5 * a * ta * ta + v * (tau - ta), v, 0.0
        else:
            r = total - tau
            s, sd, sdd = d - 0.5 * a * r * r, a * r, -a
        p = as_vec3(s0 + s * u for s0, u in zip(self.start_m, unit, strict=True))
        return (p, as_vec3(sd * u for u in unit), as_vec3(sdd * u for u in unit))

    def done(self, t_s: float) -> bool:
        """True once the reference has arrived (position and yaw)."""
        return t_s - self.t0_s >= self.duration_s
