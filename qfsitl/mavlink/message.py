"""The type of a MAVLink message object, for annotations.

pymavlink generates one class per message of the dialect (``MAVLink_heartbeat_message``, ...)
from the XML definitions and ships no type information, so a message's fields (``msg.x``,
``msg.param1``, ``msg.target_system``) are only known at run time. ``MAVLinkMessage`` names
what every such object has, the methods of pymavlink's ``MAVLink_message`` base class that this
project calls, and lets any other attribute (a field named by the XML) through as ``Any``.
"""

from __future__ import annotations

from typing import Any, Protocol


class MAVLinkMessage(Protocol):
    """A built or decoded pymavlink message: its methods typed, its fields ``Any``."""

    def get_type(self) -> str:
        """The message name, ``"HEARTBEAT"`` (``"BAD_DATA"`` for a frame pymavlink refused)."""
        ...

    def get_msgId(self) -> int:
        """The MAVLink message id (0 for HEARTBEAT)."""
        ...

    def get_srcSystem(self) -> int:
        """The system id of the sender, from the received frame's header."""
        ...

    def get_srcComponent(self) -> int:
        """The component id of the sender, from the received frame's header."""
        ...

    def get_msgbuf(self) -> bytes:
        """The frame the message was decoded from (or last packed to), bytes on the wire."""
        ...

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        """Serialise with ``mav`` (a ``pymavlink`` ``MAVLink``: ids, sequence, signing)."""
        ...

    def __getattr__(self, name: str) -> Any:
        """A field of the message, named as in the XML definition (``msg.param1``)."""
        ...
