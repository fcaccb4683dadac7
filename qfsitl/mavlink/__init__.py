"""MAVLink adapter: encoding and decoding only — pure building blocks, no sockets, no clocks.

Importing this package pins pymavlink to MAVLink 2 and the ``common`` dialect (the
environment variables must be set before ``pymavlink`` is first imported; ``mavutil`` reads
them at import time). Every module here uses ``pymavlink.dialects.v20.common`` directly.

Modules (one job each):

- ``frames``: NWU/FLU (paper) <-> NED/FRD (MAVLink) and local NED <-> geodetic;
- ``codec``: pack messages to bytes, decode whole datagrams without ever raising;
- ``state_link``: the per-period vehicle <-> offboard messages (hot path);
- ``gcs_messages``: ``VehicleSnapshot`` and the builders of the outgoing messages;
- ``param_codec``: parameter values on the wire (PX4 bytewise / ArduPilot cast);
- ``px4_modes``, ``ardupilot_modes``: the stacks' flight-mode encodings;
- ``routing``: is an incoming message addressed to us;
- ``lean``: the per-period messages packed and parsed without pymavlink's objects;
- ``signing``: MAVLink 2 signing keys, time stamps and the check of received frames.

The vehicle's services that speak it (commander, parameters, missions, streams) live with
its flight stack in ``sim_vehicle.flightstack``.

Time is always simulated seconds passed in by the caller (``t_s``).
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"
os.environ["MAVLINK_DIALECT"] = "common"

#: PX4 SITL's default identity: system 1, component MAV_COMP_ID_AUTOPILOT1.
DEFAULT_SYSID = 1
DEFAULT_COMPID = 1
#: Valid MAVLink system ids of a vehicle (PX4's MAV_SYS_ID range; 0 is broadcast).
SYSID_RANGE = (1, 250)


def sysid_for_instance(instance: int) -> int:
    """PX4 SITL's convention: instance N is system N + 1 (``rcS``: ``param set MAV_SYS_ID
    $((px4_instance+1))``), so several vehicles on one ground-station port stay apart."""
    return instance + 1
