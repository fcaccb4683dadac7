"""Telemetry over eclipse-zenoh: topics, non-blocking publisher, recorder, monitor, router.

Loopback only by default; see :mod:`qfsitl.telemetry.session` for the port scheme and
:mod:`qfsitl.telemetry.topics` for every key expression and payload.

The names below are loaded when first used (PEP 562): importing a submodule that needs no
transport (``session``'s options, ``topics``) loads no zenoh, so the ``qfsitl run``
launcher, which only parses the telemetry options, stays small.
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {"TelemetryPublisher": "publisher", "loopback_config": "session",
          "open_session": "session", "TOPICS": "topics", "topics_markdown": "topics"}

__all__ = ["TOPICS", "TelemetryPublisher", "loopback_config", "open_session", "topics_markdown"]


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
