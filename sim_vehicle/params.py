"""Physical parameters of the simulated quadrotor (the vehicle's *true* values).

The one definition is the data file ``sim_vehicle/data/quadrotor.yaml``: each parameter's
default (the paper's Table I; the motor and rotor-limit values are documented choices), the
MAVLink parameter that exposes it, its range, unit and description. Everything reads it from
here: the physics, the vehicle's MAVLink parameter table, the mission schema. The controller
never reads this module: it works from its own estimates (``qfsitl.control.estimates``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from pathlib import Path

import yaml

DEFAULT_PARAMS_FILE = Path(__file__).with_name("data") / "quadrotor.yaml"


@dataclass(frozen=True)
class ParamInfo:
    """What the data file says of one physical parameter."""

    name: str  # field of VehicleParams; the unit is in the name
    value: float  # default
    param: str  # MAVLink parameter name
    min_value: float
    max_value: float
    unit: str
    description: str


@functools.cache
def param_table() -> tuple[ParamInfo, ...]:
    """Every physical parameter, in the data file's order."""
    with open(DEFAULT_PARAMS_FILE, encoding="utf-8") as fh:
        raw = yaml.safe_load(fh)
    return tuple(
        ParamInfo(name, float(e["value"]), str(e["param"]), float(e["min"]), float(e["max"]),
                  str(e["unit"]), str(e["description"]))
        for name, e in raw.items()
    )


@dataclass(frozen=True)
class VehicleParams:
    """Rigid body, rotors and motors. Units are in the names; defaults: ``default()``."""

    mass_kg: float  # Table I, m
    ixx_kg_m2: float  # Table I, Ix
    iyy_kg_m2: float  # Table I, Iy
    izz_kg_m2: float  # Table I, Iz
    jm_kg_m2: float  # Table I, Jm (motor + propeller inertia)
    drag_factor_n_m_s2: float  # Table I, d
    thrust_factor_n_s2: float  # Table I, b
    arm_length_m: float  # Table I, l
    gravity_m_s2: float
    motor_time_constant_s: float  # rotor-speed lag
    omega_min_rad_s: float  # rotor speed floor when armed
    omega_max_rad_s: float  # rotor speed ceiling

    @classmethod
    def default(cls) -> VehicleParams:
        """The data file's values (Table I and the motor model)."""
        return cls(**{p.name: p.value for p in param_table()})

    def replace(self, **changes: float) -> VehicleParams:
        """A copy with some fields changed (unknown names raise ``TypeError``)."""
        return dataclasses.replace(self, **changes)

    @property
    def hover_omega_rad_s(self) -> float:
        """Rotor speed at which four rotors carry the weight: U1 = 4 b Ω² = m g."""
        return math.sqrt(self.mass_kg * self.gravity_m_s2 / (4.0 * self.thrust_factor_n_s2))

    @property
    def u1_max_n(self) -> float:
        """Largest total thrust, all rotors at Ω_max: U1 = 4 b Ω_max² (§II)."""
        return 4.0 * self.thrust_factor_n_s2 * self.omega_max_rad_s**2


PARAM_NAMES: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(VehicleParams))


def load_params(path: str | Path | None = None, **overrides: float) -> VehicleParams:
    """The defaults, then a user's parameter YAML (a flat mapping of the names above), then
    overrides."""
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
    return VehicleParams.default().replace(**values)
