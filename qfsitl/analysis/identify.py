"""Identify a closed loop as a second-order system from its step response.

Fits y(t) = y0 + A·s(t; ωn, ζ), with s the unit step response of ωn²/(s² + 2ζωn s + ωn²),
by least squares over ωn and ζ (the amplitude A is the step size, given), started from
several points around the guess.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

# SciPy's signal is imported where a response to an input is computed (below), not here: its
# import is about a second, which a step fit (``fit_second_order``: the attitude step
# experiment of ``qfsitl offboard --stack``) never needs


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

    # an overdamped response is nearly that of its slow pole alone, which a whole curve of
    # (ωn, ζ) shares: started from several points, the fit keeps the least residual
    best = None
    for f_scale in (0.5, 1.0, 2.0):
        for zeta0 in (0.5 * guess[1], guess[1], 2.0 * guess[1]):
            x0 = np.clip([guess[0] * f_scale, zeta0], [1e-3, 0.05], [1e3, 5.0])
            sol = least_squares(residual, x0=x0, bounds=([1e-3, 0.05], [1e3, 5.0]))
            if best is None or sol.cost < best.cost:
                best = sol
    assert best is not None
    return float(best.x[0]), float(best.x[1])



def _loop(omega_n_rad_s: float, zeta: float) -> tuple[list[float], list[float]]:
    """ωn²/(s² + 2ζωn s + ωn²): (numerator, denominator)."""
    wn = omega_n_rad_s
    return [wn * wn], [1.0, 2.0 * zeta * wn, wn * wn]


def second_order_response_lsim(t_s: np.ndarray, u: np.ndarray, omega_n_rad_s: float,
                               zeta: float) -> np.ndarray:
    """``second_order_response`` by its definition: SciPy's ``lsim`` of the loop, ``u``
    held between the samples (``interp=False``); uniform ``t_s`` (``lsim`` refuses others).
    Its recursion is a Python loop over the samples (docs/benchmarks.md, "Eighth pass")."""
    from scipy import signal

    t = np.asarray(t_s, dtype=float)
    x = np.asarray(u, dtype=float) - float(u[0])
    _, y, _ = signal.lsim(signal.lti(*_loop(omega_n_rad_s, zeta)), x, t - t[0], interp=False)
    return np.asarray(y) + float(u[0])


def second_order_response(t_s: np.ndarray, u: np.ndarray, omega_n_rad_s: float,
                          zeta: float) -> np.ndarray:
    """Output of ωn²/(s² + 2ζωn s + ωn²) driven by ``u`` (held between samples), at rest
    at t[0] on u[0]; uniform ``t_s``. The same recursion as ``second_order_response_lsim``
    (the loop discretised with the input held, ``cont2discrete`` ``zoh``), run as a digital
    filter (``lfilter``, compiled). Its polynomial form rounds its coefficients near z = 1:
    relative to the output's range it differs from ``lsim`` by about eps / (ωn·dt)², 1e-7
    for the fit's slowest loop (1e-3 Hz) at the logs' 250 Hz, far less for the loops flown
    (tests/test_identification.py)."""
    t = np.asarray(t_s, dtype=float)
    if t.size < 2:
        return np.asarray(u, dtype=float)[:t.size].copy()
    x = np.asarray(u, dtype=float) - float(u[0])
    dt = np.diff(t)
    if not np.allclose(dt, dt[0]):
        raise ValueError("second_order_response needs equally spaced samples")
    from scipy import signal

    b, a, _ = signal.cont2discrete(_loop(omega_n_rad_s, zeta), float(dt[0]), method="zoh")
    return np.asarray(signal.lfilter(np.ravel(b), a, x)) + float(u[0])


def fit_second_order_to_input(t_s: np.ndarray, u: np.ndarray, y: np.ndarray,
                              guess: tuple[float, float] = (1.0, 0.8)) -> tuple[float, float]:
    """(ωn in Hz, ζ) of the second-order loop that best maps the logged reference ``u`` to
    the logged output ``y`` (any excitation, e.g. a whole flight's steps)."""
    t = np.asarray(t_s, dtype=float)
    target = np.asarray(y, dtype=float) - float(u[0])

    def residual(p: np.ndarray) -> np.ndarray:
        return second_order_response(t, u, 2.0 * np.pi * p[0], p[1]) - float(u[0]) - target

    sol = least_squares(residual, x0=np.array(guess), bounds=([1e-3, 0.05], [1e3, 5.0]))
    return float(sol.x[0]), float(sol.x[1])
