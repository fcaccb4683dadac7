"""Parameter microservice (mavlink.io/en/services/parameter.html), pure: messages in, out.

``ParameterServer`` holds a table of named parameters (names <= 16 chars, PX4 style) of type
REAL32 or INT32 and answers PARAM_REQUEST_LIST (every PARAM_VALUE with param_count and
param_index), PARAM_REQUEST_READ (by id, or by index when param_index >= 0) and PARAM_SET
(type and range checked; the PARAM_VALUE echo always carries the value now held, accepted or
not, as the protocol requires; a rejection also yields a STATUSTEXT).

Encoding of the 4-byte ``param_value`` float field: PX4 (and QGroundControl talking to it,
and pymavlink's ``mavparm``) use the **bytewise** encoding (MAV_PROTOCOL_CAPABILITY_
PARAM_ENCODE_BYTEWISE): an INT32 parameter's bytes are copied into the float field, so the
int 5 travels as the float with bit pattern 0x00000005 (7.0e-45), not as 5.0. ArduPilot
instead C-casts. ``encode_param_value``/``decode_param_value`` implement both.

Limit: Python's float conversion quiets signalling NaNs, so an INT32 whose bit pattern is a
signalling-NaN float (-8388607..-4194305 and 2139095041..2143289343) cannot cross pymavlink's
float field intact; ``int32_wire_safe`` tells, and the server refuses to hold such values.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink import DEFAULT_COMPID, DEFAULT_SYSID
from qfsitl.mavlink.gcs_messages import statustext
from qfsitl.mavlink.routing import addressed_to

MAVLinkMessage = mavlink.MAVLink_message

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32

ParamValue = float | int
OnChange = Callable[[str, ParamValue], None]

_I32 = struct.Struct("<i")
_F32 = struct.Struct("<f")


def _to_f32(x: float) -> float:
    return float(_F32.unpack(_F32.pack(x))[0])


def int32_wire_safe(value: int) -> bool:
    """True if this INT32 survives the bytewise float field through pymavlink unchanged."""
    if not -(2**31) <= value < 2**31:
        return False
    f = _F32.unpack(_I32.pack(value))[0]
    return _I32.unpack(_F32.pack(f))[0] == value


def encode_param_value(value: ParamValue, param_type: int, bytewise: bool = True) -> float:
    """Value -> the float to put in PARAM_VALUE/PARAM_SET.param_value.

    REAL32: the value itself. INT32 bytewise (PX4): the int's bytes reinterpreted as float;
    ``bytewise=False``: C cast (ArduPilot).
    """
    if param_type == REAL32:
        return float(value)
    if param_type != INT32:
        raise ValueError(f"unsupported param type {param_type}")
    iv = int(value)
    if not bytewise:
        return float(iv)
    return float(_F32.unpack(_I32.pack(iv))[0])


def decode_param_value(wire: float, param_type: int, bytewise: bool = True) -> ParamValue:
    """Inverse of ``encode_param_value``: the float field -> the parameter's value."""
    if param_type == REAL32:
        return float(wire)
    if param_type != INT32:
        raise ValueError(f"unsupported param type {param_type}")
    if not bytewise:
        if not math.isfinite(wire):
            raise ValueError("non-finite C-cast int value")
        return round(wire)
    return int(_I32.unpack(_F32.pack(wire))[0])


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


def default_param_specs() -> list[ParamSpec]:
    """The vehicle's table: SIM_* physics (paper Table I), commander COM_*, identity.

    SIM_* are the simulated vehicle's true values (``SIM_PARAM_FIELDS`` maps them to
    ``sim_vehicle.params.VehicleParams`` fields); QFS_* are qfsitl's own settings.
    """
    f, i = REAL32, INT32
    return [
        ParamSpec("COM_DISARM_LAND", 2.0, f, -1.0, 20.0, "s", "Landed time before disarm"),
        ParamSpec("COM_DISARM_PRFLT", 10.0, f, -1.0, 60.0, "s", "Disarm if no takeoff"),
        ParamSpec("COM_OF_LOSS_T", 0.5, f, 0.0, 60.0, "s", "Offboard loss timeout"),
        ParamSpec("MAV_SYS_ID", 1, i, 1, 250, "", "MAVLink system id"),
        ParamSpec("MAV_TYPE", mavlink.MAV_TYPE_QUADROTOR, i, 0, 50, "", "MAV_TYPE"),
        ParamSpec("QFS_FS_LEVEL_T", 0.5, f, 0.0, 10.0, "s", "Failsafe level phase"),
        ParamSpec("QFS_OF_STREAM_T", 1.0, f, 0.0, 10.0, "s", "Offboard stream age to enter"),
        ParamSpec("SIM_ARM_L", 0.25, f, 0.01, 5.0, "m", "Centre-propeller distance l"),
        ParamSpec("SIM_DRAG_D", 1.1e-5, f, 0.0, 1.0, "N m s^2", "Rotor drag factor d"),
        ParamSpec("SIM_IXX", 5e-3, f, 1e-6, 10.0, "kg m^2", "Inertia x"),
        ParamSpec("SIM_IYY", 5e-3, f, 1e-6, 10.0, "kg m^2", "Inertia y"),
        ParamSpec("SIM_IZZ", 9e-3, f, 1e-6, 10.0, "kg m^2", "Inertia z"),
        ParamSpec("SIM_JM", 3.4e-5, f, 0.0, 1.0, "kg m^2", "Motor inertia Jm"),
        ParamSpec("SIM_MASS", 0.5, f, 0.01, 100.0, "kg", "Vehicle mass m"),
        ParamSpec("SIM_MOT_TAU", 0.01, f, 0.0, 1.0, "s", "Motor time constant"),
        ParamSpec("SIM_OMEGA_MAX", 300.0, f, 1.0, 10000.0, "rad/s", "Rotor speed limit"),
        ParamSpec("SIM_THRUST_B", 7.2e-5, f, 0.0, 1.0, "N s^2", "Rotor thrust factor b"),
        ParamSpec("SYS_AUTOSTART", 4001, i, 0, 9_999_999, "", "Airframe (4001 generic quad)"),
    ]


#: SIM_* parameter -> ``sim_vehicle.params.VehicleParams`` field name.
SIM_PARAM_FIELDS: dict[str, str] = {
    "SIM_MASS": "mass_kg",
    "SIM_IXX": "ixx_kg_m2",
    "SIM_IYY": "iyy_kg_m2",
    "SIM_IZZ": "izz_kg_m2",
    "SIM_JM": "jm_kg_m2",
    "SIM_DRAG_D": "drag_factor_n_m_s2",
    "SIM_THRUST_B": "thrust_factor_n_s2",
    "SIM_ARM_L": "arm_length_m",
    "SIM_MOT_TAU": "motor_time_constant_s",
    "SIM_OMEGA_MAX": "omega_max_rad_s",
}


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
        spec_list = list(default_param_specs() if specs is None else specs)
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
        return _to_f32(float(value))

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
