"""A UDP endpoint on loopback: bind, send to the peer, read every waiting datagram."""

from __future__ import annotations

import socket
from collections.abc import Iterator

LOOPBACK = "127.0.0.1"


class UdpEndpoint:
    """Bound to ``127.0.0.1:listen_port``, sending to ``peer`` (non-blocking reads)."""

    def __init__(self, listen_port: int, peer: tuple[str, int]) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        s.bind((LOOPBACK, listen_port))
        s.setblocking(False)
        self.sock = s
        self.peer = peer

    def send(self, data: bytes) -> None:
        """One datagram to the peer (a full buffer or a closed peer drops it)."""
        self.send_to(data, self.peer)

    def send_to(self, data: bytes, addr: tuple[str, int]) -> None:
        """One datagram to ``addr`` (a full buffer or a closed port drops it)."""
        try:
            self.sock.sendto(data, addr)
        except OSError:
            pass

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
