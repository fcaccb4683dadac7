"""Mission microservice (mavlink.io/en/services/mission.html) for a vehicle with no storage.

The vehicle flies offboard only, so it holds an empty plan of every mission type (mission,
fence, rally): ground stations connect cleanly and see "no mission".

- MISSION_REQUEST_LIST -> MISSION_COUNT count 0, same mission_type;
- MISSION_CLEAR_ALL -> MISSION_ACK ACCEPTED, same mission_type;
- MISSION_COUNT 0 (upload of an empty plan) -> MISSION_ACK ACCEPTED;
- MISSION_COUNT > 0 (upload) -> MISSION_ACK **MAV_MISSION_NO_SPACE**: chosen over
  accept-and-discard so a GCS tells its user the plan was not stored, and over
  UNSUPPORTED because the protocol is supported, the capacity is zero;
- MISSION_REQUEST_INT / MISSION_REQUEST (any seq) and unsolicited MISSION_ITEM(_INT) ->
  MISSION_ACK MAV_MISSION_INVALID_SEQUENCE;
- MISSION_ACK from the GCS (end of a download) -> nothing.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink import DEFAULT_COMPID, DEFAULT_SYSID
from qfsitl.mavlink.routing import addressed_to, sender_of

MAVLinkMessage = mavlink.MAVLink_message


class EmptyMissionServer:
    """Answers the mission protocol as a vehicle with zero mission capacity."""

    def __init__(self, sysid: int = DEFAULT_SYSID, compid: int = DEFAULT_COMPID) -> None:
        self.sysid = sysid
        self.compid = compid
        self.rejected_uploads = 0

    def _ack(self, msg: MAVLinkMessage, result: int) -> MAVLinkMessage:
        ts, tc = sender_of(msg)
        return mavlink.MAVLink_mission_ack_message(
            ts, tc, result, int(getattr(msg, "mission_type", 0))
        )

    def handle(self, msg: MAVLinkMessage) -> list[MAVLinkMessage] | None:
        """Replies to a mission-protocol message; None if ``msg`` is not one of them."""
        mtype = msg.get_type()
        if mtype not in _MISSION_TYPES:
            return None
        if not addressed_to(msg, self.sysid, self.compid):
            return []
        if mtype == "MISSION_REQUEST_LIST":
            ts, tc = sender_of(msg)
            return [mavlink.MAVLink_mission_count_message(ts, tc, 0, int(msg.mission_type))]
        if mtype == "MISSION_CLEAR_ALL":
            return [self._ack(msg, mavlink.MAV_MISSION_ACCEPTED)]
        if mtype == "MISSION_COUNT":
            if int(msg.count) == 0:
                return [self._ack(msg, mavlink.MAV_MISSION_ACCEPTED)]
            self.rejected_uploads += 1
            return [self._ack(msg, mavlink.MAV_MISSION_NO_SPACE)]
        if mtype == "MISSION_ACK":
            return []
        # MISSION_REQUEST(_INT), MISSION_ITEM(_INT): no item exists, no transfer is open
        return [self._ack(msg, mavlink.MAV_MISSION_INVALID_SEQUENCE)]


_MISSION_TYPES = frozenset(
    {
        "MISSION_REQUEST_LIST",
        "MISSION_CLEAR_ALL",
        "MISSION_COUNT",
        "MISSION_ACK",
        "MISSION_REQUEST_INT",
        "MISSION_REQUEST",
        "MISSION_ITEM_INT",
        "MISSION_ITEM",
    }
)
