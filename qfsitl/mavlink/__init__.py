"""MAVLink adapter of the SITL vehicle: pure building blocks, no sockets, no clocks.

Importing this package pins pymavlink to MAVLink 2 and the ``common`` dialect (the
environment variables must be set before ``pymavlink`` is first imported; ``mavutil`` reads
them at import time). Every module here uses ``pymavlink.dialects.v20.common`` directly.

Modules (one job each):

- ``frames``: NWU/FLU (paper) <-> NED/FRD (MAVLink) and local NED <-> geodetic;
- ``codec``: pack messages to bytes, decode whole datagrams without ever raising;
- ``flightstack``: PX4-like commander (arming, modes, commands, offboard failsafe);
- ``params``: parameter microservice (PX4 bytewise encoding of integer parameters);
- ``missions``: mission microservice answering an empty mission;
- ``streams``: message-interval scheduler (``MAV_CMD_SET_MESSAGE_INTERVAL``);
- ``gcs_messages``: ``VehicleSnapshot`` and the builders of the outgoing messages;
- ``routing``: is an incoming message addressed to us.

Time is always simulated seconds passed in by the caller (``t_s``).
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"
os.environ["MAVLINK_DIALECT"] = "common"

#: PX4 SITL's default identity: system 1, component MAV_COMP_ID_AUTOPILOT1.
DEFAULT_SYSID = 1
DEFAULT_COMPID = 1
