"""The events a late Foxglove viewer would miss, kept for it.

The Foxglove WebSocket protocol sends a channel's message only to the viewers subscribed at
that moment (foxglove/ws-protocol ``docs/spec.md``, "Message Data"), so a viewer that opens
after take-off never learns that the vehicle armed, took off or left its mode. Events are
few and each one matters, so ``qfsitl foxglove`` keeps the last :data:`EVENTS_KEPT` of each
event channel (the raw ``qfsitl/<vehicle>/events`` and the typed
``qfsitl/<vehicle>/foxglove/log``), each as the payload the viewers were sent and its log
time; :mod:`qfsitl.telemetry.foxglove_guard` sends them to a viewer that subscribes later.
"""

from __future__ import annotations

import collections
import threading

#: events kept per channel (the oldest go first): a flight's arm, mode, mission and
#: failsafe events are tens, and a vehicle refusing a flood of bad input notes it at most
#: once a second (``sim_vehicle.process``, ``refused_input``)
EVENTS_KEPT = 1000

#: one kept message: (log time [ns since the epoch], the payload as the channel sends it)
Kept = tuple[int, bytes]


class EventHistory:
    """The last :data:`EVENTS_KEPT` messages of each event channel, by topic; written by the
    relay's thread, read by the guard's."""

    def __init__(self, kept: int = EVENTS_KEPT) -> None:
        self._kept = kept
        self._by_topic: dict[str, collections.deque[Kept]] = {}
        self._lock = threading.Lock()

    def add(self, topic: str, log_time_ns: int, payload: bytes) -> None:
        """Keep one message of channel ``topic``."""
        with self._lock:
            q = self._by_topic.get(topic)
            if q is None:
                q = self._by_topic[topic] = collections.deque(maxlen=self._kept)
            q.append((log_time_ns, payload))

    def kept(self, topic: str) -> list[Kept]:
        """The messages kept of channel ``topic``, oldest first (none for any other topic)."""
        with self._lock:
            return list(self._by_topic.get(topic, ()))

    def __contains__(self, topic: str) -> bool:
        with self._lock:
            return topic in self._by_topic
