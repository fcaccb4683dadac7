"""PX4-like commander: modes, arming, commands, offboard entry and failsafe."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.codec import MavCodec
from qfsitl.mavlink.ids import GCS_COMPID, GCS_SYSID
from sim_vehicle.flightstack.commander import (
    FORCE_MAGIC,
    AutoSubMode,
    Commander,
    CommanderConfig,
    FailsafePhase,
    MainMode,
    Motion,
    decode_custom_mode,
    encode_custom_mode,
    mode_name,
)
from sim_vehicle.flightstack.stream_commands import StreamCommands
from sim_vehicle.flightstack.streams import StreamScheduler

GCS = MavCodec(GCS_SYSID, GCS_COMPID)
VEHICLE = MavCodec(sysid=1, compid=1)
CUSTOM = float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)


def wire(msg: mavlink.MAVLink_message) -> mavlink.MAVLink_message:
    """Send from the GCS and decode on the vehicle (real header, real float32 fields)."""
    (out,) = VEHICLE.decode(GCS.pack(msg))
    return out


def cmd(command: int, *params: float, target: tuple[int, int] = (1, 1)) -> object:
    p = list(params) + [0.0] * (7 - len(params))
    return wire(mavlink.MAVLink_command_long_message(*target, command, 0, *p))


def arm_cmd(arm: bool = True, force: bool = False) -> object:
    return cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0,
               float(FORCE_MAGIC) if force else 0.0)  # fmt: skip


def set_mode_cmd(main: int, sub: int = 0) -> object:
    return cmd(mavlink.MAV_CMD_DO_SET_MODE, CUSTOM, float(main), float(sub))


def stream(fs: Commander, t0: float, t1: float, rate_hz: float = 10.0) -> float:
    """Feed setpoints from t0 to t1 inclusive; returns the last time."""
    t, dt = t0, 1.0 / rate_hz
    while t <= t1 + 1e-9:
        fs.note_setpoint(t)
        t += dt
    return t - dt


def offboard_armed(fs: Commander) -> float:
    """Stream, switch to OFFBOARD, arm, take off; returns the time."""
    t = stream(fs, 0.0, 1.2)
    assert fs.handle(set_mode_cmd(MainMode.OFFBOARD), t).ack.result == 0
    assert fs.handle(arm_cmd(), t).ack.result == 0
    t = stream(fs, t + 0.1, t + 1.0)
    fs.update(t, on_ground=False)
    return t


def test_custom_mode_encoding_is_px4() -> None:
    assert encode_custom_mode(MainMode.OFFBOARD) == 393216
    assert encode_custom_mode(MainMode.AUTO, AutoSubMode.LAND) == 100925440
    assert encode_custom_mode(MainMode.AUTO, AutoSubMode.LOITER) == 50593792
    assert decode_custom_mode(100925440) == (4, 6)
    assert mode_name(4, 3) == "AUTO.LOITER" and mode_name(6) == "OFFBOARD"


def test_heartbeat_fields() -> None:
    fs = Commander()
    hb = fs.heartbeat_fields()
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == encode_custom_mode(4, 3)
    assert hb.system_status == mavlink.MAV_STATE_STANDBY and hb.mavlink_version == 3
    fs.handle(arm_cmd(), 0.0)
    hb = fs.heartbeat_fields()
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mavlink.MAV_STATE_ACTIVE


def test_arm_disarm_acks_go_to_the_sender() -> None:
    fs = Commander()
    out = fs.handle(arm_cmd(), 0.0)
    ack = out.ack
    assert (ack.command, ack.result) == (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert (ack.target_system, ack.target_component) == (GCS_SYSID, GCS_COMPID)
    assert fs.armed and [e.kind for e in out.events] == ["armed"]
    assert [m.get_type() for m in out.replies()] == ["COMMAND_ACK", "STATUSTEXT"]
    assert fs.handle(arm_cmd(False), 0.1).ack.result == 0 and not fs.armed


def test_disarm_in_air_needs_force() -> None:
    fs = Commander()
    fs.handle(arm_cmd(), 0.0)
    fs.update(0.1, on_ground=False)
    out = fs.handle(arm_cmd(False), 0.2)
    assert out.ack.result == mavlink.MAV_RESULT_DENIED and fs.armed
    assert "not landed" in out.events[0].text
    assert fs.handle(arm_cmd(False, force=True), 0.3).ack.result == 0 and not fs.armed


def test_offboard_refused_without_stream() -> None:
    fs = Commander()
    out = fs.handle(set_mode_cmd(MainMode.OFFBOARD), 5.0)
    assert out.ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert out.events[0].kind == "rejected"
    assert out.replies()[-1].get_type() == "STATUSTEXT"
    assert fs.main_mode == MainMode.AUTO


def test_offboard_needs_one_second_of_stream_faster_than_2hz() -> None:
    fs = Commander()
    t = stream(fs, 0.0, 0.6)  # too short
    assert fs.handle(set_mode_cmd(MainMode.OFFBOARD), t).ack.result == 1
    slow = Commander()
    t = stream(slow, 0.0, 3.0, rate_hz=1.5)  # long enough but gaps > 0.5 s
    assert slow.handle(set_mode_cmd(MainMode.OFFBOARD), t).ack.result == 1
    t = stream(fs, 0.7, 1.3)
    out = fs.handle(set_mode_cmd(MainMode.OFFBOARD), t)
    assert out.ack.result == 0 and fs.mode_name == "OFFBOARD"
    assert fs.heartbeat_fields().custom_mode == 393216
    # stale stream: refused again
    assert not fs.offboard_signal_ok(t + 0.6)


def test_arming_in_offboard_needs_the_stream() -> None:
    fs = Commander()
    t = stream(fs, 0.0, 1.2)
    fs.handle(set_mode_cmd(MainMode.OFFBOARD), t)
    out = fs.handle(arm_cmd(), t + 2.0)  # stream stopped
    assert out.ack.result == mavlink.MAV_RESULT_DENIED and not fs.armed
    assert fs.handle(arm_cmd(force=True), t + 2.0).ack.result == 0


def test_manual_modes_refused_like_px4_without_rc() -> None:
    fs = Commander()
    out = fs.handle(set_mode_cmd(MainMode.POSCTL), 0.0)
    assert out.ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert "manual control" in out.events[0].text
    assert fs.handle(set_mode_cmd(MainMode.AUTO, AutoSubMode.FOLLOW_TARGET), 0.0).ack.result == 2
    assert fs.handle(set_mode_cmd(MainMode.AUTO, AutoSubMode.LAND), 0.0).ack.result == 0
    assert fs.mode_name == "AUTO.LAND"
    # without the custom flag: denied
    assert fs.handle(cmd(mavlink.MAV_CMD_DO_SET_MODE, 0.0, 4.0, 3.0), 0.0).ack.result == 2


def test_unknown_command_unsupported_and_foreign_target_ignored() -> None:
    fs = Commander()
    out = fs.handle(cmd(mavlink.MAV_CMD_NAV_TAKEOFF), 0.0)
    assert out.ack.result == mavlink.MAV_RESULT_UNSUPPORTED
    assert out.ack.command == mavlink.MAV_CMD_NAV_TAKEOFF
    assert fs.handle(cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, target=(2, 1)), 0.0).ack is None
    assert not fs.armed
    # broadcast target is ours
    assert fs.handle(cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, target=(0, 0)), 0.0).ack
    assert fs.handle(wire(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)), 0.0) is None


IDS = CommanderConfig()  # the system and component id the stream commands answer to


def test_request_message_and_capabilities() -> None:
    sc = StreamCommands()
    out = sc.handle(cmd(mavlink.MAV_CMD_REQUEST_MESSAGE, 148.0), IDS)
    assert out.ack.result == 0 and out.send_now == [148]
    out = sc.handle(cmd(mavlink.MAV_CMD_REQUEST_MESSAGE, 300.0), IDS)  # PROTOCOL_VERSION
    assert out.ack.result == mavlink.MAV_RESULT_DENIED and out.send_now == []
    out = sc.handle(cmd(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1.0), IDS)
    assert out.ack.result == 0 and out.send_now == [mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION]
    other = sc.handle(cmd(mavlink.MAV_CMD_REQUEST_MESSAGE, 148.0, target=(2, 1)), IDS)
    assert other.ack is None and other.send_now == []  # another system's: no answer
    assert sc.handle(cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0), IDS) is None


def test_message_interval_commands() -> None:
    streams = StreamScheduler()
    sc = StreamCommands(streams)
    att = mavlink.MAVLINK_MSG_ID_ATTITUDE
    out = sc.handle(cmd(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, float(att), 100_000.0), IDS)
    assert out.ack.result == 0 and streams.interval_us(att) == 100_000
    out = sc.handle(cmd(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, float(att)), IDS)
    (mi,) = out.messages
    assert (mi.message_id, mi.interval_us) == (att, 100_000)
    out = sc.handle(cmd(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, float(att), -1.0), IDS)
    assert out.ack.result == 0 and streams.interval_s(att) is None
    out = sc.handle(cmd(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 9999.0, 1000.0), IDS)
    assert out.ack.result == mavlink.MAV_RESULT_DENIED
    no_streams = StreamCommands()
    out = no_streams.handle(cmd(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, float(att), 0.0), IDS)
    assert out.ack.result == mavlink.MAV_RESULT_UNSUPPORTED


def test_the_commander_keeps_only_the_state_machine() -> None:
    """Stream and capability commands are ``StreamCommands``'s: the commander does not know
    them (UNSUPPORTED), and the flight stack asks the stream commands first."""
    fs = Commander()
    for command in sorted(StreamCommands.COMMANDS):
        out = fs.handle(cmd(command, float(mavlink.MAVLINK_MSG_ID_ATTITUDE)), 0.0)
        assert out.ack.result == mavlink.MAV_RESULT_UNSUPPORTED


def test_command_int_and_set_mode_message() -> None:
    fs = Commander()
    ci = wire(
        mavlink.MAVLink_command_int_message(
            1, 1, 0, mavlink.MAV_CMD_DO_SET_MODE, 0, 0, CUSTOM, 4.0, 6.0, 0.0, 0, 0, 0.0
        )
    )
    assert fs.handle(ci, 0.0).ack.result == 0 and fs.mode_name == "AUTO.LAND"
    sm = wire(mavlink.MAVLink_set_mode_message(1, 1, encode_custom_mode(4, 3)))
    out = fs.handle(sm, 0.0)
    assert out.ack.command == mavlink.MAV_CMD_DO_SET_MODE and fs.mode_name == "AUTO.LOITER"


def test_failsafe_level_descend_land_disarm() -> None:
    fs = Commander()
    t_last = offboard_armed(fs)
    assert fs.motion is Motion.EXTERNAL
    assert fs.update(t_last + 0.4, on_ground=False) == []  # within the 0.5 s timeout
    events = fs.update(t_last + 0.55, on_ground=False)
    assert [e.kind for e in events] == ["failsafe"]
    assert events[0].severity == mavlink.MAV_SEVERITY_CRITICAL
    assert events[0].statustext().get_type() == "STATUSTEXT"
    assert fs.failsafe_phase is FailsafePhase.LEVEL and fs.motion is Motion.LEVEL
    hb = fs.heartbeat_fields()
    assert hb.system_status == mavlink.MAV_STATE_CRITICAL
    assert hb.custom_mode == encode_custom_mode(MainMode.AUTO, AutoSubMode.LAND)
    events = fs.update(t_last + 1.1, on_ground=False)
    assert fs.failsafe_phase is FailsafePhase.DESCEND and fs.motion is Motion.DESCEND
    assert fs.landed_state() == mavlink.MAV_LANDED_STATE_LANDING
    assert [e.kind for e in events] == ["failsafe_phase"]
    fs.update(t_last + 5.0, on_ground=True)
    assert fs.failsafe_phase is FailsafePhase.LANDED and fs.armed
    assert fs.landed_state() == mavlink.MAV_LANDED_STATE_ON_GROUND
    events = fs.update(t_last + 7.1, on_ground=True)  # COM_DISARM_LAND 2 s
    assert [e.kind for e in events] == ["disarmed"] and not fs.armed
    assert fs.heartbeat_fields().system_status == mavlink.MAV_STATE_STANDBY
    assert fs.motion is Motion.IDLE


def test_offboard_reentry_clears_failsafe() -> None:
    fs = Commander()
    t = offboard_armed(fs)
    fs.update(t + 0.6, on_ground=False)
    assert fs.in_failsafe
    t2 = stream(fs, t + 0.7, t + 2.0)
    out = fs.handle(set_mode_cmd(MainMode.OFFBOARD), t2)
    assert out.ack.result == 0 and not fs.in_failsafe
    assert [e.kind for e in out.events] == ["failsafe_cleared", "mode"]
    assert fs.motion is Motion.EXTERNAL
    assert fs.heartbeat_fields().system_status == mavlink.MAV_STATE_ACTIVE


def test_configurable_timeout_and_param_hook() -> None:
    fs = Commander(CommanderConfig(setpoint_timeout_s=2.0))
    t = offboard_armed(fs)
    assert fs.update(t + 1.5, on_ground=False) == []
    assert fs.apply_param("COM_OF_LOSS_T", 1.0) and fs.config.setpoint_timeout_s == 1.0
    assert not fs.apply_param("SIM_MASS", 1.0)
    assert [e.kind for e in fs.update(t + 1.6, on_ground=False)] == ["failsafe"]


def test_auto_disarm_preflight_and_after_landing() -> None:
    fs = Commander()
    fs.handle(arm_cmd(), 0.0)
    assert fs.update(9.9, on_ground=True) == []
    assert [e.kind for e in fs.update(10.0, on_ground=True)] == ["disarmed"]
    fs.handle(arm_cmd(), 20.0)
    fs.update(21.0, on_ground=False)
    fs.update(25.0, on_ground=True)
    assert fs.armed
    assert [e.kind for e in fs.update(27.0, on_ground=True)] == ["disarmed"]


def test_land_command_and_landed_state() -> None:
    fs = Commander()
    fs.handle(arm_cmd(), 0.0)
    fs.update(0.5, on_ground=False)
    assert fs.landed_state() == mavlink.MAV_LANDED_STATE_IN_AIR and fs.motion is Motion.HOLD
    assert fs.handle(cmd(mavlink.MAV_CMD_NAV_LAND), 1.0).ack.result == 0
    assert fs.motion is Motion.DESCEND
    fs.update(3.0, on_ground=True)
    assert fs.motion is Motion.LANDED
    fs.update(5.0, on_ground=True)
    assert not fs.armed


def test_emergency_status() -> None:
    fs = Commander()
    fs.handle(arm_cmd(), 0.0)
    (ev,) = fs.trigger_emergency(0.1, "state diverged")
    assert ev.severity == mavlink.MAV_SEVERITY_EMERGENCY
    assert fs.heartbeat_fields().system_status == mavlink.MAV_STATE_EMERGENCY
    fs.handle(arm_cmd(False, force=True), 0.2)
    assert fs.heartbeat_fields().system_status == mavlink.MAV_STATE_STANDBY


NAN, INF = math.nan, math.inf


@pytest.mark.parametrize("p2", [NAN, INF, -INF, 1e30, -5.0])
def test_arm_with_mavsdk_style_nan_params_is_acked(p2) -> None:
    """MAVSDK's arm() sends param2 = NaN (QGC too): it arms, never raises."""
    fs = Commander()
    msg = mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                               1.0, p2, NAN, NAN, NAN, NAN, NAN)
    out = fs.handle(msg, 0.0)
    assert out.ack.result == mavlink.MAV_RESULT_ACCEPTED and fs.armed


@pytest.mark.parametrize("p1", [70000.0, -5.0, INF, NAN, 12.5])
def test_message_interval_requests_with_bad_ids_are_denied(p1) -> None:
    """GET_MESSAGE_INTERVAL / REQUEST_MESSAGE(MESSAGE_INTERVAL) with an id that is not a
    uint16 used to die packing the answer; now DENIED, and every answer packs."""
    sc = StreamCommands(StreamScheduler())
    codec = MavCodec()
    get = mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 0,
                                               p1, NAN, NAN, NAN, NAN, NAN, NAN)
    req = mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, mavlink.MAVLINK_MSG_ID_MESSAGE_INTERVAL, p1,
        NAN, NAN, NAN, NAN, NAN)
    for msg in (get, req):
        out = sc.handle(msg, IDS)
        assert out.ack.result == mavlink.MAV_RESULT_DENIED
        for m in out.replies():
            codec.pack(m)
