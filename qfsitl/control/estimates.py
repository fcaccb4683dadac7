"""The controller's parameter estimates, kept apart from the vehicle's true parameters.

The controller knows the vehicle only through these numbers (Figs. 4-5 scale them).
"""

from __future__ import annotations

from dataclasses import dataclass

from qfsitl.math.rotations import as_vec3


@dataclass(frozen=True)
class Estimates:
    """What the controller believes about the vehicle. Units are in the names."""

    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]
    thrust_factor_n_s2: float
    drag_factor_n_m_s2: float
    arm_length_m: float
    gravity_m_s2: float
    omega_min_rad_s: float
    omega_max_rad_s: float

    @property
    def u1_max_n(self) -> float:
        """Largest total thrust the controller believes in: 4 b̂ Ω_max² (§II)."""
        return 4.0 * self.thrust_factor_n_s2 * self.omega_max_rad_s**2

    @classmethod
    def scaled(
        cls,
        nominal: Estimates,
        *,
        mass_scale: float = 1.0,
        inertia_scale: float | tuple[float, float, float] = 1.0,
        thrust_factor_scale: float = 1.0,
        drag_factor_scale: float = 1.0,
    ) -> Estimates:
        """``nominal`` with scale factors applied (e.g. mass ×0.8, inertia ×3)."""
        s = (inertia_scale,) * 3 if isinstance(inertia_scale, (int, float)) else inertia_scale
        return cls(
            mass_kg=nominal.mass_kg * mass_scale,
            inertia_kg_m2=as_vec3(j * k for j, k in zip(nominal.inertia_kg_m2, s, strict=True)),
            thrust_factor_n_s2=nominal.thrust_factor_n_s2 * thrust_factor_scale,
            drag_factor_n_m_s2=nominal.drag_factor_n_m_s2 * drag_factor_scale,
            arm_length_m=nominal.arm_length_m,
            gravity_m_s2=nominal.gravity_m_s2,
            omega_min_rad_s=nominal.omega_min_rad_s,
            omega_max_rad_s=nominal.omega_max_rad_s,
        )
