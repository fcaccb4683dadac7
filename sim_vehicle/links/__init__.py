"""The vehicle process's links, one module each (a new link is a new file).

A link owns its transport and its codec and implements ``Link``:

- ``offboard``: native MAVLink to the offboard controller (state out every period, rotor or
  attitude commands in, services), the lockstep partner;
- ``gcs``: MAVLink to ground stations (streams at their rates, services);
- ``sim_vehicle.bridge``: the flight-stack bridges (PX4 simulator_mavlink, ArduPilot JSON),
  where a real flight stack is the clock.
"""

from __future__ import annotations

import socket
from typing import Any, Protocol


class Link(Protocol):
    """What the vehicle process needs of a link."""

    name: str

    @property
    def sock(self) -> socket.socket:
        """The socket to wait on."""
        ...

    def receive(self) -> None:
        """Read and handle everything waiting on the socket (never raises on bad input)."""
        ...

    def send(self, msgs: list[Any]) -> None:
        """Send MAVLink messages to the link's peer."""
        ...

    def counters(self) -> dict[str, int]:
        """The link's counters (codec outcomes and its own)."""
        ...

    def close(self) -> None:
        """Release the transport."""
        ...
