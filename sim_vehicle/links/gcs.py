"""The ground-station link: MAVLink 2 to QGroundControl, MAVProxy, MAVSDK.

Listens on ``vehicle_gcs_port(N)`` (``qfsitl/mavlink/ports.py``). The stream goes to every
ground station of
``sim_vehicle.links.owner.GroundStations``: the configured ones (``--gcs``, default
``gcs_port(N)``) and each address a HEARTBEAT comes from, until it is silent for
``GCS_TIMEOUT_S`` — several at once; a new sender never takes another's stream, junk
redirects nothing. Replies to a request go to its sender only. Out: what the process builds
and hands it (``send_streams``): the telemetry streams of ``sim_vehicle.flightstack.streams``
at their rates (wall clock), the mission protocol's periodic messages (MISSION_CURRENT,
retries) and the flight's STATUSTEXTs; in: services (commands, parameters, missions) and, as
on the offboard link, rotor or attitude commands.
"""

from __future__ import annotations

import time

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.impairment import ImpairmentConfig
from sim_vehicle.links.contract import MAVLinkMessage, VehiclePort
from sim_vehicle.links.mavlink_link import MavlinkLink
from sim_vehicle.links.owner import Address, GroundStations

_HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT


class GcsLink(MavlinkLink):
    """Streams out to every ground station, services in."""

    name = "gcs"

    def __init__(self, port: VehiclePort, listen_port: int, stations: list[Address],
                 impairment: ImpairmentConfig | None = None) -> None:
        super().__init__(port, listen_port, stations[0], impairment)
        self.stations = GroundStations(stations)

    def take(self, data: bytes, addr: Address) -> None:
        """One datagram; a ground station's HEARTBEAT keeps it on the stream."""
        dispatch = self.dispatch
        for m in self.codec.decode(data):
            if m.get_msgId() == _HEARTBEAT:
                self.stations.heartbeat(addr, time.monotonic())
            dispatch(m, addr)

    def send(self, msgs: list[MAVLinkMessage]) -> None:
        """Pack once, send to every ground station."""
        if msgs:
            data = self.codec.pack_many(msgs)
            for addr in self.stations.addresses():
                self.endpoint.send_to(data, addr)

    def send_streams(self, msgs: list[MAVLinkMessage]) -> None:
        """The streams due now (the process builds them): to every ground station still
        heard (the silent ones are forgotten first)."""
        self.stations.prune(time.monotonic())
        self.send(msgs)

    def counters(self) -> dict[str, int]:
        """The shared counters and the ground stations heard."""
        s = self.stations
        return {**super().counters(), "gcs_heard": len(s.heard()), "gcs_expired": s.expired,
                "gcs_turned_away": s.turned_away}
