"""Gains by pole placement from (ωn, ζ) on the linearized models the paper names (§V).

- position (per axis, after feedforward linearization, eq. 11): ë = v - ξ̇°, a double
  integrator; PD places s² + 2ζωn s + ωn²; with integral action the third pole sits at
  s = -ratio·ωn: (s² + 2ζωn s + ωn²)(s + ratio·ωn) = s³ + kd s² + kp s + ki.
- attitude (§IV-C): σ̇ = ω/4 and J ω̇ = u, with u = -Kp σ - Kd σ̇ per axis:
  σ̈ + Kd/(4J) σ̇ + Kp/(4J) σ = 0, so Kp = 4 J ωn², Kd = 8 J ζ ωn (continuous time).
  At 4.24 Hz a 250 Hz controller is not continuous (ωn T ≈ 0.11): given the control period
  T, the same poles are placed on the sampled model instead (double integrator with zero-order
  hold, poles z = exp(s T)), so the loop the controller realises is the one designed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from qfsitl.math.rotations import as_vec3


@dataclass(frozen=True)
class PoleSpec:
    """A second-order pole pair: natural frequency (Hz) and damping ratio."""

    natural_frequency_hz: float
    damping: float

    @property
    def omega_n_rad_s(self) -> float:
        """ωn in rad/s."""
        return 2.0 * math.pi * self.natural_frequency_hz


@dataclass(frozen=True)
class AxisGains:
    """PID gains of one position axis: v = kp e + kd ė + ki ∫e (m/s² per m, per m/s, per m s)."""

    kp: float
    kd: float
    ki: float


def position_gains(spec: PoleSpec, integral: bool, integral_pole_ratio: float = 1.0) -> AxisGains:
    """Extended-PID gains of one position axis (eqs. 8-9 loop, linearized)."""
    wn, z = spec.omega_n_rad_s, spec.damping
    if not integral:
        return AxisGains(kp=wn * wn, kd=2.0 * z * wn, ki=0.0)
    a = integral_pole_ratio * wn
    return AxisGains(kp=wn * wn + 2.0 * z * wn * a, kd=2.0 * z * wn + a, ki=wn * wn * a)


def _discrete_pole_coefficients(spec: PoleSpec, dt_s: float) -> tuple[float, float]:
    """(sum, product) of the z-plane poles exp(s T) of the pole pair."""
    wn, z = spec.omega_n_rad_s, spec.damping
    decay = math.exp(-z * wn * dt_s)
    if z < 1.0:
        total = 2.0 * decay * math.cos(wn * math.sqrt(1.0 - z * z) * dt_s)
    else:
        total = 2.0 * decay * math.cosh(wn * math.sqrt(z * z - 1.0) * dt_s)
    return total, decay * decay


def attitude_gains(
    spec: PoleSpec, inertia_kg_m2: tuple[float, float, float], dt_s: float | None = None
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """MRP PD gains (Kp, Kd) per body axis for Theorem 1's law, from the inertia estimates.

    With ``dt_s`` the poles are placed on the sampled linearized model: for x = (σ, σ̇),
    x⁺ = Φx + Γu, Φ = [[1, T], [0, 1]], Γ = [T²/2, T]/(4J), the closed-loop polynomial
    z² - (2 - bT²Kp/2 - bTKd) z + (1 - bTKd + bT²Kp/2), b = 1/(4J), is matched to
    z² - a₁z + a₀ of the poles exp(sT): Kp = (1 + a₀ - a₁)/(bT²), Kd = (3 - a₁ - a₀)/(2bT).
    """
    if dt_s is None:
        wn, z = spec.omega_n_rad_s, spec.damping
        kp = as_vec3(4.0 * j * wn * wn for j in inertia_kg_m2)
        kd = as_vec3(8.0 * j * z * wn for j in inertia_kg_m2)
        return kp, kd
    a1, a0 = _discrete_pole_coefficients(spec, dt_s)
    t = dt_s
    kp = as_vec3(4.0 * j * (1.0 + a0 - a1) / (t * t) for j in inertia_kg_m2)
    kd = as_vec3(4.0 * j * (3.0 - a1 - a0) / (2.0 * t) for j in inertia_kg_m2)
    return kp, kd
