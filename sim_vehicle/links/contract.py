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
- ``Partner``: who the process keeps time with, one per process: the onboard flight stack
  with its offboard link, or a flight-stack bridge (``sim_vehicle.bridge``), where a real
  PX4 or ArduPilot is the flight stack. The process's one loop sends it the state, waits for
  its answer by the one lockstep rule (``sim_vehicle.lockstep``) or the wall clock, and
  steps the physics with the command it gives;
- the commands: ``RotorCommand`` (HIL_ACTUATOR_CONTROLS), ``AttitudeCommand``
  (SET_ATTITUDE_TARGET), ``SigningCommand`` (SETUP_SIGNING), each with its values checked
  (finite, in range) and converted to the paper's frames (NWU/FLU); the process applies the
  lockstep's stamp rules and the vehicle's limits (Ω_max, U1 max).
"""

from __future__ import annotations

import socket
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Protocol

from qfsitl.mavlink.codec import MavCodec
from qfsitl.mavlink.egress import ImpairedSender
from qfsitl.mavlink.message import MAVLinkMessage
from sim_vehicle.lockstep import Lockstep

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


#: rotor speeds [rad/s] and the physics steps of ``Vehicle.dt_s`` to hold them for
Step = tuple[tuple[float, float, float, float], int]


class Partner(Protocol):
    """Who the vehicle process keeps time with (``VehicleProcess.run``, one period a turn):

    (1) ``send_state()``: the state at the period's start goes out (and what the partner
    does while the other side computes); (2) the process's wall-clock duties (status,
    ``wall_duties`` when due); (3) the wait: in ``lockstep`` the one rule, ``rule.wait(answered,
    poll, stopped, resend)``, whose timeout the process counts (``lockstep_timeouts``) and
    the partner answers (``timed_out``: its fallback); otherwise the wall clock, one
    ``wall_period_s`` per period (``poll`` until then, or until ``lockstep`` begins), then
    ``paced()``; (4) ``command()``: the physics step to take (None: time stands still)."""

    rule: Lockstep
    #: wall s of a period when not in lockstep (the pace of real time × speed)
    wall_period_s: float

    @property
    def lockstep(self) -> bool:
        """Waiting for answers now (else the wall clock)."""
        ...

    def time_s(self, k: int) -> float:
        """Simulated time [s] at the start of period ``k``."""
        ...

    def send_state(self) -> None:
        """(1) The state out, and the partner's work while the other side computes."""
        ...

    def wall_duties(self, now: float, wall_s: float) -> float:
        """Wall-clock work due at ``now`` (``time.monotonic``), ``wall_s`` since the start;
        returns when it is next due (``time.monotonic``; inf: never)."""
        ...

    def answered(self) -> bool:
        """The answer to the state sent last has come (or there is none to wait for)."""
        ...

    def poll(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for input and handle all of it."""
        ...

    def resend(self) -> None:
        """No answer yet: ask again."""
        ...

    def timed_out(self) -> None:
        """The lockstep rule gave up waiting: the partner's fallback."""
        ...

    def paced(self) -> None:
        """A wall-clock period ended (the partner may go back to lockstep)."""
        ...

    def command(self) -> Step | None:
        """(4) The physics step to take now, or None (no step: time stands still)."""
        ...

    def status(self) -> Mapping[str, object]:
        """The link part of the status topic."""
        ...

    def counters(self) -> Mapping[str, object]:
        """The partner's counters (the process adds its own)."""
        ...

    def close(self) -> None:
        """Release the partner's transports."""
        ...


def _every_topic(_topic: str) -> bool:
    return True


def wants_of(telemetry: object) -> Callable[[str], bool]:
    """``telemetry.wants``: False when a sample of that topic would not go out now (telemetry
    off, or nobody subscribed), so the caller skips building its fields; every topic for a
    telemetry without one. Bound once, outside the per-period path."""
    return getattr(telemetry, "wants", _every_topic)
