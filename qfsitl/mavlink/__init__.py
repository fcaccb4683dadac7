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
- ``ids``: every system and component id (vehicle, offboard, ground station);
- ``ports``: loopback and every port with its base;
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
