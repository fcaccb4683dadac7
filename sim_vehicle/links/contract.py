"""The contract between the vehicle process and its links: what each offers the other.

After ArduPilot's ``SIM_Aircraft`` (``update(const sitl_input&)`` in, ``fill_fdm(sitl_fdm&)``
out) and PX4's ``SimulatorMavlink`` (one handler per message; the rest of the stack only
through topics): a link owns its transport and its codec; it decodes and validates what it
receives and hands the process *typed commands* through a ``VehiclePort``. Only the process
touches the pilot, the commander and the counters; a link never sees the process itself
(no link imports ``sim_vehicle.process``: an import-linter contract forbids it).

- ``Link``: what the process needs of a link (its socket, ``receive``, ``send``, counters);
- ``VehiclePort``: what a link may ask of the process (``accept`` a command, ``refuse``
  bad input, ``service`` a command/parameter/mission message);
- the commands: ``RotorCommand`` (HIL_ACTUATOR_CONTROLS), ``AttitudeCommand``
  (SET_ATTITUDE_TARGET), ``SigningCommand`` (SETUP_SIGNING), each with its values checked
  (finite, in range) and converted to the paper's frames (NWU/FLU); the process applies the
  lockstep's stamp rules and the vehicle's limits (Ω_max, U1 max).
"""

from __future__ import annotations

import socket
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from qfsitl.mavlink.codec import MavCodec
from qfsitl.mavlink.egress import ImpairedSender
from qfsitl.mavlink.message import MAVLinkMessage

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
Reply = Callable[[list[MAVLinkMessage]], None]


@dataclass(frozen=True, slots=True)
class RotorCommand:
    """HIL_ACTUATOR_CONTROLS, checked: normalized rotor speeds ``Ω_i/Ω_max`` in [0, 1].

    ``stamp`` is the command's time stamp in units of ``unit_us`` µs (the state it
    answers); ``armed`` the mode's armed bit."""

    stamp: int
    unit_us: int
    controls: tuple[float, float, float, float]
    armed: bool


@dataclass(frozen=True, slots=True)
class AttitudeCommand:
    """SET_ATTITUDE_TARGET, checked and in the paper's frames: ``q_ref`` body FLU -> world
    NWU (None: keep the one in force), body rates FLU [rad/s] (an ignored one 0), ``thrust``
    normalized in [0, 1] (None: keep the one in force). ``stamp`` in ``unit_us`` µs."""

    stamp: int
    unit_us: int
    q_ref: Quat | None
    body_rates_flu_rad_s: Vec3
    thrust: float | None


@dataclass(frozen=True, slots=True)
class SigningCommand:
    """SETUP_SIGNING, checked: the key for every link and the time stamp to start from
    (10 µs units since 2015), or ``key`` None: signing off."""

    key: bytes | None
    timestamp: int | None = None


Setpoint = RotorCommand | AttitudeCommand
Command = RotorCommand | AttitudeCommand | SigningCommand


class Link(Protocol):
    """What the vehicle process needs of a link (``sim_vehicle.links.mavlink_link`` and its
    subclasses implement it)."""

    name: str
    codec: MavCodec

    @property
    def sock(self) -> socket.socket:
        """The socket to wait on."""
        ...

    @property
    def egress(self) -> ImpairedSender | None:
        """The impaired sender the process's waits flush (None: sends go out directly)."""
        ...

    def receive(self) -> None:
        """Read and handle everything waiting on the socket (never raises on bad input)."""
        ...

    def send(self, msgs: list[MAVLinkMessage]) -> None:
        """Send MAVLink messages to the link's peer(s)."""
        ...

    def counters(self) -> dict[str, int]:
        """The link's counters (codec outcomes and its own)."""
        ...

    def close(self) -> None:
        """Release the transport."""
        ...


class VehiclePort(Protocol):
    """What a link may ask of the vehicle process: the narrow way in."""

    @property
    def sysid(self) -> int:
        """The MAVLink system id in force (a link answers to it and to 0, broadcast)."""
        ...

    def accept(self, command: Command) -> bool:
        """A checked command: True if it is now in force (a setpoint that is neither from
        the future nor older than the one in force; a signing change); False if refused or
        stale (the process counts it)."""
        ...

    def refuse(self, why: str) -> None:
        """Bad input: count it and report it (``why`` <= 26 characters)."""
        ...

    def service(self, msg: MAVLinkMessage, reply: Reply, origin: Link) -> bool:
        """A service message (command, parameter, mission) for the flight stack: its replies
        go to ``reply`` (who asked), its flight events to every link but ``origin``, which
        heard them in the reply. False if no service takes the message. May raise on a field
        value nobody foresaw: the link counts that and answers FAILED."""
        ...
