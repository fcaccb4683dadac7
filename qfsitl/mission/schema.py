"""Mission schema: the validated content of a mission YAML file (pydantic v2 models).

Units are in the field names (``_s`` seconds, ``_hz`` hertz, ``_m`` metres, ``_deg`` degrees,
``_m_s`` m/s, ``_rad`` radians, ``_rad_s`` rad/s, ``_n_s_m`` N·s/m). Positions and yaw are
flat outputs in the paper's E-frame (x, y horizontal, z **up**).

Validation is strict: a string or a bool where a number is expected is an error, an int is
accepted for a float, unknown fields are errors. Validators that find a problem in a specific
field raise :class:`FieldError` so that the loader can point at that field's line.
"""

from __future__ import annotations

import difflib
import math
from pathlib import Path
from typing import Annotated, Literal, TypeGuard

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    field_validator,
    model_validator,
)

from sim_vehicle.params import PARAM_NAMES

Loc = tuple[str | int, ...]

PositiveFloat = Annotated[float, Field(gt=0)]
NonNegativeFloat = Annotated[float, Field(ge=0)]
Vector3 = Annotated[list[float], Field(min_length=3, max_length=3)]
NonNegativeVector3 = Annotated[list[NonNegativeFloat], Field(min_length=3, max_length=3)]
Axis = Literal["x", "y", "z"]


class FieldError(ValueError):
    """A validation failure at ``loc``, relative to the model or field whose validator raised it.

    Pydantic keeps the exception in the error's ``ctx``; the loader appends ``loc`` to the
    error's own location so the message names the offending field and its line.
    """

    def __init__(self, loc: Loc, message: str) -> None:
        super().__init__(message)
        self.loc = loc


def _all_axes() -> list[Axis]:
    """x, y and z: the default of ``Check.axes``."""
    return ["x", "y", "z"]


def _is_number(value: object) -> TypeGuard[int | float]:
    """True for an int or float that is not a bool."""
    return isinstance(value, int | float) and not isinstance(value, bool)


class _Model(BaseModel):
    """Common configuration: unknown fields forbidden, strict types, no inf/nan."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


# --------------------------------------------------------------------------- reference


class Pose(_Model):
    """Flat outputs (or a vehicle pose) in the E-frame, z up: position in m, yaw in deg."""

    x: float = Field(default=0.0, description="x position, m")
    y: float = Field(default=0.0, description="y position, m")
    z: float = Field(default=0.0, description="z position (up), m")
    psi_deg: float = Field(default=0.0, description="yaw, deg")


class Step(_Model):
    """A step of the reference: from ``t_s`` on, the listed outputs take the given values.

    Outputs left out (or null) hold their previous value. Positions in m, yaw in deg.
    """

    t_s: NonNegativeFloat = Field(description="time of the step, s")
    x: float | None = Field(default=None, description="new x, m")
    y: float | None = Field(default=None, description="new y, m")
    z: float | None = Field(default=None, description="new z (up), m")
    psi_deg: float | None = Field(default=None, description="new yaw, deg")

    @model_validator(mode="after")
    def _sets_something(self) -> Step:
        if self.x is None and self.y is None and self.z is None and self.psi_deg is None:
            raise FieldError((), "a step must set at least one of x, y, z, psi_deg")
        return self


class Waypoint(_Model):
    """The full flat output at time ``t_s`` (s): position in m, yaw in deg."""

    t_s: NonNegativeFloat = Field(description="time of the waypoint, s")
    x: float = Field(description="x, m")
    y: float = Field(description="y, m")
    z: float = Field(description="z (up), m")
    psi_deg: float = Field(description="yaw, deg")


def _check_increasing(items: list[Step] | list[Waypoint], field: str) -> None:
    """Raise :class:`FieldError` at the first ``t_s`` (s) not greater than the previous one."""
    for i in range(1, len(items)):
        if items[i].t_s <= items[i - 1].t_s:
            raise FieldError(
                (field, i, "t_s"),
                f"t_s must be strictly increasing: {items[i].t_s:g} s is not after "
                f"{items[i - 1].t_s:g} s of {field}[{i - 1}]",
            )


class Reference(_Model):
    """The reference trajectory of the flat outputs (x, y, z in m, psi in deg).

    ``kind: steps`` holds ``start`` and applies ``steps``; ``spline`` and ``min_jerk``
    interpolate ``waypoints`` (at least two, ``t_s`` strictly increasing).
    """

    kind: Literal["steps", "spline", "min_jerk"] = Field(description="trajectory generator")
    start: Pose = Field(default_factory=Pose, description="flat outputs at t = 0")
    steps: list[Step] | None = Field(default=None, description="only for kind 'steps'")
    waypoints: list[Waypoint] | None = Field(
        default=None, description="only for kinds 'spline' and 'min_jerk'"
    )
    yaw_turn_s: float = Field(
        default=0.0, ge=0.0,
        description="kind 'steps': each yaw step becomes a minimum-jerk turn of this many "
                    "seconds (0: the paper's steps)",
    )

    @model_validator(mode="after")
    def _matches_kind(self) -> Reference:
        if self.kind == "steps":
            if self.waypoints is not None:
                raise FieldError(
                    ("waypoints",),
                    "waypoints are only for kind 'spline' or 'min_jerk'; kind 'steps' takes steps",
                )
            if self.steps is None:
                raise FieldError(("steps",), "Field required for kind 'steps'")
            if not self.steps:
                raise FieldError(("steps",), "kind 'steps' needs at least one step")
            _check_increasing(self.steps, "steps")
        else:
            if self.yaw_turn_s:
                raise FieldError(("yaw_turn_s",), "yaw_turn_s is only for kind 'steps'")
            if self.steps is not None:
                raise FieldError(
                    ("steps",),
                    f"steps are only for kind 'steps'; kind {self.kind!r} takes waypoints",
                )
            if self.waypoints is None:
                raise FieldError(("waypoints",), f"Field required for kind {self.kind!r}")
            if len(self.waypoints) < 2:
                raise FieldError(
                    ("waypoints",),
                    f"kind {self.kind!r} needs at least 2 waypoints, got {len(self.waypoints)}",
                )
            _check_increasing(self.waypoints, "waypoints")
        return self


# --------------------------------------------------------------------------- controller


class _Loop(_Model):
    """Second-order design target of a loop: natural frequency (Hz) and damping ratio."""

    natural_frequency_hz: PositiveFloat
    damping: PositiveFloat

    @property
    def natural_frequency_rad_s(self) -> float:
        """Natural frequency omega_n in rad/s (2 pi times the value in Hz)."""
        return 2.0 * math.pi * self.natural_frequency_hz


class AttitudeLoop(_Loop):
    """Attitude (MRP PD) loop design target, paper §V: 4.24 Hz, damping 1."""

    natural_frequency_hz: PositiveFloat = Field(default=4.24, description="omega_n, Hz")
    damping: PositiveFloat = Field(default=1.0, description="damping ratio zeta")


class PositionLoop(_Loop):
    """Position (feedforward linearization + PID) loop design target, paper §V: 0.27 Hz, 0.86."""

    natural_frequency_hz: PositiveFloat = Field(default=0.27, description="omega_n, Hz")
    damping: PositiveFloat = Field(default=0.86, description="damping ratio zeta")


class IntegralAxes(_Model):
    """Integral action of the position loop, per E-frame axis (false = PD)."""

    x: bool = False
    y: bool = False
    z: bool = False


class Estimates(_Model):
    """The controller's parameter estimates, as factors of the vehicle's true values.

    ``inertia_scale`` is one factor for Ix, Iy, Iz or a list of three (x, y, z).
    """

    mass_scale: PositiveFloat = Field(default=1.0, description="m_hat / m")
    inertia_scale: (
        PositiveFloat | Annotated[list[PositiveFloat], Field(min_length=3, max_length=3)]
    ) = Field(default=1.0, description="I_hat / I: one factor or [x, y, z]")
    thrust_factor_scale: PositiveFloat = Field(default=1.0, description="b_hat / b")
    drag_factor_scale: PositiveFloat = Field(default=1.0, description="d_hat / d")

    @field_validator("inertia_scale", mode="before")
    @classmethod
    def _one_or_three(cls, value: object) -> object:
        """Give one clear message for both accepted shapes (a number or 3 numbers)."""
        if isinstance(value, list):
            if len(value) != 3:
                raise FieldError((), f"a list must have 3 factors (x, y, z), got {len(value)}")
            for i, item in enumerate(value):
                _check_positive_factor(item, (i,))
            return [float(item) for item in value]
        return _check_positive_factor(value, ())

    @property
    def inertia_scale_xyz(self) -> tuple[float, float, float]:
        """The inertia factors for (Ix, Iy, Iz), dimensionless."""
        if isinstance(self.inertia_scale, list):
            sx, sy, sz = self.inertia_scale
            return (sx, sy, sz)
        return (self.inertia_scale,) * 3


def _check_positive_factor(value: object, loc: Loc) -> float:
    """``value`` as a float; :class:`FieldError` unless it is a finite number > 0."""
    if not _is_number(value):
        raise FieldError(loc, f"Input should be a number or a list of 3 numbers, got {value!r}")
    if not math.isfinite(value) or value <= 0:
        raise FieldError(loc, f"Input should be greater than 0, got {value!r}")
    return float(value)


class Controller(_Model):
    """The offboard controller: loop rate (Hz), design targets and parameter estimates."""

    rate_hz: PositiveFloat = Field(default=250.0, description="control rate, Hz")
    attitude: AttitudeLoop = Field(default_factory=AttitudeLoop)
    position: PositionLoop = Field(default_factory=PositionLoop)
    integral: IntegralAxes = Field(default_factory=IntegralAxes)
    integral_pole_ratio: PositiveFloat = Field(
        default=1.0, description="integral pole at -ratio * omega_n (position loop)"
    )
    yaw_compensation: bool = Field(default=True, description="rotation of v, eqs. 12-13")
    attitude_feedforward: bool = Field(
        default=False,
        description="feed the attitude reference's rates and accelerations (eqs. 8-9, 12-13 "
        "differentiated) to the MRP PD (eqs. 14-15)",
    )
    estimates: Estimates = Field(default_factory=Estimates)


# --------------------------------------------------------------------------- vehicle, world


class Vehicle(_Model):
    """The simulated vehicle: parameter file and overrides, physics rate (Hz), start pose.

    ``params_file`` is relative to the mission file; ``overrides`` keys are the names in
    ``sim_vehicle.params.PARAM_NAMES`` (units in the names). ``start`` defaults to
    ``reference.start`` (filled in by :class:`Mission`).
    """

    params_file: str | None = Field(default=None, description="vehicle parameter YAML")
    overrides: dict[str, float] = Field(default_factory=dict)
    physics_rate_hz: PositiveFloat = Field(
        default=1000.0, description="integration rate, Hz: an integer multiple of rate_hz"
    )
    start: Pose | None = Field(default=None, description="initial pose; default reference.start")

    @field_validator("overrides")
    @classmethod
    def _known_names(cls, value: dict[str, float]) -> dict[str, float]:
        for key in value:
            if key not in PARAM_NAMES:
                close = difflib.get_close_matches(key, PARAM_NAMES, n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise FieldError(
                    (key,),
                    f"unknown vehicle parameter{hint}; known: {', '.join(PARAM_NAMES)}",
                )
        return value


class Sensors(_Model):
    """Sensor noise: white Gaussian, standard deviations in the units of the names."""

    noise: bool = True
    position_std_m: NonNegativeFloat = 0.002
    velocity_std_m_s: NonNegativeFloat = 0.005
    attitude_std_rad: NonNegativeFloat = 0.001
    rate_std_rad_s: NonNegativeFloat = 0.002
    accel_std_m_s2: NonNegativeFloat = 0.05
    baro_std_pa: NonNegativeFloat = 1.0
    mag_std_gauss: NonNegativeFloat = 0.002


class Wind(_Model):
    """Wind in the E-frame: mean velocity plus a sinusoidal gust (m/s), linear drag (N·s/m)."""

    velocity_m_s: Vector3 = Field(default_factory=lambda: [0.0, 0.0, 0.0])
    gust_amplitude_m_s: NonNegativeVector3 = Field(default_factory=lambda: [0.0, 0.0, 0.0])
    gust_period_s: PositiveFloat = 5.0
    drag_coefficient_n_s_m: NonNegativeFloat = 0.1


class Check(_Model):
    """Tolerances of ``--check`` on the listed axes, as fractions of the largest step amplitude.

    An empty ``axes`` list checks nothing.
    """

    axes: list[Axis] = Field(default_factory=_all_axes)
    rms_fraction: PositiveFloat = 0.02
    max_fraction: PositiveFloat = 0.08

    @field_validator("axes")
    @classmethod
    def _unique(cls, value: list[str]) -> list[str]:
        for i, axis in enumerate(value):
            if axis in value[:i]:
                raise FieldError((i,), f"axis {axis!r} is listed twice")
        return value


class Campaign(_Model):
    """A campaign over this mission (``qfsitl campaign``): ``runs`` flights, deterministic by
    (``seed``, run index), each with the fields of ``vary`` drawn from their distributions.

    ``vary`` maps a dotted field path of this schema (``controller.estimates.mass_scale``,
    ``wind.velocity_m_s[0]``) to a distribution such as ``uniform(0.8, 1.2)``; the forms are
    those of ``qfsitl.campaign.distributions``. With grid axes (``linspace``, ``grid``),
    ``runs`` is the number of runs per grid point.
    """

    runs: int = Field(default=100, ge=1, description="runs (per grid point with grid axes)")
    seed: int = Field(default=0, ge=0, description="campaign seed")
    vary: dict[str, str] = Field(default_factory=dict, description="field path -> distribution")


# --------------------------------------------------------------------------- mission


class Mission(_Model):
    """A complete mission: reference, controller, vehicle, sensors, wind and check tolerances.

    ``duration_s`` is the simulated time in s; ``seed`` makes noisy runs repeatable.
    ``source_path`` (not part of the schema) is the file the mission was loaded from.
    """

    name: str = Field(min_length=1)
    description: str = ""
    duration_s: PositiveFloat = Field(description="simulated time, s")
    seed: int = Field(default=0, ge=0)
    reference: Reference
    controller: Controller = Field(default_factory=Controller)
    vehicle: Vehicle = Field(default_factory=Vehicle)
    sensors: Sensors = Field(default_factory=Sensors)
    wind: Wind | None = None
    check: Check = Field(default_factory=Check)
    campaign: Campaign | None = Field(default=None, description="for qfsitl campaign only")

    _source_path: Path | None = PrivateAttr(default=None)

    @model_validator(mode="after")
    def _consistent(self) -> Mission:
        ratio = self.vehicle.physics_rate_hz / self.controller.rate_hz
        if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-9 * ratio:
            raise FieldError(
                ("vehicle", "physics_rate_hz"),
                f"must be an integer multiple of controller.rate_hz "
                f"({self.controller.rate_hz:g} Hz), got {self.vehicle.physics_rate_hz:g} Hz "
                f"(ratio {ratio:.4g})",
            )
        ref = self.reference
        for field in ("steps", "waypoints"):
            for i, item in enumerate(getattr(ref, field) or ()):
                if item.t_s > self.duration_s:
                    raise FieldError(
                        ("reference", field, i, "t_s"),
                        f"{item.t_s:g} s is after the end of the mission (duration_s "
                        f"{self.duration_s:g} s): it would never be flown",
                    )
        if self.vehicle.start is None:
            self.vehicle.start = self.reference.start.model_copy()
        return self

    @property
    def source_path(self) -> Path | None:
        """The mission file this mission was loaded from (None when parsed from a string)."""
        return self._source_path

    @source_path.setter
    def source_path(self, value: str | Path | None) -> None:
        self._source_path = None if value is None else Path(value)

    @property
    def physics_steps_per_control(self) -> int:
        """Physics steps per control period: physics_rate_hz / controller.rate_hz."""
        return round(self.vehicle.physics_rate_hz / self.controller.rate_hz)

    def resolved_params_file(self) -> Path | None:
        """``vehicle.params_file`` resolved against the mission file's directory.

        Absolute paths are returned unchanged; without a ``source_path`` a relative path is
        relative to the working directory. None when the mission names no parameter file.
        """
        if self.vehicle.params_file is None:
            return None
        path = Path(self.vehicle.params_file).expanduser()
        if path.is_absolute() or self._source_path is None:
            return path
        return self._source_path.parent / path
