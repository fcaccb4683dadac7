"""The ground-station link: MAVLink 2 to QGroundControl, MAVProxy, MAVSDK.

Listens on 127.0.0.1:18570+N. The stream goes to every ground station of
``sim_vehicle.links.owner.GroundStations``: the configured ones (``--gcs``, default
127.0.0.1:14550+N) and each address a HEARTBEAT comes from, until it is silent for
``GCS_TIMEOUT_S`` — several at once; a new sender never takes another's stream, junk
redirects nothing. Replies to a request go to its sender only. Out: the telemetry streams of
``sim_vehicle.flightstack.streams`` at their rates (wall clock), with SYS_STATUS carrying the
vehicle's error counters and the geofence bit (present and enabled with a fence set,
unhealthy while breached), the mission protocol's periodic messages (MISSION_CURRENT,
retries) and the flight's STATUSTEXTs; in: services (commands, parameters,
missions) and, as on the offboard link, rotor or attitude commands.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink

from sim_vehicle.links.mavlink_link import MavlinkLink
from sim_vehicle.links.owner import Address, GroundStations

if TYPE_CHECKING:
    from sim_vehicle.process import VehicleProcess

_SYS_STATUS = mavlink.MAVLINK_MSG_ID_SYS_STATUS
_HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
_FENCE = mavlink.MAV_SYS_STATUS_GEOFENCE


class GcsLink(MavlinkLink):
    """Streams out to every ground station, services in."""

    name = "gcs"

    def __init__(self, proc: VehicleProcess, listen_port: int, stations: list[Address]
                 ) -> None:
        super().__init__(proc, listen_port, stations[0])
        self.stations = GroundStations(stations)

    def take(self, data: bytes, addr: Address) -> None:
        """One datagram; a ground station's HEARTBEAT keeps it on the stream."""
        dispatch = self.dispatch
        for m in self.codec.decode(data):
            if m.get_msgId() == _HEARTBEAT:
                self.stations.heartbeat(addr, time.monotonic())
            dispatch(m, addr)

    def send(self, msgs: list[Any]) -> None:
        """Pack once, send to every ground station."""
        if msgs:
            data = self.codec.pack_many(msgs)
            for addr in self.stations.addresses():
                self.endpoint.send_to(data, addr)

    def send_streams(self, wall_s: float) -> None:
        """The streams due at wall time ``wall_s`` (s since start)."""
        proc = self.proc
        plan = proc.flight.plan_messages()
        due = proc.flight.streams.due(wall_s)
        if not due:
            self.send(plan)
            return
        self.stations.prune(time.monotonic())
        msgs = proc.build(due) + plan
        for m in msgs:
            if m.get_msgId() == _SYS_STATUS:
                m.errors_comm = min(proc.undecodable(), 65535)
                m.errors_count1 = min(proc.counters["refused_commands"], 65535)
                fence_set, inside = proc.flight.fence_status()
                if fence_set:
                    m.onboard_control_sensors_present |= _FENCE
                    m.onboard_control_sensors_enabled |= _FENCE
                if not inside:
                    m.onboard_control_sensors_health &= ~_FENCE
        self.send(msgs)

    def counters(self) -> dict[str, int]:
        """The shared counters, the ground stations heard and the mission protocol's."""
        s = self.stations
        return {**super().counters(), "gcs_heard": len(s.heard()), "gcs_expired": s.expired,
                "gcs_turned_away": s.turned_away,
                **self.proc.flight.missions.counters}
