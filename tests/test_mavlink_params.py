"""Parameter microservice: list/read/set, float and PX4 bytewise int encoding."""

from __future__ import annotations

import math
import struct

import pytest
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.codec import MavCodec
from qfsitl.mavlink.ids import GCS_COMPID, GCS_SYSID
from qfsitl.mavlink.param_codec import (
    INT32,
    REAL32,
    decode_param_value,
    encode_param_value,
    int32_wire_safe,
)
from sim_vehicle.flightstack.commander import PARAM_FIELDS, CommanderConfig
from sim_vehicle.flightstack.parameters import (
    SIM_PARAM_FIELDS,
    ParameterServer,
    ParamSpec,
    vehicle_param_specs,
)
from sim_vehicle.params import PARAM_NAMES, VehicleParams, param_table

GCS = MavCodec(GCS_SYSID, GCS_COMPID)
VEHICLE = MavCodec()


def wire(msg: mavlink.MAVLink_message) -> mavlink.MAVLink_message:
    (out,) = VEHICLE.decode(GCS.pack(msg))
    return out


def back(msg: mavlink.MAVLink_message) -> mavlink.MAVLink_message:
    """Vehicle -> GCS over the wire."""
    (out,) = GCS.decode(VEHICLE.pack(msg))
    return out


def mavparm_int_float(value: int) -> float:
    """How pymavlink's mavparm (and QGC for PX4) encode an INT32 for PARAM_SET."""
    return struct.unpack(">f", struct.pack(">i", value))[0]


def test_bytewise_int_encoding_matches_px4_and_mavparm() -> None:
    for v in (0, 1, 5, 20000, 4001, -1, -(2**31), 2**31 - 1, 123456789):
        f = encode_param_value(v, INT32)
        assert struct.pack("<f", f) == struct.pack("<i", v)
        assert f == mavparm_int_float(v) or (math.isnan(f) and math.isnan(mavparm_int_float(v)))
        assert decode_param_value(f, INT32) == v
    assert encode_param_value(5, INT32) == pytest.approx(7.006e-45, rel=1e-3)
    assert encode_param_value(5, INT32) != 5.0


def test_c_cast_encoding_and_floats() -> None:
    assert encode_param_value(5, INT32, bytewise=False) == 5.0
    assert decode_param_value(5.0, INT32, bytewise=False) == 5
    assert encode_param_value(0.25, REAL32) == 0.25
    assert decode_param_value(0.25, REAL32) == 0.25


def test_signalling_nan_ints_are_flagged() -> None:
    assert int32_wire_safe(-1) and int32_wire_safe(5) and int32_wire_safe(-(2**31))
    assert not int32_wire_safe(-5_000_000) and not int32_wire_safe(2139095041)
    assert not int32_wire_safe(2**31)


def test_default_table() -> None:
    specs = vehicle_param_specs()
    names = [s.name for s in specs]
    assert len(set(names)) == len(names) and all(len(n) <= 16 for n in names)
    for n in ("SIM_MASS", "SIM_IXX", "SIM_IYY", "SIM_IZZ", "COM_OF_LOSS_T", "MAV_SYS_ID"):
        assert n in names
    assert set(SIM_PARAM_FIELDS) <= set(names)
    server = ParameterServer()
    assert server.get("SIM_MASS") == 0.5 and server.get("COM_OF_LOSS_T") == 0.5
    with pytest.raises(ValueError):
        ParamSpec("THIS_NAME_IS_TOO_LONG", 1.0)


def test_table_defaults_come_from_their_one_definition() -> None:
    """SIM_* defaults are the data file's (they once drifted: SIM_MOT_TAU 0.01 vs 0.005),
    COM_*/QFS_* are the commander's; every physical parameter is on the table."""
    by_name = {s.name: s for s in vehicle_param_specs()}
    p = VehicleParams.default()
    assert sorted(SIM_PARAM_FIELDS.values()) == sorted(PARAM_NAMES)
    for info in param_table():
        spec = by_name[info.param]
        assert spec.default == getattr(p, info.name)
        assert (spec.min_value, spec.max_value) == (info.min_value, info.max_value)
    assert by_name["SIM_MOT_TAU"].default == p.motor_time_constant_s
    cfg = CommanderConfig()
    for name, fld in PARAM_FIELDS.items():
        assert by_name[name].default == getattr(cfg, fld)
    changed = vehicle_param_specs(p.replace(mass_kg=0.7), CommanderConfig(setpoint_timeout_s=2.0))
    values = {s.name: s.default for s in changed}
    assert values["SIM_MASS"] == 0.7 and values["COM_OF_LOSS_T"] == 2.0


def test_request_list_streams_everything_with_count_and_index() -> None:
    server = ParameterServer()
    out = server.handle(wire(mavlink.MAVLink_param_request_list_message(1, 1)))
    assert len(out) == len(server) == len(vehicle_param_specs())
    got = [back(m) for m in out]
    assert [m.param_index for m in got] == list(range(len(server)))
    assert all(m.param_count == len(server) for m in got)
    by_name = {m.param_id: m for m in got}
    assert by_name["SIM_MASS"].param_type == REAL32
    assert by_name["SIM_MASS"].param_value == pytest.approx(0.5)
    sys_id = by_name["MAV_SYS_ID"]
    assert sys_id.param_type == INT32
    assert decode_param_value(sys_id.param_value, INT32) == 1
    autostart = by_name["SYS_AUTOSTART"]
    assert decode_param_value(autostart.param_value, INT32) == 4001


def test_request_list_for_another_system_is_ignored() -> None:
    server = ParameterServer()
    assert server.handle(wire(mavlink.MAVLink_param_request_list_message(9, 1))) == []


def test_request_read_by_id_and_index() -> None:
    server = ParameterServer()
    (m,) = server.handle(wire(mavlink.MAVLink_param_request_read_message(1, 1, b"SIM_IZZ", -1)))
    assert m.param_id == "SIM_IZZ" and m.param_value == pytest.approx(9e-3)
    idx = server.names.index("SIM_IZZ")
    (m2,) = server.handle(wire(mavlink.MAVLink_param_request_read_message(1, 1, b"", idx)))
    assert m2.param_id == "SIM_IZZ" and m2.param_index == idx
    assert server.handle(wire(mavlink.MAVLink_param_request_read_message(1, 1, b"NOPE", -1))) == []
    assert server.handle(wire(mavlink.MAVLink_param_request_read_message(1, 1, b"", 999))) == []


def test_set_float_echo_and_callback() -> None:
    changes: list[tuple[str, float | int]] = []
    server = ParameterServer(on_change=lambda n, v: changes.append((n, v)))
    (echo,) = server.handle(wire(mavlink.MAVLink_param_set_message(1, 1, b"SIM_MASS", 0.6, REAL32)))
    echo = back(echo)
    assert echo.param_id == "SIM_MASS" and echo.param_value == pytest.approx(0.6)
    assert server.get("SIM_MASS") == pytest.approx(0.6) and changes[0][0] == "SIM_MASS"
    server.handle(wire(mavlink.MAVLink_param_set_message(1, 1, b"SIM_MASS", 0.6, REAL32)))
    assert len(changes) == 1  # same value: no callback


def test_set_int_bytewise_from_a_px4_style_client() -> None:
    changes: list[tuple[str, float | int]] = []
    server = ParameterServer(on_change=lambda n, v: changes.append((n, v)))
    msg = mavlink.MAVLink_param_set_message(1, 1, b"MAV_SYS_ID", mavparm_int_float(42), INT32)
    (echo,) = server.handle(wire(msg))
    assert decode_param_value(back(echo).param_value, INT32) == 42
    assert server.get("MAV_SYS_ID") == 42 and changes == [("MAV_SYS_ID", 42)]


def test_set_rejections_echo_the_current_value() -> None:
    server = ParameterServer()
    # out of range
    out = server.handle(wire(mavlink.MAVLink_param_set_message(1, 1, b"SIM_MASS", 1e4, REAL32)))
    assert [m.get_type() for m in out] == ["PARAM_VALUE", "STATUSTEXT"]
    assert out[0].param_value == pytest.approx(0.5) and server.get("SIM_MASS") == 0.5
    # wrong type: a C-cast float sent to an INT32 parameter
    out = server.handle(wire(mavlink.MAVLink_param_set_message(1, 1, b"MAV_SYS_ID", 7.0, REAL32)))
    assert [m.get_type() for m in out] == ["PARAM_VALUE", "STATUSTEXT"]
    assert server.get("MAV_SYS_ID") == 1
    # NaN float
    out = server.handle(
        wire(mavlink.MAVLink_param_set_message(1, 1, b"SIM_MASS", math.nan, REAL32))
    )
    assert server.get("SIM_MASS") == 0.5 and out[-1].get_type() == "STATUSTEXT"
    # unknown name: a warning only
    (st,) = server.handle(wire(mavlink.MAVLink_param_set_message(1, 1, b"NOPE", 1.0, REAL32)))
    assert st.get_type() == "STATUSTEXT"


def test_local_set_checks() -> None:
    server = ParameterServer()
    assert server.set("COM_OF_LOSS_T", 1.0) and server.get("COM_OF_LOSS_T") == 1.0
    assert not server.set("COM_OF_LOSS_T", -5.0)
    assert not server.set("MAV_SYS_ID", 1.5)
    assert not server.set("NOPE", 1.0)
    assert server.handle(wire(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))) is None
