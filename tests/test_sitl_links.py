"""Links have owners, as real processes over UDP on 127.0.0.1.

- A stranger's well-formed setpoints and commands on the offboard port during a lockstep
  flight — even with the offboard's own system/component ids — are refused (COMMAND_ACK
  DENIED to the stranger), counted, and the flight is exactly the in-process one.
- Two configured ground stations (``--gcs``, two ports) both keep the stream; a third that
  sends heartbeats gets it too and takes it from nobody; a sender without heartbeats gets
  its answer only; a ground station that falls silent expires after ``GCS_TIMEOUT_S``.
"""

from __future__ import annotations

import json
import socket
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.codec import MavCodec
from qfsitl.mavlink.ids import DEFAULT_SYSID, GCS_COMPID, GCS_SYSID, OFFBOARD_COMPID
from qfsitl.mavlink.ports import LOOPBACK, vehicle_gcs_port, vehicle_offboard_port
from qfsitl.mavlink.px4_modes import AutoSubMode, MainMode
from sim_vehicle.links.offboard import STRANGER
from sim_vehicle.links.owner import GCS_TIMEOUT_S
from tests.gcs import GroundStation, flying, mission_path, offboard, vehicle_counters
from tests.sitl import INTERRUPTIBLE, PATIENT, assert_same_metrics, free_instance, stop, vehicle

#: tier (see pyproject.toml): real processes on loopback
pytestmark = pytest.mark.sitl

M = mavlink
OFFBOARD_IDS = (DEFAULT_SYSID, OFFBOARD_COMPID)  # qfsitl offboard's own ids, forged


def _udp(port: int = 0) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((LOOPBACK, port))
    s.setblocking(False)
    return s


def _drain(sock: socket.socket, duration_s: float = 0.0) -> list:
    """Every message that reaches ``sock`` within ``duration_s`` (0: what is there now)."""
    codec = MavCodec(GCS_SYSID)
    out: list = []
    limit = time.monotonic() + duration_s
    while True:
        try:
            out += codec.decode(sock.recv(65535))
        except BlockingIOError:
            if time.monotonic() >= limit:
                return out
            time.sleep(0.01)


def _types(msgs: list) -> set[str]:
    return {m.get_type() for m in msgs}


def test_a_strangers_valid_commands_are_refused_and_the_flight_is_unchanged(tmp_path: Path):
    from qfsitl.compose.closed_loop import simulate
    from qfsitl.mission import load_mission

    n = free_instance()
    stranger = _udp()
    codec = MavCodec(*OFFBOARD_IDS)
    vehicle_port = (LOOPBACK, vehicle_offboard_port(n))
    commands = [(M.MAV_CMD_DO_SET_MODE, (1.0, float(MainMode.AUTO), float(AutoSubMode.LAND))),
                (M.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 21196.0)),  # forced disarm
                (M.MAV_CMD_DO_SET_MODE, (1.0, float(MainMode.AUTO), float(AutoSubMode.LOITER)))]
    try:
        # held to 10x (INTERRUPTIBLE): the 120 s hold lasts >= 12 wall s, past the checks
        # below (ci80: flown whole before them once its offboard drew no plots meanwhile)
        with (vehicle(tmp_path, n, *PATIENT, *INTERRUPTIBLE,
                      mission=mission_path("hold_1m.yaml")) as veh,
              GroundStation(n) as gcs):
            gcs.wait_for("HEARTBEAT", timeout_s=30.0)
            gcs.set_rate(M.MAVLINK_MSG_ID_HEARTBEAT, 20.0)  # lockstep: a few wall seconds
            with offboard(tmp_path, n, "hold_1m.yaml", "--check") as (offb, out, offb_log):
                gcs.wait_for("HEARTBEAT", flying, timeout_s=60.0)
                pos = gcs.wait_for("LOCAL_POSITION_NED", timeout_s=5.0)
                t_us = pos.time_boot_ms * 1000  # a time stamp of the flight
                setpoints = [
                    M.MAVLink_hil_actuator_controls_message(t_us, [0.9] * 4 + [0.0] * 12,
                                                            M.MAV_MODE_FLAG_SAFETY_ARMED, 0),
                    M.MAVLink_set_attitude_target_message(pos.time_boot_ms, 1, 1, 7,
                                                          [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.9)]
                for msg in setpoints:
                    stranger.sendto(codec.pack(msg), vehicle_port)
                for cmd, p in commands:
                    params = [*p, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
                    stranger.sendto(codec.pack(M.MAVLink_command_long_message(
                        1, 1, cmd, 0, *params)), vehicle_port)
                acks = [m for m in _drain(stranger, 2.0) if m.get_type() == "COMMAND_ACK"]
                assert [(m.command, m.result) for m in acks] == [
                    (cmd, M.MAV_RESULT_DENIED) for cmd, _ in commands]
                text = f"Refused {STRANGER} (1 so far)"
                gcs.wait_for("STATUSTEXT", lambda m: m.text == text, timeout_s=10.0)
                hb = gcs.wait_for("HEARTBEAT", timeout_s=5.0)
                assert offb.poll() is None, "the flight ended before the checks"
                assert flying(hb), hb  # still armed, still OFFBOARD
                assert offb.wait(120.0) == 0, offb_log.read_text()
            stop(veh)
            assert veh.returncode == 0
    finally:
        stranger.close()
    counters = vehicle_counters(tmp_path / "vehicle.log")
    assert counters["refused_commands"] == 5, counters
    assert counters["offboard_link"]["stranger_messages"] == 5, counters
    assert counters["offboard_link"]["owner_claims"] == 1, counters
    # none in flight (the flight equals simulate, below); the one after the mission's end
    # needs PATIENT's 5 s, which the vehicle may not have waited before it was stopped
    assert counters["lockstep_timeouts"] <= 1, counters
    sitl = json.loads((out / "metrics.json").read_text())
    ref = simulate(load_mission(mission_path("hold_1m.yaml")), progress=False).metrics
    assert_same_metrics(sitl, ref)


def test_ground_stations_each_keep_the_stream_none_steals_a_silent_one_expires(tmp_path):
    n = free_instance()
    g1, g2, g3, asker = _udp(), _udp(), _udp(), _udp()
    socks = (g1, g2, g3, asker)
    gcs_port = (LOOPBACK, vehicle_gcs_port(n))
    codec = MavCodec(GCS_SYSID, GCS_COMPID)
    heartbeat = codec.pack(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID,
                                                       0, 0, M.MAV_STATE_ACTIVE, 3))
    extra = [a for s in (g1, g2) for a in ("--gcs", f"udp:{LOOPBACK}:{s.getsockname()[1]}")]
    try:
        with vehicle(tmp_path, n, *extra, mission=None, lockstep=False) as veh:
            # two configured ground stations on two ports: both get the stream
            assert {"HEARTBEAT", "ATTITUDE"} <= _types(_drain(g1, 1.5))
            assert {"HEARTBEAT", "ATTITUDE"} <= _types(_drain(g2))
            # a third sends heartbeats: it gets the stream too, the others keep it
            for _ in range(10):
                g3.sendto(heartbeat, gcs_port)
                time.sleep(0.1)
            _drain(g1), _drain(g2), _drain(g3)
            for _ in range(10):
                g3.sendto(heartbeat, gcs_port)
                time.sleep(0.1)
            for s in (g1, g2, g3):
                assert "ATTITUDE" in _types(_drain(s)), s.getsockname()
            # a sender without heartbeats gets its answer, not the stream
            asker.sendto(codec.pack(M.MAVLink_param_request_read_message(
                1, 1, b"COM_OF_LOSS_T", -1)), gcs_port)
            got = _types(_drain(asker, 1.0))
            assert "PARAM_VALUE" in got and "ATTITUDE" not in got, got
            # the third falls silent: after GCS_TIMEOUT_S it no longer gets the stream
            time.sleep(GCS_TIMEOUT_S + 0.5)
            _drain(g3)
            assert not _drain(g3, 1.0)
            assert "ATTITUDE" in _types(_drain(g1)) and "ATTITUDE" in _types(_drain(g2))
            assert veh.poll() is None
            stop(veh)
            assert veh.returncode == 0
    finally:
        for s in socks:
            s.close()
    gcs = vehicle_counters(tmp_path / "vehicle.log")["gcs_link"]
    assert gcs["gcs_expired"] == 1 and gcs["gcs_heard"] == 0, gcs
