"""The impaired sender at the edge of a process: every datagram it sends goes through a
:class:`~qfsitl.mavlink.impairment.LinkImpairment` on its way to the socket.

Built only when an impairment is configured (``ImpairedSender.for_socket`` returns the
socket's own ``sendto`` otherwise), so an unimpaired process sends as it always did. The
owner's waits must wake at ``next_due_s()`` and call ``flush()``: a delayed datagram goes out
when it is due, not at the next send.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable

from qfsitl.mavlink.impairment import Address, ImpairmentConfig, LinkImpairment

SendTo = Callable[[bytes, Address], object]


class ImpairedSender:
    """``sendto`` through an impairment; ``flush`` sends what is due (a full buffer or a
    closed port drops the datagram, as an unimpaired send would)."""

    def __init__(self, sock: socket.socket, impairment: LinkImpairment,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.sock = sock
        self.impairment = impairment
        self.clock = clock

    @staticmethod
    def for_socket(sock: socket.socket, config: ImpairmentConfig, stream: str
                   ) -> tuple[SendTo, ImpairedSender | None]:
        """(the send function to use, the sender or None): the socket's own ``sendto`` when
        ``config`` does nothing."""
        if not config.active:
            return sock.sendto, None
        sender = ImpairedSender(sock, LinkImpairment(config, stream))
        return sender.sendto, sender

    def sendto(self, data: bytes, addr: Address) -> None:
        """Hand one datagram for ``addr`` to the impairment; send whatever is due now."""
        now = self.clock()
        self.impairment.submit(data, addr, now)
        self._send(now)

    def flush(self) -> float:
        """Send every datagram due now; when the next one is due (clock s, ``math.inf``)."""
        self._send(self.clock())
        return self.impairment.next_due_s()

    def _send(self, now_s: float) -> None:
        for addr, data in self.impairment.due(now_s):
            try:
                self.sock.sendto(data, addr)
            except OSError:
                pass

    def next_due_s(self) -> float:
        """When the next datagram is due (clock s; ``math.inf`` if none is waiting)."""
        return self.impairment.next_due_s()

    def counters(self) -> dict[str, int]:
        """What the impairment did so far."""
        return dict(self.impairment.counters)
