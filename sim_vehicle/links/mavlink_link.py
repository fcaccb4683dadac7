"""What the two MAVLink links share: a UDP endpoint, a codec, command intake and services.

Commands: HIL_ACTUATOR_CONTROLS (rotor speeds, ``controls[i] = Ω_i/Ω_max``) or
SET_ATTITUDE_TARGET (closed on board) are checked here, values first (one that is NaN,
infinite or out of range is refused and counted, and the last good one holds), and handed to
the process as a ``RotorCommand`` or ``AttitudeCommand`` (``sim_vehicle.links.contract``);
the process applies the lockstep's stamp rules (``sim_vehicle.intake``). A service message
(command, parameter, mission) goes to the process's flight stack through the same port; its
replies come back to the link it came from, and its flight events are announced on every
link (STATUSTEXT) and in telemetry.
"""

from __future__ import annotations

import math
import socket
import sys
from collections.abc import Sequence
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink import signing
from qfsitl.mavlink.codec import MavCodec
from qfsitl.mavlink.egress import ImpairedSender
from qfsitl.mavlink.frames import quat_ned_frd_to_nwu_flu, rates_frd_to_flu
from qfsitl.mavlink.gcs_messages import command_ack
from qfsitl.mavlink.impairment import ImpairmentConfig
from qfsitl.mavlink.routing import sender_of
from qfsitl.mavlink.state_link import (
    ARMED_FLAG,
    IGNORE_ATTITUDE,
    IGNORE_PITCH_RATE,
    IGNORE_ROLL_RATE,
    IGNORE_THRUST,
    IGNORE_YAW_RATE,
)
from sim_vehicle.links.contract import (
    AttitudeCommand,
    MAVLinkMessage,
    RotorCommand,
    SigningCommand,
    VehiclePort,
)
from sim_vehicle.links.owner import Address
from sim_vehicle.links.udp import UdpEndpoint

ACTUATOR_RANGE = (-1e-3, 1.0 + 1e-3)  # accepted normalized command range
BAD_QUATERNION = "attitude: bad quaternion"  # a refusal's reason (STATUSTEXT, <= 26 chars)
MAX_BODY_RATE_RAD_S = 50.0  # attitude targets with faster body rates are refused

_ACTUATORS = mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
_ATTITUDE = mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
_HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
_SETUP_SIGNING = mavlink.MAVLINK_MSG_ID_SETUP_SIGNING
_COMMANDS = ("COMMAND_LONG", "COMMAND_INT")


class MavlinkLink:
    """A MAVLink link of the vehicle process (subclasses dispatch what they receive); it
    reaches the process only through ``port``."""

    name = "mavlink"

    def __init__(self, port: VehiclePort, listen_port: int, peer: Address,
                 impairment: ImpairmentConfig | None = None) -> None:
        self.port = port
        self.codec = MavCodec(port.sysid)
        self.endpoint = UdpEndpoint(listen_port, peer, impairment, stream=f"vehicle.{self.name}")
        self.ignored = 0
        self.commands = 0
        self.handler_errors = 0

    @property
    def sock(self) -> socket.socket:
        """The socket to wait on."""
        return self.endpoint.sock

    @property
    def egress(self) -> ImpairedSender | None:
        """The impaired sender (None: unimpaired)."""
        return self.endpoint.egress

    def send(self, msgs: list[MAVLinkMessage]) -> None:
        """Pack and send MAVLink messages in one datagram."""
        if msgs:
            self.endpoint.send(self.codec.pack_many(msgs))

    def reply(self, addr: Address, msgs: list[MAVLinkMessage]) -> None:
        """Pack and send MAVLink messages in one datagram to ``addr`` (who asked)."""
        if msgs:
            self.endpoint.send_to(self.codec.pack_many(msgs), addr)

    def receive(self) -> None:
        """Every waiting datagram (never raises on bad input)."""
        take = self.take
        for data, addr in self.endpoint.datagrams():
            take(data, addr)

    def receive_one(self) -> bool:
        """The next waiting datagram, if any (one system call, no wait; never raises on
        bad input): True if one was read."""
        got = self.endpoint.datagram()
        if got is None:
            return False
        self.take(*got)
        return True

    def take(self, data: bytes, addr: Address) -> None:
        """One datagram from ``addr``: decode it, handle each message (the entry point of
        every received byte; the tests feed it directly)."""
        dispatch = self.dispatch
        for m in self.codec.decode(data):
            dispatch(m, addr)

    def dispatch(self, m: Any, addr: Address) -> None:
        """One received message from ``addr``: a command, a heartbeat (nothing to do) or a
        service."""
        mid = m.get_msgId()
        if mid == _ACTUATORS:
            self._take_actuators(m)
        elif mid == _ATTITUDE:
            if m.target_system in (0, self.port.sysid):
                self._take_attitude(m)
        elif mid == _SETUP_SIGNING:
            self._setup_signing(m)
        elif mid != _HEARTBEAT:
            self.serve(m, addr)

    def _setup_signing(self, m: Any) -> None:
        """SETUP_SIGNING, as PX4 and ArduPilot take it: a key (and the time stamp to start
        from) for every link; an all-zero key with time stamp 0 turns signing off. While
        signing is on, only a frame signed with the key in force gets this far."""
        port = self.port
        if m.target_system not in (0, port.sysid):
            self.ignored += 1
            return
        key = bytes(m.secret_key)
        ts = int(m.initial_timestamp)
        if len(key) != signing.KEY_LEN or not 0 <= ts <= signing.MAX_START_TIMESTAMP:
            port.refuse("SETUP_SIGNING bad value")
            return
        port.accept(SigningCommand(None) if ts == 0 and not any(key) else
                    SigningCommand(key, ts))

    def _take_actuators(self, m: Any) -> None:
        """HIL_ACTUATOR_CONTROLS: four controls in ``ACTUATOR_RANGE`` (NaN refused)."""
        self._take_actuator_values(m.time_usec, m.controls, m.mode)

    def _take_actuator_values(self, time_usec: int, c: Sequence[float], mode: int) -> None:
        """``_take_actuators`` of the message's values (``c``: its controls, the first four
        the rotors')."""
        lo, hi = ACTUATOR_RANGE
        for i in range(4):
            if not (lo <= c[i] <= hi):  # NaN fails both comparisons
                self.port.refuse("actuators NaN/out of range")
                return
        cmd = RotorCommand(time_usec, 1, (max(c[0], 0.0), max(c[1], 0.0), max(c[2], 0.0),
                                           max(c[3], 0.0)), bool(mode & ARMED_FLAG))
        if self.port.accept(cmd):
            self.commands += 1

    def _take_attitude(self, m: Any) -> None:
        """SET_ATTITUDE_TARGET (NED/FRD): a unit quaternion (within 10 %), finite body rates
        below ``MAX_BODY_RATE_RAD_S``, thrust in [0, 1]; what ``type_mask`` ignores is kept."""
        mask = m.type_mask
        q_ref = None
        if not mask & IGNORE_ATTITUDE:
            q = m.q
            n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
            if not (0.9 <= n <= 1.1):  # NaN fails too
                self.port.refuse(BAD_QUATERNION)
                return
            q_ref = quat_ned_frd_to_nwu_flu((q[0] / n, q[1] / n, q[2] / n, q[3] / n))
        rates = rates_frd_to_flu((m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate))
        if not all(math.isfinite(r) and abs(r) < MAX_BODY_RATE_RAD_S for r in rates):
            self.port.refuse("attitude: bad body rates")
            return
        thrust = None
        if not mask & IGNORE_THRUST:
            if not (0.0 <= m.thrust <= 1.0):
                self.port.refuse("attitude: bad thrust")
                return
            thrust = float(m.thrust)
        cmd = AttitudeCommand(m.time_boot_ms, 1000, q_ref,
                              (0.0 if mask & IGNORE_ROLL_RATE else rates[0],
                               0.0 if mask & IGNORE_PITCH_RATE else rates[1],
                               0.0 if mask & IGNORE_YAW_RATE else rates[2]), thrust)
        if self.port.accept(cmd):
            self.commands += 1

    def serve(self, msg: Any, addr: Address) -> None:
        """A service message: to the process (the flight stack answers ``addr``; the other
        links hear its events). A handler that fails on some field value is counted and
        refused (COMMAND_ACK FAILED for a command), never the end of the process."""
        try:
            taken = self.port.service(msg, lambda msgs: self.reply(addr, msgs), self)
        except Exception as exc:  # no input may end the vehicle process
            self.handler_errors += 1
            self.port.refuse(f"{msg.get_type()[:18]} failed")
            print(f"qfsitl vehicle: {msg.get_type()} handler failed: {exc!r}", file=sys.stderr)
            if msg.get_type() in _COMMANDS:
                self.reply(addr, [command_ack(int(msg.command) & 0xFFFF,
                                              mavlink.MAV_RESULT_FAILED, *sender_of(msg))])
            return
        if not taken:
            self.ignored += 1

    def counters(self) -> dict[str, int]:
        """Codec counters, accepted commands and ignored messages."""
        return {**self.codec.counters, "commands": self.commands,
                "ignored_messages": self.ignored, "handler_errors": self.handler_errors}

    def close(self) -> None:
        """Release the socket."""
        self.endpoint.close()
