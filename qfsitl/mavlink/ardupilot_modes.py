"""ArduCopter's flight modes on MAVLink (``custom_mode`` of HEARTBEAT and DO_SET_MODE).

Numbers from ArduCopter's ``mode.h`` (``enum class Number``); MAV_AUTOPILOT_ARDUPILOTMEGA.
"""

from __future__ import annotations

from enum import IntEnum


class CopterMode(IntEnum):
    """ArduCopter custom modes used here."""

    STABILIZE = 0
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    LAND = 9
    BRAKE = 17
    GUIDED_NOGPS = 20


#: GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET's thrust is thrust (0..1), not a climb rate.
GUID_OPTIONS_THRUST_AS_THRUST = 8
