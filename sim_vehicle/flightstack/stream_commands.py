"""Stream and capability commands: what a ground station may ask to be sent, and how often.

PX4 answers these in its mavlink module, not in its commander; here too they live apart from
the commander's state machine (``commander.py``). COMMAND_LONG or COMMAND_INT:

- MAV_CMD_REQUEST_MESSAGE param1 = message id: ACCEPTED and the message built and sent right
  after the ack (``CommandOutcome.send_now``) if it is one the vehicle builds
  (``requestable_ids``); param1 = MESSAGE_INTERVAL answers the interval of the message id in
  param2;
- MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES param1 >= 0.5: AUTOPILOT_VERSION;
- MAV_CMD_SET_MESSAGE_INTERVAL param1 id, param2 interval µs (0 default, -1 off) on the
  ``StreamScheduler``; MAV_CMD_GET_MESSAGE_INTERVAL param1 id: MESSAGE_INTERVAL.

An id that is NaN, infinite, fractional or outside uint16 (MAVSDK and QGC send NaN in unused
parameters) is DENIED; without a stream scheduler the interval commands are UNSUPPORTED.
"""

from __future__ import annotations

import math
from collections.abc import Collection

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.gcs_messages import BUILDABLE_MSG_IDS, command_ack, message_interval
from qfsitl.mavlink.message import MAVLinkMessage
from qfsitl.mavlink.routing import addressed_to, sender_of
from sim_vehicle.flightstack.commander import CommanderConfig, CommandOutcome
from sim_vehicle.flightstack.streams import StreamScheduler


def _msg_id(x: float) -> int | None:
    """A MAVLink message id from a command parameter (uint16 on MESSAGE_INTERVAL), or None
    for NaN, infinite, fractional or out-of-range values (MAVSDK and QGC send NaN)."""
    if not (math.isfinite(x) and 0 <= x <= 65535 and x == int(x)):
        return None
    return int(x)


class StreamCommands:
    """Answers the stream and capability commands (see the module docstring)."""

    COMMANDS = frozenset({
        mavlink.MAV_CMD_REQUEST_MESSAGE,
        mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
        mavlink.MAV_CMD_GET_MESSAGE_INTERVAL,
    })

    def __init__(self, streams: StreamScheduler | None = None,
                 requestable_ids: Collection[int] = BUILDABLE_MSG_IDS) -> None:
        self.streams = streams
        self.requestable_ids = frozenset(requestable_ids)

    def handle(self, msg: MAVLinkMessage, ids: CommanderConfig) -> CommandOutcome | None:
        """One of ``COMMANDS`` (COMMAND_LONG or _INT) -> its ack and replies; an empty
        outcome if it is not addressed to ``ids`` (sysid, compid); None for other messages."""
        if msg.get_type() not in ("COMMAND_LONG", "COMMAND_INT"):
            return None
        cmd = int(msg.command)
        if cmd not in self.COMMANDS:
            return None
        if not addressed_to(msg, ids.sysid, ids.compid):
            return CommandOutcome()
        out = CommandOutcome()
        result = self._command(cmd, float(msg.param1), float(msg.param2), out)
        out.ack = command_ack(cmd, result, *sender_of(msg))
        return out

    def _command(self, cmd: int, p1: float, p2: float, out: CommandOutcome) -> int:
        """The MAV_RESULT of ``cmd``; replies and messages to send go to ``out``."""
        m = mavlink
        streams = self.streams
        if cmd == m.MAV_CMD_REQUEST_MESSAGE:
            mid = _msg_id(p1)
            if mid == m.MAVLINK_MSG_ID_MESSAGE_INTERVAL and streams is not None:
                return self._interval(_msg_id(p2), out)
            if mid in self.requestable_ids:
                out.send_now.append(mid)
                return m.MAV_RESULT_ACCEPTED
            return m.MAV_RESULT_DENIED
        if cmd == m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            if p1 >= 0.5 and m.MAVLINK_MSG_ID_AUTOPILOT_VERSION in self.requestable_ids:
                out.send_now.append(m.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
                return m.MAV_RESULT_ACCEPTED
            return m.MAV_RESULT_DENIED
        if streams is None:
            return m.MAV_RESULT_UNSUPPORTED
        if cmd == m.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid = _msg_id(p1)
            ok = mid is not None and streams.set_interval(mid, p2)
            return m.MAV_RESULT_ACCEPTED if ok else m.MAV_RESULT_DENIED
        return self._interval(_msg_id(p1), out)  # MAV_CMD_GET_MESSAGE_INTERVAL

    def _interval(self, asked: int | None, out: CommandOutcome) -> int:
        """MESSAGE_INTERVAL of message ``asked`` (DENIED for a bad id)."""
        if asked is None:
            return mavlink.MAV_RESULT_DENIED
        interval_us = 0 if self.streams is None else self.streams.interval_us(asked)
        out.messages.append(message_interval(asked, interval_us))
        return mavlink.MAV_RESULT_ACCEPTED
