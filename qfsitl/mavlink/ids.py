"""Who is who on MAVLink: every system and component id qfsitl uses, in one place.

=======================  =========  ==========================================================
who                      system     component
=======================  =========  ==========================================================
vehicle (instance N)     N + 1      1 (MAV_COMP_ID_AUTOPILOT1), as PX4 SITL (``rcS``)
ArduCopter SITL          1          1 on every instance (``MAV_SYSID``)
its external navigation  1          197 (MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY): the bridge's
                                    position sensor (a component of the vehicle, not 1:
                                    ArduPilot drops its own sysid/compid as a loop)
offboard / companion     vehicle's  191 (MAV_COMP_ID_ONBOARD_COMPUTER)
stack companion          255        190: a ground station to the stack it flies
ground station           255        190 (MAV_COMP_ID_MISSIONPLANNER), as QGroundControl
=======================  =========  ==========================================================

A vehicle's system id lies in 1..250 (PX4's ``MAV_SYS_ID`` range; 0 is broadcast, and the top
ids are the ground stations'). The vehicle, the apps, the benches and the tests import these.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

DEFAULT_SYSID = 1
"""PX4 SITL's default vehicle: system 1 (instance 0)."""
DEFAULT_COMPID = mavlink.MAV_COMP_ID_AUTOPILOT1
"""The vehicle's component: the autopilot (1)."""
SYSID_RANGE = (1, 250)
"""Valid system ids of a vehicle, both ends included (PX4's MAV_SYS_ID; 0 is broadcast)."""
ARDUPILOT_SYSID = 1
"""ArduCopter SITL's system id on every instance (``MAV_SYSID`` 1 unless set)."""
EXTNAV_COMPID = mavlink.MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY
"""The bridge's position sensor as ArduCopter's external navigation (197), in ArduCopter's
system (``sim_vehicle.bridge.ardupilot_extnav``)."""
GCS_SYSID = 255
"""A ground station's system id (QGroundControl's, MAVProxy's default)."""
GCS_COMPID = mavlink.MAV_COMP_ID_MISSIONPLANNER
"""A ground station's component id (190, QGroundControl's)."""
OFFBOARD_COMPID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
"""The offboard companion's component id (191), in the vehicle's system."""


def sysid_for_instance(instance: int) -> int:
    """PX4 SITL's convention: instance N is system N + 1 (``rcS``: ``param set MAV_SYS_ID
    $((px4_instance+1))``), so several vehicles on one ground-station port stay apart."""
    return instance + DEFAULT_SYSID


def valid_sysid(sysid: int) -> bool:
    """True when ``sysid`` may be a vehicle's system id (``SYSID_RANGE``)."""
    lo, hi = SYSID_RANGE
    return lo <= sysid <= hi
