"""The companion's link to a flight stack: a socket, the lean reader, pymavlink for packing.

- PX4: UDP, we listen on ``offboard_port(N)`` (PX4's API link sends there from
  ``vehicle_offboard_port(N)``) and answer the address the datagrams come from;
- ArduCopter: TCP to ``ardupilot_mavlink_port(N)`` (its SERIAL0), reconnected if it drops.

``poll(timeout_s)`` waits up to ``timeout_s`` for bytes, then reads **everything** the
socket holds (non-blocking) and returns the decoded messages of the companion's ids, oldest
first: the caller sees a backlog at once and can fly the newest sample of it. Everything
else is skipped by the header (:class:`qfsitl.mavlink.lean_stream.FrameReader`), no
pymavlink object on the per-message path. Messages sent are packed by pymavlink's
``MAVLink`` (rare: commands, heartbeats) or :mod:`qfsitl.mavlink.lean` (the attitude target,
every period), all with one sequence counter. A socket error is counted, never raised.
"""

from __future__ import annotations

import contextlib
import select
import socket
import time
from collections.abc import Iterable

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink import ports
from qfsitl.mavlink.ids import GCS_COMPID, GCS_SYSID
from qfsitl.mavlink.lean import Layout, LeanMessage
from qfsitl.mavlink.lean_stream import FrameReader

M = mavlink
_READ = 65536
_RECONNECT_S = 0.5


class StackLink:
    """One stack's MAVLink link as the companion (GCS system and component ids) uses it."""

    def __init__(self, stack: str, instance: int, layouts: Iterable[Layout]) -> None:
        self.stack = stack
        self.udp = stack == "px4"
        self.port = (ports.offboard_port(instance) if self.udp
                     else ports.ardupilot_mavlink_port(instance))
        self.mav = M.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
        self.reader = FrameReader(layouts)
        self.sock: socket.socket | None = None
        self.peer: tuple[str, int] | None = None
        self.errors = 0  # socket errors (connection refused or reset, send failures)
        self._next_connect = 0.0

    @property
    def url(self) -> str:
        """Where the link is, as a person reads it (pymavlink's URL form)."""
        return ports.udp_url(self.port) if self.udp else ports.tcp_url(self.port)

    def open(self) -> None:
        """PX4: bind the listening port now (OSError if taken). ArduCopter: connect lazily
        (``poll`` retries until the stack listens)."""
        if self.udp:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind((ports.LOOPBACK, self.port))
            self.sock = s

    def _connect(self) -> None:
        now = time.monotonic()
        if now < self._next_connect:
            return
        self._next_connect = now + _RECONNECT_S
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.settimeout(_RECONNECT_S)
        try:
            s.connect((ports.LOOPBACK, self.port))
        except OSError:
            s.close()
            return
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        s.settimeout(None)  # sends block (whole frames); reads never do (MSG_DONTWAIT)
        self.sock = s
        self.reader.buf.clear()

    def _drop(self) -> None:
        self.errors += 1
        if self.sock is not None and not self.udp:
            self.sock.close()
            self.sock = None

    def poll(self, timeout_s: float) -> list[LeanMessage]:
        """The companion's messages that arrive within ``timeout_s`` [wall s], and every one
        already waiting (the whole backlog), oldest first; [] if none."""
        if self.sock is None:
            self._connect()
            if self.sock is None:
                time.sleep(min(timeout_s, _RECONNECT_S))
                return []
        s = self.sock
        try:
            ready, _, _ = select.select([s], [], [], timeout_s)
        except (OSError, ValueError):
            self._drop()
            return []
        if not ready:
            return []
        out: list[LeanMessage] = []
        feed = self.reader.feed
        while True:
            try:
                if self.udp:
                    data, self.peer = s.recvfrom(_READ, socket.MSG_DONTWAIT)
                else:
                    data = s.recv(_READ, socket.MSG_DONTWAIT)
                    if not data:  # the stack closed the connection
                        self._drop()
                        break
            except BlockingIOError:
                break
            except OSError:
                self._drop()
                break
            out += feed(data)
        return out

    def send(self, frame: bytes) -> None:
        """Send one or more frames (bytes); dropped (counted) when there is nowhere to."""
        s = self.sock
        try:
            if s is None:
                raise OSError("not connected")
            if self.udp:
                if self.peer is None:
                    return  # PX4 has not spoken yet: nowhere to answer
                s.sendto(frame, self.peer)
            else:
                s.sendall(frame)
        except OSError:
            self._drop()

    def send_message(self, msg: mavlink.MAVLink_message) -> None:
        """Pack a pymavlink message with the link's ids and sequence, and send it."""
        mav = self.mav
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) & 0xFF
        self.send(buf)

    def close(self) -> None:
        """Close the socket."""
        if self.sock is not None:
            with contextlib.suppress(OSError):
                self.sock.close()
            self.sock = None
