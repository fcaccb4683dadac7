"""Identify a closed loop as a second-order system from its step response.

Fits y(t) = y0 + A·s(t; ωn, ζ), with s the unit step response of ωn²/(s² + 2ζωn s + ωn²),
by least squares over ωn and ζ (the amplitude A is the step size, given).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares


def unit_step_response(t_s: np.ndarray, omega_n_rad_s: float, zeta: float) -> np.ndarray:
    """Step response of the standard second-order system (any ζ > 0)."""
    t = np.asarray(t_s, dtype=float)
    wn, z = omega_n_rad_s, zeta
    if abs(z - 1.0) < 1e-6:
        return 1.0 - np.exp(-wn * t) * (1.0 + wn * t)
    if z < 1.0:
        wd = wn * np.sqrt(1.0 - z * z)
        return 1.0 - np.exp(-z * wn * t) * (np.cos(wd * t) + z * wn / wd * np.sin(wd * t))
    r = wn * np.sqrt(z * z - 1.0)
    p1, p2 = -z * wn + r, -z * wn - r
    return 1.0 + (p2 * np.exp(p1 * t) - p1 * np.exp(p2 * t)) / (p1 - p2)


def fit_second_order(t_s: np.ndarray, y: np.ndarray, y0: float, amplitude: float,
                     guess: tuple[float, float] = (1.0, 0.8)) -> tuple[float, float]:
    """(ωn in Hz, ζ) of the best-fitting second-order step response; t = 0 at the step."""
    t = np.asarray(t_s, dtype=float)
    target = (np.asarray(y, dtype=float) - y0) / amplitude

    def residual(x: np.ndarray) -> np.ndarray:
        return unit_step_response(t, 2.0 * np.pi * x[0], x[1]) - target

    sol = least_squares(residual, x0=np.array(guess), bounds=([1e-3, 0.05], [1e3, 5.0]))
    return float(sol.x[0]), float(sol.x[1])
