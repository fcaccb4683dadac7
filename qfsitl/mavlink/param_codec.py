"""MAVLink parameter values on the wire: REAL32/INT32 in the 4-byte float field.

PX4 (and QGroundControl talking to it, and pymavlink's ``mavparm``) use the **bytewise**
encoding (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE): an INT32 parameter's bytes are
copied into the float field, so the int 5 travels as the float with bit pattern 0x00000005
(7.0e-45), not as 5.0. ArduPilot instead C-casts. ``encode_param_value``/``decode_param_value``
implement both.

Limit: Python's float conversion quiets signalling NaNs, so an INT32 whose bit pattern is a
signalling-NaN float (-8388607..-4194305 and 2139095041..2143289343) cannot cross pymavlink's
float field intact; ``int32_wire_safe`` tells.
"""

from __future__ import annotations

import math
import struct

from pymavlink.dialects.v20 import common as mavlink

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32

ParamValue = float | int

_I32 = struct.Struct("<i")
_F32 = struct.Struct("<f")


def to_f32(x: float) -> float:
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


