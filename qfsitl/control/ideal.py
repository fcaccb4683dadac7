"""The ideal response: the designed linear closed loop driven by the reference.

Per axis (eq. 11 with the feedback of §IV-A): ẍ = r̈ + kd(ṙ - ẋ) + kp(r - x) + ki η, η̇ = r - x.
Discretized exactly (zero-order hold on r, ṙ, r̈ over one control period, matrix exponential)
so it advances in lockstep with the sampled controller. It depends on the reference only, so
a run computes it ahead, a window of periods at a time (``IdealResponse.trajectory``, compiled).
"""

from __future__ import annotations

import functools

import numpy as np

from qfsitl.control.gains import AxisGains
from qfsitl.math.expm_cache import expm
from qfsitl.math.jit import kernel

Vec3 = tuple[float, float, float]


@functools.lru_cache(maxsize=64)  # a campaign's runs share their gains: one expm each
def _discretize(g: AxisGains, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the loop held over ``dt_s``; callers copy them (``IdealResponse``)."""
    # state s = [x, ẋ, η], input u = [r, ṙ, r̈]
    a = np.array([[0.0, 1.0, 0.0], [-g.kp, -g.kd, g.ki], [-1.0, 0.0, 0.0]])
    b = np.array([[0.0, 0.0, 0.0], [g.kp, g.kd, 1.0], [1.0, 0.0, 0.0]])
    m = np.zeros((6, 6))
    m[:3, :3], m[:3, 3:] = a * dt_s, b * dt_s
    e = expm(m)  # scipy's, read back from disk after the first run (no scipy import)
    return e[:3, :3], e[:3, 3:]


@kernel
def ideal_step(a, b, s, pos_ref_m, vel_ref_m_s, acc_ref_m_s2):  # noqa: ANN001, ANN201
    """Advance the states ``s`` (3 axes × [x, ẋ, η]) one period in place, reference held;
    ``a``, ``b``: the discretized loops (3 × 3 × 3 each)."""
    for i in range(3):
        u0, u1, u2 = pos_ref_m[i], vel_ref_m_s[i], acc_ref_m_s2[i]
        s0, s1, s2 = s[i, 0], s[i, 1], s[i, 2]
        for r in range(3):
            s[i, r] = (a[i, r, 0] * s0 + a[i, r, 1] * s1 + a[i, r, 2] * s2
                       + b[i, r, 0] * u0 + b[i, r, 1] * u1 + b[i, r, 2] * u2)


@kernel
def ideal_trajectory(a, b, s, pos_ref_m, vel_ref_m_s, acc_ref_m_s2):  # noqa: ANN001, ANN201
    """Ideal positions (N × 3) before each of N periods of the reference rows (N × 3 each),
    from the states ``s`` (stepped in place)."""
    n = pos_ref_m.shape[0]
    out = np.empty((n, 3))
    for k in range(n):
        for i in range(3):
            out[k, i] = s[i, 0]
        ideal_step(a, b, s, pos_ref_m[k], vel_ref_m_s[k], acc_ref_m_s2[k])
    return out


class IdealResponse:
    """Three decoupled designed loops (x, y, z), stepped once per control period."""

    def __init__(self, gains: tuple[AxisGains, AxisGains, AxisGains], dt_s: float,
                 pos0_m: Vec3) -> None:
        ab = [_discretize(g, dt_s) for g in gains]
        self._a = np.array([m[0] for m in ab])
        self._b = np.array([m[1] for m in ab])
        self._s = np.zeros((3, 3))
        self._s[:, 0] = pos0_m

    @property
    def pos_m(self) -> Vec3:
        """Ideal position now."""
        s = self._s
        return (float(s[0, 0]), float(s[1, 0]), float(s[2, 0]))

    def step(self, pos_ref_m: Vec3, vel_ref_m_s: Vec3, acc_ref_m_s2: Vec3) -> Vec3:
        """Advance one period with the reference held; returns the new ideal position."""
        ideal_step(self._a, self._b, self._s, np.asarray(pos_ref_m, dtype=float),
                   np.asarray(vel_ref_m_s, dtype=float), np.asarray(acc_ref_m_s2, dtype=float))
        return self.pos_m

    def state(self) -> np.ndarray:
        """A copy of the loops' states now (3 axes × [x, ẋ, η]), for ``trajectory``."""
        return self._s.copy()

    def trajectory(self, pos_ref_m: np.ndarray, vel_ref_m_s: np.ndarray,
                   acc_ref_m_s2: np.ndarray, state: np.ndarray | None = None) -> np.ndarray:
        """Ideal positions (N × 3) before each of the N reference rows (N × 3 arrays), as
        ``pos_m`` then ``step`` N times would give them, in one compiled call; the response
        itself does not advance. From ``state`` (a ``state()``, stepped in place: a run
        computed window by window continues where the last window ended) when given."""
        s = self._s.copy() if state is None else state
        return ideal_trajectory(self._a, self._b, s, np.ascontiguousarray(pos_ref_m),
                                np.ascontiguousarray(vel_ref_m_s),
                                np.ascontiguousarray(acc_ref_m_s2))
