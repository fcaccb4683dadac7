"""Delayed datagrams go out on time: with an impaired link the vehicle's wait (``_poll``) and
the offboard's (``_recv``) wait no longer than until the next datagram is due, then send it.
In process; the waits' timeouts are recorded, not timed. Without an impairment nothing sits
between the process and its sockets."""

from __future__ import annotations

import socket

import pytest

from qfsitl.apps.offboard.app import OffboardApp, OffboardOptions
from qfsitl.compose.vehicle import VehicleSetup
from qfsitl.mavlink.impairment import ImpairmentConfig
from qfsitl.mavlink.ports import LOOPBACK
from qfsitl.mission import load_mission
from sim_vehicle.process import VehicleOptions
from tests.sitl import MISSIONS, QuietTelemetry, free_instance, spy_on_vehicle_select

DELAY_MS = 30.0
DELAYED = ImpairmentConfig(delay_ms=DELAY_MS)
LONG_S = 5.0  # the wait asked for: far longer than the delay


def _listener(port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((LOOPBACK, port))
    s.setblocking(False)
    return s


def _vehicle(impairment: ImpairmentConfig):
    return VehicleSetup().build_process(VehicleOptions(instance=free_instance(),
                                                       link_impairment=impairment),
                                        QuietTelemetry())


def test_the_vehicle_wakes_for_a_delayed_datagram_and_sends_it(monkeypatch) -> None:
    proc = _vehicle(DELAYED)
    peer = _listener(proc.offboard.endpoint.peer[1])
    try:
        proc.offboard.endpoint.send(b"late")
        with pytest.raises(BlockingIOError):
            peer.recv(100)  # not yet: it is due DELAY_MS from now
        waits = spy_on_vehicle_select(monkeypatch)
        while proc.offboard.endpoint.egress.impairment.pending():
            proc._poll(LONG_S)
        monkeypatch.undo()
        assert peer.recv(100) == b"late"
        assert waits and all(w <= DELAY_MS * 1e-3 for w in waits), waits
        assert proc.counters_report()["impairment"]["offboard"]["delayed"] == 1
    finally:
        peer.close()
        for link in proc.links:
            link.close()


def test_the_offboard_wakes_for_a_delayed_datagram_and_sends_it(tmp_path, monkeypatch) -> None:
    app = OffboardApp(OffboardOptions(load_mission(MISSIONS / "steps_short.yaml"), tmp_path,
                                      instance=free_instance(), progress=False,
                                      link_impairment=DELAYED))
    peer = _listener(app.vehicle_addr[1])
    waits: list[float] = []
    real_recv = OffboardApp._recv

    def recv(self, timeout_s):
        waits.append(timeout_s)
        return real_recv(self, timeout_s)

    try:
        app._sendto(b"late", app.vehicle_addr)
        with pytest.raises(BlockingIOError):
            peer.recv(100)
        monkeypatch.setattr(OffboardApp, "_recv", recv)  # the wait under the impaired one
        while app.egress.impairment.pending():
            assert app._recv_impaired(LONG_S) == []
        monkeypatch.undo()
        assert peer.recv(100) == b"late"
        assert waits and all(w <= DELAY_MS * 1e-3 for w in waits), waits
    finally:
        peer.close()
        app.close()


def test_unimpaired_processes_send_straight_to_their_sockets(tmp_path) -> None:
    proc = _vehicle(ImpairmentConfig())
    app = OffboardApp(OffboardOptions(load_mission(MISSIONS / "steps_short.yaml"), tmp_path,
                                      instance=free_instance(), progress=False))
    try:
        assert not proc._egress and "_poll" not in vars(proc)
        for link in proc.links:
            assert link.endpoint.egress is None and "send_to" not in vars(link.endpoint)
        assert "impairment" not in proc.counters_report()
        assert app.egress is None and app._sendto == app.sock.sendto
        assert "_recv" not in vars(app)
    finally:
        for link in proc.links:
            link.close()
        app.close()
