"""Telemetry over eclipse-zenoh: topics, non-blocking publisher, recorder, monitor, router.

Loopback only by default; see :mod:`qfsitl.telemetry.session` for the port scheme and
:mod:`qfsitl.telemetry.topics` for every key expression and payload.
"""

from qfsitl.telemetry.publisher import TelemetryPublisher
from qfsitl.telemetry.session import loopback_config, open_session
from qfsitl.telemetry.topics import TOPICS, topics_markdown

__all__ = ["TOPICS", "TelemetryPublisher", "loopback_config", "open_session", "topics_markdown"]
