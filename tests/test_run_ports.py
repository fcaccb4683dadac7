"""``qfsitl run`` on an instance whose ports another process holds: one line naming the port,
exit 2, before anything starts (a second run on an instance in use used to start both
processes and end on the vehicle's bind error and the offboard's "went quiet")."""

from __future__ import annotations

import socket

import pytest

from qfsitl.mavlink.ports import LOOPBACK, offboard_port, vehicle_gcs_port, vehicle_offboard_port
from tests.sitl import free_instance, one_line_error


@pytest.mark.parametrize("port_of", [vehicle_offboard_port, vehicle_gcs_port, offboard_port])
def test_a_run_on_an_instance_in_use_is_one_line_naming_the_port(capsys, port_of) -> None:
    n = free_instance()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as held:
        held.bind((LOOPBACK, port_of(n)))
        line = one_line_error(capsys, "run", "--mission", "missions/steps_short.yaml",
                              "--instance", str(n), "--no-telemetry")
    assert f"instance {n} is in use" in line and f"{LOOPBACK}:{port_of(n)}" in line, line
