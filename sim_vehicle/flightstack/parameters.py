"""The vehicle's parameter table and the parameter microservice (mavlink.io/en/services/
parameter.html), pure: messages in, messages out.

``ParameterServer`` holds named parameters (names <= 16 chars, PX4 style) of type REAL32 or
INT32 and answers PARAM_REQUEST_LIST (every PARAM_VALUE with param_count and param_index),
PARAM_REQUEST_READ (by id, or by index when param_index >= 0) and PARAM_SET (type and range
checked; the PARAM_VALUE echo always carries the value now held, accepted or not, as the
protocol requires; a rejection also yields a STATUSTEXT). Values travel in PX4's bytewise
encoding (``qfsitl.mavlink.param_codec``).

The table itself (``vehicle_param_specs``) is derived, not typed: the ``SIM_*`` physical
parameters from ``sim_vehicle/data/quadrotor.yaml`` (through ``sim_vehicle.params``), the
commander's ``COM_*``/``QFS_*`` settings from ``CommanderConfig``'s fields, the navigator's
``MIS_*``/``RTL_*``/``MPC_*`` from ``NavigatorConfig``'s, the geofence's ``GF_*`` from
``FenceConfig``'s.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.gcs_messages import statustext
from qfsitl.mavlink.ids import DEFAULT_COMPID, DEFAULT_SYSID, SYSID_RANGE
from qfsitl.mavlink.message import MAVLinkMessage
from qfsitl.mavlink.param_codec import (
    INT32,
    REAL32,
    ParamValue,
    decode_param_value,
    encode_param_value,
    int32_wire_safe,
    to_f32,
)
from qfsitl.mavlink.routing import addressed_to
from sim_vehicle.flightstack.commander import PARAM_FIELDS, CommanderConfig
from sim_vehicle.flightstack.geofence import FENCE_PARAMS, FenceConfig
from sim_vehicle.flightstack.navigator import NAV_PARAMS, NavigatorConfig
from sim_vehicle.params import VehicleParams, param_table

OnChange = Callable[[str, ParamValue], None]

@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name (<= 16 chars), MAV_PARAM_TYPE (REAL32/INT32), default and range."""

    name: str
    default: ParamValue
    param_type: int = REAL32
    min_value: float = -math.inf
    max_value: float = math.inf
    unit: str = ""
    description: str = ""

    def __post_init__(self) -> None:
        if not 0 < len(self.name) <= 16 or not self.name.isascii():
            raise ValueError(f"parameter name {self.name!r}: 1..16 ASCII characters")
        if self.param_type not in (REAL32, INT32):
            raise ValueError(f"{self.name}: type must be REAL32 or INT32")
        if not self.min_value <= self.default <= self.max_value:
            raise ValueError(f"{self.name}: default {self.default} outside range")


#: The commander's settings on the parameter table: name -> (unit, range, description).
#: Their defaults are ``CommanderConfig``'s (``PARAM_FIELDS`` names the field).
_COMMANDER_PARAMS: dict[str, tuple[str, float, float, str]] = {
    "COM_DISARM_LAND": ("s", -1.0, 20.0, "Landed time before disarm"),
    "COM_DISARM_PRFLT": ("s", -1.0, 60.0, "Disarm if no takeoff"),
    "COM_OF_LOSS_T": ("s", 0.0, 60.0, "Offboard loss timeout"),
    "QFS_FS_LEVEL_T": ("s", 0.0, 10.0, "Failsafe level phase"),
    "QFS_OF_STREAM_T": ("s", 0.0, 10.0, "Offboard stream age to enter"),
}

#: SIM_* parameter -> ``VehicleParams`` field name (from the data file).
SIM_PARAM_FIELDS: dict[str, str] = {p.param: p.name for p in param_table()}


def vehicle_param_specs(params: VehicleParams | None = None,
                        config: CommanderConfig | None = None,
                        navigator: NavigatorConfig | None = None,
                        fence: FenceConfig | None = None) -> list[ParamSpec]:
    """The vehicle's table, sorted by name: SIM_* physics with the values of ``params``
    (default: the data file's), the commander's COM_*/QFS_* with ``config``'s, the
    navigator's with ``navigator``'s, and identity.
    """
    p = params if params is not None else VehicleParams.default()
    cfg = config if config is not None else CommanderConfig()
    nav = navigator if navigator is not None else NavigatorConfig()
    gf = fence if fence is not None else FenceConfig()
    specs = [ParamSpec(i.param, float(getattr(p, i.name)), REAL32, i.min_value, i.max_value,
                       i.unit, i.description) for i in param_table()]
    for name, (unit, lo, hi, text) in _COMMANDER_PARAMS.items():
        specs.append(ParamSpec(name, float(getattr(cfg, PARAM_FIELDS[name])), REAL32, lo, hi,
                               unit, text))
    for name, (fld, unit, lo, hi, text) in NAV_PARAMS.items():
        specs.append(ParamSpec(name, float(getattr(nav, fld)), REAL32, lo, hi, unit, text))
    for name, (fld, unit, lo, hi, text) in FENCE_PARAMS.items():
        kind = INT32 if name == "GF_ACTION" else REAL32
        value = round(getattr(gf, fld)) if kind == INT32 else float(getattr(gf, fld))
        specs.append(ParamSpec(name, value, kind, lo, hi, unit, text))
    i = INT32
    specs += [
        ParamSpec("MAV_SYS_ID", cfg.sysid, i, *SYSID_RANGE, "", "MAVLink system id"),
        ParamSpec("MAV_TYPE", mavlink.MAV_TYPE_QUADROTOR, i, 0, 50, "", "MAV_TYPE"),
        ParamSpec("SYS_AUTOSTART", 4001, i, 0, 9_999_999, "", "Airframe (4001 generic quad)"),
    ]
    return sorted(specs, key=lambda s: s.name)


class ParameterServer:
    """Parameter table + protocol handler; returns outgoing messages, does no I/O."""

    def __init__(
        self,
        specs: Iterable[ParamSpec] | None = None,
        on_change: OnChange | None = None,
        sysid: int = DEFAULT_SYSID,
        compid: int = DEFAULT_COMPID,
        bytewise: bool = True,
    ) -> None:
        spec_list = list(vehicle_param_specs() if specs is None else specs)
        self._specs: dict[str, ParamSpec] = {}
        for s in spec_list:
            if s.name in self._specs:
                raise ValueError(f"duplicate parameter {s.name}")
            if s.param_type == INT32 and not int32_wire_safe(int(s.default)):
                raise ValueError(f"{s.name}: default not representable on the wire")
            self._specs[s.name] = s
        self._names: list[str] = list(self._specs)  # index order = table order
        self._values: dict[str, ParamValue] = {
            n: self._coerce(s, s.default) for n, s in self._specs.items()
        }
        self.on_change = on_change
        self.sysid = sysid
        self.compid = compid
        self.bytewise = bytewise

    # --- local access ------------------------------------------------------------------

    @property
    def names(self) -> list[str]:
        """Parameter names in index order."""
        return list(self._names)

    def __len__(self) -> int:
        return len(self._names)

    def __contains__(self, name: object) -> bool:
        return name in self._specs

    def spec(self, name: str) -> ParamSpec:
        """The spec of ``name`` (KeyError if unknown)."""
        return self._specs[name]

    def get(self, name: str) -> ParamValue:
        """Current value of ``name`` (KeyError if unknown)."""
        return self._values[name]

    def values(self) -> dict[str, ParamValue]:
        """All current values by name."""
        return dict(self._values)

    @staticmethod
    def _coerce(spec: ParamSpec, value: ParamValue) -> ParamValue:
        if spec.param_type == INT32:
            return int(value)
        return to_f32(float(value))

    def check(self, name: str, value: ParamValue) -> str | None:
        """Why ``value`` cannot be set (None if it can)."""
        spec = self._specs.get(name)
        if spec is None:
            return f"unknown parameter {name}"
        if spec.param_type == INT32:
            if isinstance(value, float) and (not math.isfinite(value) or value != int(value)):
                return f"{name}: {value} is not an integer"
            if not int32_wire_safe(int(value)):
                return f"{name}: {int(value)} not representable"
        elif not math.isfinite(float(value)):
            return f"{name}: {value} is not finite"
        if not spec.min_value <= value <= spec.max_value:
            return f"{name}: {value} outside [{spec.min_value:g}, {spec.max_value:g}]"
        return None

    def set(self, name: str, value: ParamValue) -> bool:
        """Set locally (same checks as PARAM_SET); calls ``on_change`` if the value changed."""
        if self.check(name, value) is not None:
            return False
        new = self._coerce(self._specs[name], value)
        old = self._values[name]
        self._values[name] = new
        if new != old and self.on_change is not None:
            self.on_change(name, new)
        return True

    # --- protocol ------------------------------------------------------------------------

    def param_value(self, name_or_index: str | int) -> MAVLinkMessage:
        """PARAM_VALUE for a parameter (by name or index)."""
        if isinstance(name_or_index, int):
            index, name = name_or_index, self._names[name_or_index]
        else:
            name, index = name_or_index, self._names.index(name_or_index)
        spec = self._specs[name]
        wire = encode_param_value(self._values[name], spec.param_type, self.bytewise)
        return mavlink.MAVLink_param_value_message(
            name.encode("ascii"), wire, spec.param_type, len(self._names), index
        )

    def handle(self, msg: MAVLinkMessage) -> list[MAVLinkMessage] | None:
        """Dispatch PARAM_REQUEST_LIST/READ and PARAM_SET; None for other message types."""
        mtype = msg.get_type()
        if mtype == "PARAM_REQUEST_LIST":
            return self.handle_request_list(msg)
        if mtype == "PARAM_REQUEST_READ":
            return self.handle_request_read(msg)
        if mtype == "PARAM_SET":
            return self.handle_set(msg)
        return None

    def handle_request_list(self, msg: MAVLinkMessage) -> list[MAVLinkMessage]:
        """PARAM_REQUEST_LIST -> every PARAM_VALUE in index order (the app may pace them)."""
        if not addressed_to(msg, self.sysid, self.compid):
            return []
        return [self.param_value(i) for i in range(len(self._names))]

    def handle_request_read(self, msg: MAVLinkMessage) -> list[MAVLinkMessage]:
        """PARAM_REQUEST_READ -> the PARAM_VALUE (by index if >= 0, else by id); [] if none."""
        if not addressed_to(msg, self.sysid, self.compid):
            return []
        index = int(msg.param_index)
        if index >= 0:
            return [self.param_value(index)] if index < len(self._names) else []
        name = str(msg.param_id)
        return [self.param_value(name)] if name in self._specs else []

    def handle_set(self, msg: MAVLinkMessage) -> list[MAVLinkMessage]:
        """PARAM_SET -> PARAM_VALUE echo of the value now held (+ STATUSTEXT if refused)."""
        if not addressed_to(msg, self.sysid, self.compid):
            return []
        name = str(msg.param_id)
        spec = self._specs.get(name)
        if spec is None:
            return [statustext(f"Param {name} unknown", mavlink.MAV_SEVERITY_WARNING)]
        warn = mavlink.MAV_SEVERITY_WARNING
        if int(msg.param_type) != spec.param_type:
            return [
                self.param_value(name),
                statustext(f"Param {name}: wrong type {int(msg.param_type)}", warn),
            ]
        try:
            value = decode_param_value(float(msg.param_value), spec.param_type, self.bytewise)
        except (ValueError, OverflowError):
            return [self.param_value(name), statustext(f"Param {name}: bad value", warn)]
        reason = self.check(name, value)
        if reason is not None:
            return [self.param_value(name), statustext(f"Param {reason}", warn)]
        self.set(name, value)
        return [self.param_value(name)]
