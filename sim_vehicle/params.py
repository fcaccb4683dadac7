"""Physical parameters of the simulated quadrotor (the vehicle's *true* values).

Defaults are the paper's Table I; motor, rotor-limit and sensor values are not in the paper
and are documented choices. The controller never reads this module: it works from its own
estimates (``qfsitl.control.estimates``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import yaml

DEFAULT_PARAMS_FILE = Path(__file__).with_name("data") / "quadrotor.yaml"


@dataclass(frozen=True)
class VehicleParams:
    """Rigid body, rotors and motors. Units are in the names."""

    mass_kg: float = 0.5  # Table I, m
    ixx_kg_m2: float = 5e-3  # Table I, Ix
    iyy_kg_m2: float = 5e-3  # Table I, Iy
    izz_kg_m2: float = 9e-3  # Table I, Iz
    jm_kg_m2: float = 3.4e-5  # Table I, Jm (motor + propeller inertia)
    drag_factor_n_m_s2: float = 1.1e-5  # Table I, d
    thrust_factor_n_s2: float = 7.2e-5  # Table I, b
    arm_length_m: float = 0.25  # Table I, l
    gravity_m_s2: float = 9.81
    motor_time_constant_s: float = 0.005  # rotor-speed lag, ≪ loop time constants (§II)
    omega_min_rad_s: float = 0.0  # rotor speed floor when armed
    omega_max_rad_s: float = 300.0  # rotor speed ceiling: ~5.3x hover thrust

    def replace(self, **changes: float) -> VehicleParams:
        """A copy with some fields changed (unknown names raise ``TypeError``)."""
        return dataclasses.replace(self, **changes)

    @property
    def hover_omega_rad_s(self) -> float:
        """Rotor speed at which four rotors carry the weight: U1 = 4 b Ω² = m g."""
        return (self.mass_kg * self.gravity_m_s2 / (4.0 * self.thrust_factor_n_s2)) ** 0.5


PARAM_NAMES: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(VehicleParams))


def load_params(path: str | Path | None = None, **overrides: float) -> VehicleParams:
    """Read a parameter YAML file (a flat mapping of the field names above) plus overrides."""
    values: dict[str, float] = {}
    if path is not None:
        with open(path, encoding="utf-8") as fh:
            raw = yaml.safe_load(fh) or {}
        if not isinstance(raw, dict):
            raise ValueError(f"{path}: expected a mapping of parameter names to numbers")
        for key, value in raw.items():
            if key not in PARAM_NAMES:
                raise ValueError(f"{path}: unknown vehicle parameter {key!r}")
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{path}: parameter {key!r} must be a number, got {value!r}")
            values[key] = float(value)
    for key, value in overrides.items():
        if key not in PARAM_NAMES:
            raise ValueError(f"unknown vehicle parameter {key!r}")
        values[key] = float(value)
    return VehicleParams(**values)
