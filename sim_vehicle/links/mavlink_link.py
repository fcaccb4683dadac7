"""What the two MAVLink links share: a UDP endpoint, a codec, command intake and services.

Commands: HIL_ACTUATOR_CONTROLS (rotor speeds, ``controls[i] = Ω_i/Ω_max``) or
SET_ATTITUDE_TARGET (closed on board) go to the pilot; one that is NaN, infinite or out of
range is refused and counted, and the last good one holds. A service message (command,
parameter, mission) goes to the flight stack; its replies go back on the link it came from,
messages it asks for are built right away from the vehicle's snapshot, and flight events are
announced on every link (STATUSTEXT) and in telemetry.

Lockstep: a command releases the period only if it answers the state sent last (its time
stamp equals that state's; SET_ATTITUDE_TARGET's ``time_boot_ms`` to the millisecond). A
stamp later than the last state sent cannot be an answer: the command is refused and counted.
An earlier one (a late answer) is taken as the command in force but releases nothing, unless
it is older than the command in force (a late copy that a newer answer overtook: duplicated,
reordered or delayed on the way): that one is dropped and counted (``stale_commands``). A
command with the stamp of the one in force is taken (a duplicate, or an answer sent again,
is the same command; another kind of command for the same state replaces it). Values are
checked first: a bad command is refused whatever its stamp.
"""

from __future__ import annotations

import math
import sys
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink import signing
from qfsitl.mavlink.codec import MavCodec
from qfsitl.mavlink.frames import quat_ned_frd_to_nwu_flu, rates_frd_to_flu
from qfsitl.mavlink.gcs_messages import command_ack
from qfsitl.mavlink.routing import sender_of
from qfsitl.mavlink.state_link import (
    ARMED_FLAG,
    IGNORE_ATTITUDE,
    IGNORE_PITCH_RATE,
    IGNORE_ROLL_RATE,
    IGNORE_THRUST,
    IGNORE_YAW_RATE,
)
from sim_vehicle.links.owner import Address
from sim_vehicle.links.udp import UdpEndpoint

if TYPE_CHECKING:
    from sim_vehicle.process import VehicleProcess

ACTUATOR_RANGE = (-1e-3, 1.0 + 1e-3)  # accepted normalized command range
MAX_BODY_RATE_RAD_S = 50.0  # attitude targets with faster body rates are refused

_ACTUATORS = mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
_ATTITUDE = mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
_HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
_SETUP_SIGNING = mavlink.MAVLINK_MSG_ID_SETUP_SIGNING


class MavlinkLink:
    """A MAVLink link of the vehicle process (subclasses dispatch what they receive)."""

    name = "mavlink"

    def __init__(self, proc: VehicleProcess, listen_port: int, peer: Address) -> None:
        self.proc = proc
        self.codec = MavCodec(proc.sysid)
        self.endpoint = UdpEndpoint(listen_port, peer, proc.opts.link_impairment,
                                    stream=f"vehicle.{self.name}")
        self.ignored = 0
        self.commands = 0
        self.handler_errors = 0

    @property
    def sock(self) -> Any:
        """The socket to wait on."""
        return self.endpoint.sock

    def send(self, msgs: list[Any]) -> None:
        """Pack and send MAVLink messages in one datagram."""
        if msgs:
            self.endpoint.send(self.codec.pack_many(msgs))

    def reply(self, addr: Address, msgs: list[Any]) -> None:
        """Pack and send MAVLink messages in one datagram to ``addr`` (who asked)."""
        if msgs:
            self.endpoint.send_to(self.codec.pack_many(msgs), addr)

    def receive(self) -> None:
        """Every waiting datagram (never raises on bad input)."""
        take = self.take
        for data, addr in self.endpoint.datagrams():
            take(data, addr)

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
            if m.target_system in (0, self.proc.sysid):
                self._take_attitude(m)
        elif mid == _SETUP_SIGNING:
            self._setup_signing(m)
        elif mid != _HEARTBEAT:
            self.serve(m, addr)

    def _setup_signing(self, m: Any) -> None:
        """SETUP_SIGNING, as PX4 and ArduPilot take it: a key (and the time stamp to start
        from) for every link; an all-zero key with time stamp 0 turns signing off. While
        signing is on, only a frame signed with the key in force gets this far."""
        proc = self.proc
        if m.target_system not in (0, proc.sysid):
            self.ignored += 1
            return
        key = bytes(m.secret_key)
        ts = int(m.initial_timestamp)
        if len(key) != signing.KEY_LEN or not 0 <= ts <= signing.MAX_TIMESTAMP:
            proc.refuse("SETUP_SIGNING bad value")
            return
        if ts == 0 and not any(key):
            proc.set_signing(None)
            proc.notify("MAVLink signing off")
        else:
            proc.set_signing(key, ts)
            proc.notify("MAVLink signing on")

    def _from_future(self, stamp: int, unit_us: int) -> bool:
        """True (and refused) if ``stamp`` (in ``unit_us``) is later than the last state."""
        if stamp > self.proc.sent_us // unit_us:
            self.proc.refuse("future time stamp")
            return True
        return False

    def _superseded(self, stamp: int, unit_us: int) -> bool:
        """True (and counted) if a valid command stamped ``stamp`` (in ``unit_us``) is older
        than the command in force: a late copy that a newer answer overtook."""
        proc = self.proc
        if stamp * unit_us < proc.flight.pilot.external.stamp_us:
            proc.counters["stale_commands"] += 1
            return True
        return False

    def _accepted(self, stamp: int, unit_us: int) -> None:
        """A command in force; it releases the lockstep period if it answers the last state."""
        proc = self.proc
        sent_us = proc.sent_us
        ext = proc.flight.pilot.external
        ext.stamp_us = stamp * unit_us
        if stamp == sent_us // unit_us:
            ext.answered_us = sent_us
        self.commands += 1
        proc.flight.commander.note_setpoint(proc.t_s)

    def _take_actuators(self, m: Any) -> None:
        if self._from_future(m.time_usec, 1):
            return
        c = m.controls
        lo, hi = ACTUATOR_RANGE
        for i in range(4):
            if not (lo <= c[i] <= hi):  # NaN fails both comparisons
                self.proc.refuse("actuators NaN/out of range")
                return
        if self._superseded(m.time_usec, 1):
            return
        k = self.proc.vehicle.params.omega_max_rad_s
        ext = self.proc.flight.pilot.external
        ext.omega_rad_s = (max(c[0], 0.0) * k, max(c[1], 0.0) * k, max(c[2], 0.0) * k,
                           max(c[3], 0.0) * k)
        ext.armed = bool(m.mode & ARMED_FLAG)
        ext.kind = "actuators"
        self._accepted(m.time_usec, 1)

    def _take_attitude(self, m: Any) -> None:
        if self._from_future(m.time_boot_ms, 1000):
            return
        ext = self.proc.flight.pilot.external
        mask = m.type_mask
        q_ref = ext.q_ref
        if not mask & IGNORE_ATTITUDE:
            q = m.q
            n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
            if not (0.9 <= n <= 1.1):  # NaN fails too
                self.proc.refuse("attitude: bad quaternion")
                return
            q_ref = quat_ned_frd_to_nwu_flu((q[0] / n, q[1] / n, q[2] / n, q[3] / n))
        rates = rates_frd_to_flu((m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate))
        if not all(math.isfinite(r) and abs(r) < MAX_BODY_RATE_RAD_S for r in rates):
            self.proc.refuse("attitude: bad body rates")
            return
        u1_n = ext.u1_n
        if not mask & IGNORE_THRUST:
            if not (0.0 <= m.thrust <= 1.0):
                self.proc.refuse("attitude: bad thrust")
                return
            u1_n = m.thrust * self.proc.vehicle.params.u1_max_n
        if self._superseded(m.time_boot_ms, 1000):
            return
        ext.u1_n = u1_n
        ext.q_ref = q_ref
        ext.omega_ref_body_rad_s = (0.0 if mask & IGNORE_ROLL_RATE else rates[0],
                                    0.0 if mask & IGNORE_PITCH_RATE else rates[1],
                                    0.0 if mask & IGNORE_YAW_RATE else rates[2])
        ext.kind = "attitude"
        self._accepted(m.time_boot_ms, 1000)

    def serve(self, msg: Any, addr: Address) -> None:
        """A service message: to the flight stack; answer ``addr``; announce its events. A
        handler that fails on some field value is counted and refused (COMMAND_ACK FAILED for
        a command), never the end of the process."""
        proc = self.proc
        try:
            reply = proc.flight.handle(msg, proc.t_s)
        except Exception as exc:  # no input may end the vehicle process
            self.handler_errors += 1
            proc.refuse(f"{msg.get_type()[:18]} failed")
            print(f"qfsitl vehicle: {msg.get_type()} handler failed: {exc!r}", file=sys.stderr)
            if msg.get_type() in ("COMMAND_LONG", "COMMAND_INT"):
                self.reply(addr, [command_ack(int(msg.command) & 0xFFFF,
                                              mavlink.MAV_RESULT_FAILED, *sender_of(msg))])
            return
        if reply is None:
            self.ignored += 1
            return
        msgs = reply.messages
        if reply.send_now:
            msgs += proc.build(reply.send_now)
        self.reply(addr, msgs)
        if reply.events:
            proc.announce(reply.events, skip=self)

    def counters(self) -> dict[str, int]:
        """Codec counters, accepted commands and ignored messages."""
        return {**self.codec.counters, "commands": self.commands,
                "ignored_messages": self.ignored, "handler_errors": self.handler_errors}

    def close(self) -> None:
        """Release the socket."""
        self.endpoint.close()
