"""The mission protocol of a running ``qfsitl vehicle`` under bad input, with two real
ground stations (pymavlink) on 127.0.0.1: a second one uploading while the first does gets
MAV_MISSION_ERROR; the first abandons its upload midway: the vehicle asks again every
0.25 s, gives up after 5 s ("Operation timeout") and keeps the stored plan; then a fence
upload shows in SYS_STATUS. The counters the vehicle prints at its end count each of them.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.frames import DEFAULT_HOME
from qfsitl.mavlink.ids import GCS_COMPID
from qfsitl.mavlink.ports import LOOPBACK, vehicle_gcs_port
from sim_vehicle.flightstack.missions import RETRY_S, TIMEOUT_S
from tests.gcs import GroundStation, vehicle_counters
from tests.sitl import free_instance, vehicle

#: tier (see pyproject.toml): real processes on loopback
pytestmark = pytest.mark.sitl

M = mavlink

LAT, LON = round(DEFAULT_HOME.lat_deg * 1e7), round(DEFAULT_HOME.lon_deg * 1e7)
FENCE_BIT = M.MAV_SYS_STATUS_GEOFENCE


def item(seq: int, cmd: int = M.MAV_CMD_NAV_WAYPOINT, p1: float = 0.0, mission_type: int = 0
         ) -> M.MAVLink_mission_item_int_message:
    return M.MAVLink_mission_item_int_message(1, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                              cmd, 0, 1, p1, 0, 0, 0, LAT, LON, 5.0,
                                              mission_type)


def test_busy_second_station_abandoned_upload_timeout_and_fence_status(tmp_path: Path) -> None:
    n = free_instance()
    with vehicle(tmp_path, n, mission=None, lockstep=False), GroundStation(n) as gcs:
        gcs.wait_for("HEARTBEAT", timeout_s=30.0)
        other = mavutil.mavlink_connection(f"udpout:{LOOPBACK}:{vehicle_gcs_port(n)}",
                                           source_system=254, source_component=GCS_COMPID,
                                           dialect="common")
        try:
            gcs.mav.send(M.MAVLink_mission_count_message(1, 1, 2, 0))
            gcs.wait_for("MISSION_REQUEST_INT", lambda m: m.seq == 0)
            gcs.mav.send(item(0))
            gcs.wait_for("MISSION_REQUEST_INT", lambda m: m.seq == 1)
            other.mav.send(M.MAVLink_mission_count_message(1, 1, 1, 0))
            ack = other.recv_match(type="MISSION_ACK", blocking=True, timeout=5.0)
            assert ack is not None and ack.type == M.MAV_MISSION_ERROR
            assert ack.target_system == 254
            # the first station goes silent: requests again, then the timeout
            t0 = time.monotonic()
            gcs.wait_for("STATUSTEXT", lambda m: m.text == "Operation timeout",
                         timeout_s=TIMEOUT_S + 3.0)
            waited = time.monotonic() - t0
            assert TIMEOUT_S - 0.5 <= waited <= TIMEOUT_S + 1.0, waited
            again = [m for _, m in gcs.received
                     if m.get_type() == "MISSION_REQUEST_INT" and m.seq == 1]
            assert len(again) >= 0.5 * TIMEOUT_S / RETRY_S  # every 0.25 s (10 ms streams)
            gcs.mav.send(M.MAVLink_mission_request_list_message(1, 1, 0))
            count = gcs.wait_for("MISSION_COUNT")
            assert count.count == 0  # the stored plan stayed the old one (empty)
            gcs.mav.send(M.MAVLink_mission_ack_message(1, 1, 0, 0))
            # a fence: the SYS_STATUS bit present, enabled and healthy
            gcs.mav.send(M.MAVLink_mission_count_message(1, 1, 1, 1))
            gcs.wait_for("MISSION_REQUEST_INT", lambda m: m.mission_type == 1)
            gcs.mav.send(item(0, M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 50.0, 1))
            assert gcs.wait_for("MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
            st = gcs.wait_for("SYS_STATUS", lambda m: m.onboard_control_sensors_present
                              & FENCE_BIT, timeout_s=3.0)
            assert st.onboard_control_sensors_enabled & FENCE_BIT
            assert st.onboard_control_sensors_health & FENCE_BIT
        finally:
            other.close()
    counters = vehicle_counters(tmp_path / "vehicle.log")["gcs_link"]
    assert counters["plan_busy"] == 1 and counters["plan_timeouts"] == 1
    assert counters["plan_retries"] >= 0.5 * TIMEOUT_S / RETRY_S
    assert counters["plan_uploads"] == 1
