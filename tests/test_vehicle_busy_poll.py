"""The vehicle's lockstep busy-poll (``VehicleProcess._poll(0.0)``) reads the offboard link's
socket, one datagram a try, with no ``select``; the ground-station link is still served: by
the 100 Hz wall-clock duties (``_wall_duties``) and by every wait that blocks. In process,
on loopback sockets; nothing is timed."""

from __future__ import annotations

import socket

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.compose.vehicle import VehicleSetup
from qfsitl.mavlink.codec import MavCodec
from qfsitl.mavlink.ids import GCS_COMPID, GCS_SYSID
from qfsitl.mavlink.ports import LOOPBACK
from sim_vehicle.process import VehicleOptions
from tests.sitl import QuietTelemetry, free_instance, spy_on_vehicle_select

WAIT_S = 2.0  # a blocking wait, far longer than loopback needs


def _bound(port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((LOOPBACK, port))
    s.settimeout(WAIT_S)
    return s


def _ping(codec: MavCodec, target_system: int) -> bytes:
    """A command the flight stack answers with a COMMAND_ACK (REQUEST_MESSAGE: heartbeat)."""
    return codec.pack(mavlink.MAVLink_command_long_message(
        target_system, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
        float(mavlink.MAVLINK_MSG_ID_HEARTBEAT), 0, 0, 0, 0, 0, 0))


def _acks(sock: socket.socket) -> list[int]:
    sock.settimeout(WAIT_S)
    got = MavCodec(GCS_SYSID, GCS_COMPID).decode(sock.recv(65535))
    return [m.command for m in got if m.get_type() == "COMMAND_ACK"]


def test_the_busy_poll_reads_the_offboard_link_without_select_and_the_gcs_is_served(
        monkeypatch) -> None:
    proc = VehicleSetup().build_process(VehicleOptions(instance=free_instance(),
                                                       lockstep=True), QuietTelemetry())
    offb = _bound(proc.offboard.endpoint.peer[1])
    gcs = _bound(proc.gcs.endpoint.peer[1])
    try:
        selects = spy_on_vehicle_select(monkeypatch)
        codec = MavCodec(GCS_SYSID, GCS_COMPID)
        gcs.sendto(_ping(codec, proc.sysid), proc.gcs.sock.getsockname())
        offb.sendto(_ping(codec, proc.sysid), proc.offboard.sock.getsockname())
        for _ in range(1000):  # the busy-poll's tries until the offboard's command is in
            proc._poll(0.0)
            offb.setblocking(False)
            try:
                got = offb.recv(65535)
                break
            except BlockingIOError:
                continue
        assert MavCodec(GCS_SYSID, GCS_COMPID).decode(got)[0].get_type() == "COMMAND_ACK"
        assert selects == []  # no select in the busy-poll
        gcs.setblocking(False)
        try:  # loopback delivers at once: had the poll read the ground station, its ack is in
            gcs.recv(65535)
            raise AssertionError("the busy-poll read the ground-station link")
        except BlockingIOError:
            pass
        proc._gcs_next = 0.0
        proc._wall_duties(1.0, 1.0)  # the duties read the ground-station link
        acks: list[int] = []
        while not acks:  # the streams of the same duties may come first
            acks = _acks(gcs)
        assert acks == [mavlink.MAV_CMD_REQUEST_MESSAGE]
        gcs.sendto(_ping(codec, proc.sysid), proc.gcs.sock.getsockname())
        proc._poll(WAIT_S)  # a wait that blocks selects on every link, and reads what came
        assert selects == [WAIT_S]
        acks = []
        while not acks:
            acks = _acks(gcs)
        assert acks == [mavlink.MAV_CMD_REQUEST_MESSAGE]
    finally:
        offb.close()
        gcs.close()
        for link in proc.links:
            link.close()
