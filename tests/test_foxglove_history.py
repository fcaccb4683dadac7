"""The events kept for late Foxglove viewers (``qfsitl.telemetry.foxglove_history``)."""

from __future__ import annotations

from qfsitl.telemetry.foxglove_history import EventHistory


def test_the_last_messages_of_each_channel_are_kept_oldest_first():
    h = EventHistory(kept=3)
    for t in range(5):
        h.add("qfsitl/q0/events", t, b"e%d" % t)
    h.add("qfsitl/q0/foxglove/log", 9, b"l")
    assert h.kept("qfsitl/q0/events") == [(2, b"e2"), (3, b"e3"), (4, b"e4")]
    assert h.kept("qfsitl/q0/foxglove/log") == [(9, b"l")]
    assert "qfsitl/q0/events" in h and "qfsitl/q0/state" not in h
    assert h.kept("qfsitl/q0/state") == []  # a channel with nothing kept
