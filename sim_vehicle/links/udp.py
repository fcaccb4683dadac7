"""A UDP endpoint on loopback: bind, send to the peer, read every waiting datagram.

With an active ``ImpairmentConfig`` every datagram sent goes through an
``qfsitl.mavlink.egress.ImpairedSender`` (``egress``; the owner's waits flush it); without
one (``egress`` None) it is sent directly, as always.
"""

from __future__ import annotations

import socket
from collections.abc import Iterator

from qfsitl.mavlink.egress import ImpairedSender
from qfsitl.mavlink.impairment import ImpairmentConfig
from qfsitl.mavlink.ports import LOOPBACK

__all__ = ["UdpEndpoint"]


class UdpEndpoint:
    """Bound to ``127.0.0.1:listen_port``, sending to ``peer`` (non-blocking reads)."""

    def __init__(self, listen_port: int, peer: tuple[str, int],
                 impairment: ImpairmentConfig | None = None, stream: str = "") -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        s.bind((LOOPBACK, listen_port))
        s.setblocking(False)
        self.sock = s
        self.peer = peer
        self.egress: ImpairedSender | None = None
        if impairment is not None and impairment.active:  # else send_to stays the plain one
            # the impaired sender's sendto shadows the method (its result, unused, is object)
            self.send_to, self.egress = ImpairedSender.for_socket(  # type: ignore[method-assign, assignment]
                s, impairment, stream)

    def send(self, data: bytes) -> None:
        """One datagram to the peer (a full buffer or a closed peer drops it)."""
        self.send_to(data, self.peer)

    def send_to(self, data: bytes, addr: tuple[str, int]) -> None:
        """One datagram to ``addr`` (a full buffer or a closed port drops it)."""
        try:
            self.sock.sendto(data, addr)
        except OSError:
            pass

    def datagram(self) -> tuple[bytes, tuple[str, int]] | None:
        """The next waiting datagram with its sender, or None (one system call, no wait)."""
        try:
            return self.sock.recvfrom(65535)
        except OSError:  # BlockingIOError when none is waiting, or a transient error
            return None

    def datagrams(self) -> Iterator[tuple[bytes, tuple[str, int]]]:
        """Every datagram waiting now, with its sender."""
        while True:
            try:
                yield self.sock.recvfrom(65535)
            except OSError:  # BlockingIOError when drained, or a transient error
                return

    def close(self) -> None:
        """Close the socket."""
        try:
            self.sock.close()
        except OSError:
            pass
