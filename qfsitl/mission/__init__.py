"""Mission files: YAML validated against a schema, with errors that name file, line and field.

>>> from qfsitl.mission import load_mission
>>> mission = load_mission("missions/steps.yaml")  # doctest: +SKIP
>>> mission.controller.position.natural_frequency_hz  # doctest: +SKIP
0.27
"""

from qfsitl.mission.loader import MissionError, format_loc, load_mission, parse_mission
from qfsitl.mission.paths import FieldPathError, parse_path, with_fields
from qfsitl.mission.schema import (
    AttitudeLoop,
    Campaign,
    Check,
    Controller,
    Estimates,
    FieldError,
    IntegralAxes,
    Mission,
    Pose,
    PositionLoop,
    Reference,
    Sensors,
    Step,
    Vehicle,
    Waypoint,
    Wind,
)

__all__ = [
    "AttitudeLoop",
    "Campaign",
    "Check",
    "Controller",
    "Estimates",
    "FieldError",
    "FieldPathError",
    "IntegralAxes",
    "Mission",
    "MissionError",
    "Pose",
    "PositionLoop",
    "Reference",
    "Sensors",
    "Step",
    "Vehicle",
    "Waypoint",
    "Wind",
    "format_loc",
    "load_mission",
    "parse_mission",
    "parse_path",
    "with_fields",
]
