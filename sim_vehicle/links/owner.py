"""Who a link belongs to: the system that established it, and the ground stations heard.

``LinkOwner`` (the offboard link): the first system that sends a valid frame owns the link —
its system id, component id and UDP address together — and only its setpoints and commands
are taken; anyone else's are refused and counted. After ``OWNER_RELEASE_S`` of silence the
link is free again, so a restarted offboard (or another one) can take it over. PX4 keeps the
first address a UDP mavlink instance hears from as its partner for good
(``mavlink_receiver.cpp``: ``set_client_source_initialized``); here the partner is also
what the link obeys, as ArduPilot obeys overrides only from ``SYSID_MYGCS``.

``GroundStations`` (the ground-station link): the configured addresses (``--gcs``, never
expire) plus every address a HEARTBEAT came from, until it has been silent for
``GCS_TIMEOUT_S``; at most ``MAX_HEARD_GCS`` heard at once. A new sender adds itself to the
list; it never takes another's place.
"""

from __future__ import annotations

import math
from typing import NamedTuple

Address = tuple[str, int]

OWNER_RELEASE_S = 2.5  # wall s of silence after which the offboard link is free again
#: PX4 counts a GCS lost after 2.5 s without its 1 Hz heartbeat (TelemetryStatus
#: HEARTBEAT_TIMEOUT_US); we only decide whom to stream to, where a false expiry costs a
#: busy ground station its data and a late one a few datagrams to a closed port: 5 s, five
#: missed heartbeats.
GCS_TIMEOUT_S = 5.0
MAX_HEARD_GCS = 8  # ground stations heard at once (a flood of senders cannot grow the list)


class Peer(NamedTuple):
    """A sender: MAVLink system and component id, and the UDP address it wrote from (a
    tuple: built and compared for every message of the offboard link, twice per period)."""

    sysid: int
    compid: int
    addr: Address


class LinkOwner:
    """The one peer a link obeys (the first to write; free again after silence)."""

    def __init__(self, release_s: float = OWNER_RELEASE_S) -> None:
        self.release_s = release_s
        self.owner: Peer | None = None
        self._last_heard_s = -math.inf
        self.claims = 0  # times the link was taken (first owner, or after a release)
        self.strangers = 0  # messages from anyone but the owner

    def heard(self, now_s: float) -> None:
        """The owner was heard at wall time ``now_s`` [s] (its ids and address compared
        already: ``admit``, or the compiled period's checks)."""
        self._last_heard_s = now_s

    def admit(self, peer: Peer, now_s: float) -> bool:
        """True if ``peer`` owns the link (claiming it if free); counts strangers."""
        if self.owner != peer and (self.owner is None
                                   or now_s - self._last_heard_s >= self.release_s):
            self.owner = peer
            self.claims += 1
        if self.owner == peer:
            self.heard(now_s)
            return True
        self.strangers += 1
        return False


class GroundStations:
    """Where the ground-station stream goes: configured addresses and heartbeats heard."""

    def __init__(self, configured: list[Address], timeout_s: float = GCS_TIMEOUT_S,
                 max_heard: int = MAX_HEARD_GCS) -> None:
        self.configured = list(dict.fromkeys(configured))
        self.timeout_s = timeout_s
        self.max_heard = max_heard
        self._heard: dict[Address, float] = {}  # address -> wall s of its last heartbeat
        self.expired = 0
        self.turned_away = 0  # heartbeats of new senders while the list was full

    def heartbeat(self, addr: Address, now_s: float) -> None:
        """A HEARTBEAT from ``addr`` at wall time ``now_s``."""
        if addr in self.configured:
            return
        if addr not in self._heard:
            self.prune(now_s)
            if len(self._heard) >= self.max_heard:
                self.turned_away += 1
                return
        self._heard[addr] = now_s

    def prune(self, now_s: float) -> None:
        """Forget the heard ground stations silent for ``timeout_s``."""
        old = [a for a, t in self._heard.items() if now_s - t >= self.timeout_s]
        for a in old:
            del self._heard[a]
        self.expired += len(old)

    def addresses(self) -> list[Address]:
        """Every destination of the stream: configured first, then heard."""
        return self.configured + list(self._heard)

    def heard(self) -> list[Address]:
        """The ground stations heard (not configured) and not yet expired."""
        return list(self._heard)
