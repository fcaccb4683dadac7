"""Addressing of incoming messages: is a message meant for this system/component."""

from __future__ import annotations

from qfsitl.mavlink.message import MAVLinkMessage


def addressed_to(msg: MAVLinkMessage, sysid: int, compid: int) -> bool:
    """True if ``msg`` targets us or is broadcast (target id 0); messages without targets pass.

    Follows the MAVLink routing rules: ``target_system`` 0 is every system,
    ``target_component`` 0 (MAV_COMP_ID_ALL) is every component.
    """
    ts = getattr(msg, "target_system", 0)
    if ts not in (0, sysid):
        return False
    tc = getattr(msg, "target_component", 0)
    return tc in (0, compid)


def sender_of(msg: MAVLinkMessage) -> tuple[int, int]:
    """(system id, component id) of a decoded message's sender; (0, 0) if unknown."""
    try:
        return int(msg.get_srcSystem()), int(msg.get_srcComponent())
    except (AttributeError, TypeError):
        return 0, 0
