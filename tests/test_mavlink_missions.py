"""Mission microservice (PX4's protocol) with storage for mission, fence and rally plans."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.codec import MavCodec
from qfsitl.mavlink.frames import DEFAULT_HOME
from qfsitl.mavlink.ids import GCS_COMPID, GCS_SYSID
from sim_vehicle.flightstack.missions import RETRY_S, TIMEOUT_S, PlanServer
from sim_vehicle.flightstack.plan_items import CAPACITY

M = mavlink
GCS = MavCodec(GCS_SYSID, GCS_COMPID)
GCS2 = MavCodec(sysid=254, compid=GCS_COMPID)  # a second ground station
VEHICLE = MavCodec()
TYPES = (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY)
LAT, LON = DEFAULT_HOME.lat_deg, DEFAULT_HOME.lon_deg


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def wire(msg: M.MAVLink_message, codec: MavCodec = GCS) -> M.MAVLink_message:
    (out,) = VEHICLE.decode(codec.pack(msg))
    return out


def back(msgs: list[M.MAVLink_message]) -> list[M.MAVLink_message]:
    return [GCS.decode(VEHICLE.pack(x))[0] for x in msgs]


def wp(seq: int, north_m: float = 0.0, alt_m: float = 10.0, cmd: int = M.MAV_CMD_NAV_WAYPOINT,
       mission_type: int = 0, p1: float = 0.0, p2: float = 0.0, lat: float | None = None,
       frame: int = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) -> M.MAVLink_mission_item_int_message:
    lat_deg = LAT + math.degrees(north_m / 6_371_000.0) if lat is None else lat
    return M.MAVLink_mission_item_int_message(1, 1, seq, frame, cmd, 0, 1, p1, p2, 0.0,
                                              math.nan, round(lat_deg * 1e7), round(LON * 1e7),
                                              alt_m, mission_type)


def upload(server: PlanServer, items: list, mission_type: int = 0,
           codec: MavCodec = GCS) -> M.MAVLink_message:
    """A whole upload as a GCS does it; the vehicle's last answer (the ack)."""
    (req,) = back(server.handle(wire(M.MAVLink_mission_count_message(
        1, 1, len(items), mission_type), codec)))
    for k, item in enumerate(items):
        assert req.get_type() == "MISSION_REQUEST_INT" and req.seq == k, req
        (req,) = back(server.handle(wire(item, codec)))
        if req.get_type() == "MISSION_ACK":
            return req
    return req


def download(server: PlanServer, mission_type: int = 0, as_int: bool = True) -> list:
    (count,) = back(server.handle(wire(M.MAVLink_mission_request_list_message(
        1, 1, mission_type))))
    items = []
    for k in range(count.count):
        cls = M.MAVLink_mission_request_int_message if as_int else M.MAVLink_mission_request_message
        (it,) = back(server.handle(wire(cls(1, 1, k, mission_type))))
        items.append(it)
    assert server.handle(wire(M.MAVLink_mission_ack_message(1, 1, 0, mission_type))) == []
    return items


@pytest.mark.parametrize("mission_type", TYPES)
def test_empty_plans_answer_count_zero(mission_type: int) -> None:
    assert download(PlanServer(), mission_type) == []


def test_upload_download_roundtrip_int_and_legacy() -> None:
    s = PlanServer()
    ack = upload(s, [wp(0, alt_m=5.0, cmd=M.MAV_CMD_NAV_TAKEOFF), wp(1, 20.0), wp(2, 40.0)])
    assert (ack.type, ack.mission_type) == (M.MAV_MISSION_ACCEPTED, 0)
    assert (ack.target_system, ack.target_component) == (GCS_SYSID, GCS_COMPID)
    items = download(s)
    assert [i.command for i in items] == [22, 16, 16]
    assert [i.seq for i in items] == [0, 1, 2] and items[0].current == 1
    assert items[2].x == wp(2, 40.0).x and items[2].z == pytest.approx(10.0)
    legacy = download(s, as_int=False)
    assert legacy[2].get_type() == "MISSION_ITEM"
    assert legacy[2].x == pytest.approx(wp(2, 40.0).x * 1e-7, abs=1e-6)


def test_legacy_mission_item_upload() -> None:
    s = PlanServer()
    s.handle(wire(M.MAVLink_mission_count_message(1, 1, 1, 0)))
    item = M.MAVLink_mission_item_message(1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, 16, 0, 1,
                                          0, 0, 0, 0, LAT, LON, 7.0, 0)
    (ack,) = s.handle(wire(item))
    assert ack.type == M.MAV_MISSION_ACCEPTED
    assert s.store.items[0][0].x == pytest.approx(LAT) and s.store.items[0][0].z == 7.0


def test_fence_and_rally_are_stored_apart() -> None:
    s = PlanServer()
    square = [wp(k, north_m=10.0 * (k // 2), cmd=M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                 mission_type=1, p1=4.0) for k in range(4)]
    assert upload(s, square, 1).type == M.MAV_MISSION_ACCEPTED
    assert upload(s, [wp(0, 30.0, cmd=M.MAV_CMD_NAV_RALLY_POINT, mission_type=2)], 2).type == 0
    assert len(download(s, 1)) == 4 and len(download(s, 2)) == 1 and download(s, 0) == []
    (ack,) = s.handle(wire(M.MAVLink_mission_clear_all_message(1, 1, 1)))
    assert ack.type == M.MAV_MISSION_ACCEPTED
    assert download(s, 1) == [] and len(download(s, 2)) == 1
    s.handle(wire(M.MAVLink_mission_clear_all_message(1, 1, M.MAV_MISSION_TYPE_ALL)))
    assert download(s, 2) == []


def test_count_beyond_capacity_is_no_space_and_counted() -> None:
    s = PlanServer()
    upload(s, [wp(0)])
    for t in TYPES:
        (ack,) = s.handle(wire(M.MAVLink_mission_count_message(1, 1, CAPACITY[t] + 1, t)))
        assert (ack.type, ack.mission_type) == (M.MAV_MISSION_NO_SPACE, t)
    assert s.counters["plan_no_space"] == 3 and len(s.store.items[0]) == 1


@pytest.mark.parametrize(("item", "code"), [
    (wp(0, cmd=31999), M.MAV_MISSION_UNSUPPORTED),
    (wp(0, lat=95.0), M.MAV_MISSION_INVALID_PARAM5_X),
    (wp(0, north_m=20_000.0), M.MAV_MISSION_INVALID_PARAM5_X),
    (wp(0, alt_m=math.nan), M.MAV_MISSION_INVALID_PARAM7),
    (wp(0, alt_m=-5.0), M.MAV_MISSION_INVALID_PARAM7),
    (wp(0, p1=math.inf), M.MAV_MISSION_INVALID_PARAM1),
    (wp(0, p2=-1.0), M.MAV_MISSION_INVALID_PARAM2),
    (wp(0, frame=M.MAV_FRAME_BODY_FRD), M.MAV_MISSION_UNSUPPORTED_FRAME),
    (wp(0, cmd=M.MAV_CMD_NAV_RALLY_POINT), M.MAV_MISSION_UNSUPPORTED),
    (wp(0, cmd=M.MAV_CMD_DO_JUMP, frame=M.MAV_FRAME_MISSION, p1=1.0, p2=1.0),
     M.MAV_MISSION_INVALID_PARAM1),
    (wp(0, cmd=M.MAV_CMD_DO_JUMP, frame=M.MAV_FRAME_MISSION, p1=7.0, p2=1.0),
     M.MAV_MISSION_INVALID_PARAM1),
])
def test_unflyable_item_is_refused_with_its_code_and_seq_old_plan_kept(item, code) -> None:
    s = PlanServer()
    upload(s, [wp(0), wp(1, 10.0)])
    before = s.store.items[0]
    ack = upload(s, [wp(0, 5.0), item.__class__(*[getattr(item, f) if f != "seq" else 1
                                                  for f in item.fieldnames])])
    assert (ack.get_type(), ack.type) == ("MISSION_ACK", code)
    assert s.store.items[0] == before and s.counters["plan_refused_items"] == 1
    assert any("item 1" in t for t, _ in s.take_notes())


def test_out_of_order_item_is_ignored_and_re_requested() -> None:
    s = PlanServer()
    s.handle(wire(M.MAVLink_mission_count_message(1, 1, 2, 0)))
    (req,) = s.handle(wire(wp(1)))
    assert req.get_type() == "MISSION_REQUEST_INT" and req.seq == 0
    assert s.counters["plan_out_of_order"] == 1
    (req,) = s.handle(wire(wp(0)))
    assert req.seq == 1
    (ack,) = s.handle(wire(wp(1)))
    assert ack.type == M.MAV_MISSION_ACCEPTED


def test_retry_then_timeout_keeps_the_old_plan() -> None:
    clock = Clock()
    s = PlanServer(clock=clock)
    upload(s, [wp(0)])
    s.handle(wire(M.MAVLink_mission_count_message(1, 1, 3, 0)))
    s.handle(wire(wp(0, 50.0)))  # then the GCS goes away
    clock.t += RETRY_S + 0.01
    retried = [x for x in s.poll() if x.get_type() == "MISSION_REQUEST_INT"]
    assert [x.seq for x in retried] == [1] and s.counters["plan_retries"] == 1
    clock.t += TIMEOUT_S + 0.01
    s.poll()
    assert s.counters["plan_timeouts"] == 1
    assert len(s.store.items[0]) == 1 and s.store.items[0][0].x == pytest.approx(LAT, abs=1e-7)
    assert upload(s, [wp(0), wp(1)]).type == M.MAV_MISSION_ACCEPTED  # free again


def test_second_ground_station_is_busy_first_goes_on() -> None:
    s = PlanServer()
    s.handle(wire(M.MAVLink_mission_count_message(1, 1, 2, 0)))
    (ack,) = back(s.handle(wire(M.MAVLink_mission_count_message(1, 1, 1, 0), GCS2)))
    assert (ack.type, ack.target_system) == (M.MAV_MISSION_ERROR, 254)
    (ack,) = s.handle(wire(wp(0), GCS2))
    assert ack.type == M.MAV_MISSION_ERROR
    assert s.counters["plan_busy"] == 2
    s.handle(wire(wp(0)))
    (ack,) = s.handle(wire(wp(1)))
    assert ack.type == M.MAV_MISSION_ACCEPTED and len(s.store.items[0]) == 2


def test_partial_update_replaces_a_range() -> None:
    s = PlanServer()
    upload(s, [wp(0), wp(1, 10.0), wp(2, 20.0), wp(3, 30.0)])
    (req,) = s.handle(wire(M.MAVLink_mission_write_partial_list_message(1, 1, 1, 2, 0)))
    assert req.seq == 1
    (req,) = s.handle(wire(wp(1, 11.0, alt_m=12.0)))
    assert req.seq == 2
    (ack,) = s.handle(wire(wp(2, 21.0, alt_m=13.0)))
    assert ack.type == M.MAV_MISSION_ACCEPTED
    assert [i.z for i in s.store.items[0]] == [10.0, 12.0, 13.0, 10.0]
    (ack,) = s.handle(wire(M.MAVLink_mission_write_partial_list_message(1, 1, 2, 9, 0)))
    assert ack.type == M.MAV_MISSION_ERROR


def test_mission_current_and_reached_and_set_current() -> None:
    clock = Clock()
    s = PlanServer(clock=clock)
    (cur,) = [x for x in s.poll() if x.get_type() == "MISSION_CURRENT"]
    assert (cur.total, cur.mission_state) == (0xFFFF, M.MISSION_STATE_NO_MISSION)
    upload(s, [wp(0), wp(1, 10.0), wp(2, 20.0)])
    s.handle(wire(M.MAVLink_mission_set_current_message(1, 1, 2)))
    (cur,) = [x for x in s.poll() if x.get_type() == "MISSION_CURRENT"]
    assert (cur.seq, cur.total, cur.mission_state) == (2, 3, M.MISSION_STATE_NOT_STARTED)
    s.handle(wire(M.MAVLink_mission_set_current_message(1, 1, 3)))  # not in the list
    assert s.store.progress.current_seq == 2 and s.counters["plan_errors"] == 1
    s.store.progress.reached_seq, s.store.progress.active = 1, True
    kinds = [x.get_type() for x in s.poll()]
    assert kinds == ["MISSION_ITEM_REACHED", "MISSION_CURRENT"]
    assert s.poll() == []  # nothing changed, not due
    clock.t += 1.01
    assert [x.get_type() for x in s.poll()] == ["MISSION_CURRENT", "MISSION_ITEM_REACHED"]


def test_other_targets_and_other_messages() -> None:
    s = PlanServer()
    assert s.handle(wire(M.MAVLink_mission_request_list_message(3, 1, 0))) == []
    assert s.handle(wire(M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))) is None
    (ack,) = s.handle(wire(M.MAVLink_mission_count_message(1, 1, 1, 7)))
    assert ack.type == M.MAV_MISSION_INVALID
    (ack,) = s.handle(wire(wp(0)))  # no transfer
    assert ack.type == M.MAV_MISSION_ERROR


def test_a_complete_download_without_its_ack_does_not_block_an_upload() -> None:
    s = PlanServer()
    upload(s, [wp(0)])
    s.handle(wire(M.MAVLink_mission_request_list_message(1, 1, 0)))
    s.handle(wire(M.MAVLink_mission_request_int_message(1, 1, 0, 0)))  # no ack (MAVProxy)
    assert upload(s, [wp(0), wp(1, 5.0)]).type == M.MAV_MISSION_ACCEPTED
    s.handle(wire(M.MAVLink_mission_request_list_message(1, 1, 0)))  # an unfinished one
    (ack,) = s.handle(wire(M.MAVLink_mission_count_message(1, 1, 1, 0)))
    assert ack.type == M.MAV_MISSION_ERROR and s.counters["plan_busy"] == 1


def test_plan_ids_on_the_wire_as_px4_sends_them() -> None:
    """MISSION_ACK/COUNT opaque_id and MISSION_CURRENT's three ids: the stored plan's CRC32,
    the same in every message, 0 for an empty plan; the frames still decode with the older
    common dialect (the ids are MAVLink 2 extensions)."""
    from sim_vehicle.flightstack.plan_wire import payload_ids

    s = PlanServer()
    ack = upload(s, [wp(0), wp(1, 10.0)])
    ack_frame = VEHICLE.pack(s._ack((GCS_SYSID, GCS_COMPID), 0, 0, s.store.crc[0]))
    upload(s, [wp(0, cmd=M.MAV_CMD_NAV_RALLY_POINT, mission_type=2)], 2)
    mission_id, rally_id = s.store.crc[0], s.store.crc[2]
    assert mission_id != 0 and rally_id != 0 and mission_id != rally_id
    assert ack.type == M.MAV_MISSION_ACCEPTED and payload_ids(ack_frame, 1) == (mission_id,)
    (count,) = s.handle(wire(M.MAVLink_mission_request_list_message(1, 1, 0)))
    assert payload_ids(VEHICLE.pack(count), 1) == (mission_id,)
    s.handle(wire(M.MAVLink_mission_ack_message(1, 1, 0, 0)))  # the GCS ends the download
    (cur,) = [x for x in s.poll() if x.get_type() == "MISSION_CURRENT"]
    frame = VEHICLE.pack(cur)
    assert payload_ids(frame, 3) == (mission_id, 0, rally_id)
    (old,) = GCS.decode(frame)
    assert (old.seq, old.total) == (0, 2)
    # the same plan uploaded again has the same id; another plan another one
    upload(s, [wp(0), wp(1, 10.0)])
    assert s.store.crc[0] == mission_id
    upload(s, [wp(0), wp(1, 11.0)])
    assert s.store.crc[0] not in (0, mission_id)
