"""Mission microservice: an empty plan of every mission type."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.codec import MavCodec
from sim_vehicle.flightstack.missions import EmptyMissionServer

GCS = MavCodec(sysid=255, compid=190)
VEHICLE = MavCodec()
TYPES = (
    mavlink.MAV_MISSION_TYPE_MISSION,
    mavlink.MAV_MISSION_TYPE_FENCE,
    mavlink.MAV_MISSION_TYPE_RALLY,
)


def wire(msg: mavlink.MAVLink_message) -> mavlink.MAVLink_message:
    (out,) = VEHICLE.decode(GCS.pack(msg))
    return out


@pytest.mark.parametrize("mission_type", TYPES)
def test_request_list_answers_count_zero_same_type(mission_type: int) -> None:
    (reply,) = EmptyMissionServer().handle(
        wire(mavlink.MAVLink_mission_request_list_message(1, 1, mission_type))
    )
    assert reply.get_type() == "MISSION_COUNT"
    assert (reply.count, reply.mission_type) == (0, mission_type)
    assert (reply.target_system, reply.target_component) == (255, 190)
    (again,) = GCS.decode(VEHICLE.pack(reply))
    assert again.count == 0


@pytest.mark.parametrize("mission_type", (*TYPES, mavlink.MAV_MISSION_TYPE_ALL))
def test_clear_all_is_accepted(mission_type: int) -> None:
    (ack,) = EmptyMissionServer().handle(
        wire(mavlink.MAVLink_mission_clear_all_message(1, 1, mission_type))
    )
    assert ack.get_type() == "MISSION_ACK"
    assert (ack.type, ack.mission_type) == (mavlink.MAV_MISSION_ACCEPTED, mission_type)


def test_upload_is_refused_with_no_space_empty_upload_accepted() -> None:
    server = EmptyMissionServer()
    (ack,) = server.handle(wire(mavlink.MAVLink_mission_count_message(1, 1, 5, 0)))
    assert ack.type == mavlink.MAV_MISSION_NO_SPACE and server.rejected_uploads == 1
    (ack,) = server.handle(wire(mavlink.MAVLink_mission_count_message(1, 1, 0, 1)))
    assert (ack.type, ack.mission_type) == (mavlink.MAV_MISSION_ACCEPTED, 1)


def test_item_requests_and_stray_items_are_invalid_sequence() -> None:
    server = EmptyMissionServer()
    (ack,) = server.handle(wire(mavlink.MAVLink_mission_request_int_message(1, 1, 0, 0)))
    assert ack.type == mavlink.MAV_MISSION_INVALID_SEQUENCE
    item = mavlink.MAVLink_mission_item_int_message(
        1, 1, 0, 6, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, 473977420, 85455940, 10.0, 0
    )
    (ack,) = server.handle(wire(item))
    assert ack.type == mavlink.MAV_MISSION_INVALID_SEQUENCE


def test_gcs_ack_other_targets_and_other_messages() -> None:
    server = EmptyMissionServer()
    assert server.handle(wire(mavlink.MAVLink_mission_ack_message(1, 1, 0, 0))) == []
    assert server.handle(wire(mavlink.MAVLink_mission_request_list_message(3, 1, 0))) == []
    assert server.handle(wire(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))) is None
