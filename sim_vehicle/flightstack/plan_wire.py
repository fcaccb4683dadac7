"""MISSION_CURRENT, MISSION_ACK and MISSION_COUNT with the plan ids PX4 sends (mavlink
``common.xml`` extensions, uint32 each, after the fields pymavlink 2.4.50's ``common``
dialect knows): MISSION_CURRENT ``mission_id``, ``fence_id``, ``rally_points_id``;
MISSION_ACK and MISSION_COUNT ``opaque_id``. Same message ids and CRC extras (extensions do
not enter them): a receiver built on the older definition reads the fields it knows and
drops the rest, as MAVLink 2 requires.
"""

from __future__ import annotations

import struct
from typing import Any

from pymavlink.dialects.v20 import common as mavlink


def _extended(base: Any, names: tuple[str, ...]) -> Any:
    """``base`` (a pymavlink message class without arrays) with uint32 extensions ``names``,
    which default to 0. Both are typed ``Any``: pymavlink's generated classes carry their
    layout (``fieldnames``, ``unpacker``, ...) as class attributes it does not declare."""
    n0, n = len(base.fieldnames), len(base.fieldnames) + len(names)
    fields = [*base.ordered_fieldnames, *names]

    def __init__(self: Any, *args: Any, **ids: int) -> None:  # noqa: N807
        base.__init__(self, *args)
        self._fieldnames = type(self).fieldnames
        for name in names:
            setattr(self, name, int(ids.get(name, 0)))

    def pack(self: Any, mav: mavlink.MAVLink, force_mavlink1: bool = False) -> bytes:
        values = [getattr(self, f) for f in fields]
        return self._pack(mav, self.crc_extra, self.unpacker.pack(*values),
                          force_mavlink1=force_mavlink1)

    fmt = base.unpacker.format + "I" * len(names)
    return type(base.__name__.replace("MAVLink_", "").title().replace("_", ""), (base,), {
        "fieldnames": [*base.fieldnames, *names], "ordered_fieldnames": fields,
        "fieldtypes": [*base.fieldtypes, *["uint32_t"] * len(names)],
        "native_format": bytearray(fmt.encode()), "orders": list(range(n)),
        "lengths": [*base.lengths, *[1] * (n - n0)],
        "array_lengths": [*base.array_lengths, *[0] * (n - n0)],
        "unpacker": struct.Struct(fmt), "__init__": __init__, "pack": pack,
        "__doc__": f"{base.msgname} with {', '.join(names)} (uint32)."})


#: MISSION_CURRENT(seq, total, mission_state, mission_mode, mission_id=, fence_id=,
#: rally_points_id=)
MissionCurrent = _extended(mavlink.MAVLink_mission_current_message,
                           ("mission_id", "fence_id", "rally_points_id"))
#: MISSION_ACK(target_system, target_component, type, mission_type, opaque_id=)
MissionAck = _extended(mavlink.MAVLink_mission_ack_message, ("opaque_id",))
#: MISSION_COUNT(target_system, target_component, count, mission_type, opaque_id=)
MissionCount = _extended(mavlink.MAVLink_mission_count_message, ("opaque_id",))


def payload_ids(frame: bytes, names: int) -> tuple[int, ...]:
    """The last ``names`` uint32 of a MAVLink 2 frame's payload (zero-padded to the full
    length, as the protocol trims trailing zeros); for the tests and tools."""
    length = frame[1]
    payload = frame[10:10 + length]
    msg_id = frame[7] | frame[8] << 8 | frame[9] << 16
    return struct.unpack_from(f"<{names}I", payload.ljust(256, b"\0"), _ids_offset(msg_id))


def _ids_offset(msg_id: int) -> int:
    base = {mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: mavlink.MAVLink_mission_current_message,
            mavlink.MAVLINK_MSG_ID_MISSION_ACK: mavlink.MAVLink_mission_ack_message,
            mavlink.MAVLINK_MSG_ID_MISSION_COUNT: mavlink.MAVLink_mission_count_message}
    return base[msg_id].unpacker.size
