"""The ground-station link: MAVLink 2 to QGroundControl, MAVProxy, MAVSDK.

Listens on 127.0.0.1:18570+N, sends to 127.0.0.1:14550 — or to the address a ground station
last sent a valid frame from (junk does not redirect it). Out: the telemetry streams of
``sim_vehicle.flightstack.streams`` at their rates (wall clock), with SYS_STATUS carrying the
vehicle's error counters; in: services (commands, parameters, missions) and, as on
the offboard link, rotor or attitude commands.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from sim_vehicle.links.mavlink_link import MavlinkLink

LISTEN_PORT = 18570
PEER_PORT = 14550
_SYS_STATUS = mavlink.MAVLINK_MSG_ID_SYS_STATUS


class GcsLink(MavlinkLink):
    """Streams out, services in."""

    name = "gcs"

    def receive(self) -> None:
        """Every waiting datagram; a ground station that writes gets the stream."""
        for data, addr in self.endpoint.datagrams():
            msgs = self.codec.decode(data)
            if msgs:
                self.endpoint.peer = addr
            for m in msgs:
                self.dispatch(m)

    def send_streams(self, wall_s: float) -> None:
        """The streams due at wall time ``wall_s`` (s since start)."""
        proc = self.proc
        due = proc.flight.streams.due(wall_s)
        if not due:
            return
        msgs = proc.build(due)
        for m in msgs:
            if m.get_msgId() == _SYS_STATUS:
                m.errors_comm = min(proc.undecodable(), 65535)
                m.errors_count1 = min(proc.counters["refused_commands"], 65535)
        self.send(msgs)
