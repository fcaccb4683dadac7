"""Telemetry for the apps: command-line options and opening the publisher (zenoh glue).

Every app publishes under ``qfsitl/<name>/…`` (``--name``, default ``quad<instance>``) on the
loopback port scheme of ``qfsitl.telemetry.session`` unless ``--zenoh-config`` says
otherwise; ``--no-telemetry`` switches publishing off (the same calls become no-ops).
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
from typing import Any

from qfsitl.telemetry.session import add_zenoh_args, session_from_args


def add_telemetry_args(parser: argparse.ArgumentParser) -> None:
    """``--name``, ``--no-telemetry`` and the zenoh session options."""
    parser.add_argument("--name", default=None,
                        help="vehicle name in the telemetry topics (default quad<instance>)")
    parser.add_argument("--no-telemetry", action="store_true",
                        help="do not open a zenoh session or publish telemetry")
    add_zenoh_args(parser)


def vehicle_name(args: argparse.Namespace) -> str:
    """The vehicle's name in topic keys."""
    return args.name or f"quad{getattr(args, 'instance', 0)}"


class AppTelemetry:
    """A publisher that owns its zenoh session (closing one closes both). Without a session
    (``--no-telemetry``) every call is a no-op: see ``disabled``."""

    def __init__(self, session: Any, name: str, source: str) -> None:
        from qfsitl.telemetry.publisher import TelemetryPublisher  # zenoh: not for parsers

        self.session = session
        self.source = source
        self.publisher = TelemetryPublisher(session, name, source)
        self.publish = self.publisher.publish
        self.wants = self.publisher.wants  # ask before building a sample's fields
        self.event = self.publisher.event
        self.publish_status = self.publisher.publish_status

    def close(self, timeout_s: float = 5.0) -> bool:
        """Flush what is queued, close the session, print what was published (one line of
        JSON after ``telemetry <source>:`` on stderr, which tests compare with a recording)."""
        if self.session is None:
            return True
        ok = self.publisher.close(timeout_s)
        self.session.close()
        self.session = None
        report = {"published": self.publisher.counts(), "dropped": self.publisher.dropped()}
        print(f"telemetry {self.source}: {json.dumps(report, sort_keys=True)}", file=sys.stderr,
              flush=True)
        return ok


def disabled(source: str) -> AppTelemetry:
    """Telemetry switched off: the same calls, nothing sent."""
    return AppTelemetry(None, "none", source)


def open_telemetry(args: argparse.Namespace, role: str, source: str) -> AppTelemetry:
    """The app's telemetry as the options say (a no-op publisher with ``--no-telemetry``)."""
    name = vehicle_name(args)
    if args.no_telemetry:
        return disabled(source)
    session = session_from_args(args, role, getattr(args, "instance", 0))
    return AppTelemetry(session, name, source)


class OpeningTelemetry:
    """``open_telemetry`` in a thread of its own: zenoh's open waits for its peers (up to
    half a second, the GIL released) while the caller loads its kernels and opens its
    sockets; ``result()`` joins it and gives the telemetry, or raises what the open raised."""

    def __init__(self, args: argparse.Namespace, role: str, source: str) -> None:
        self._result: AppTelemetry | None = None
        self._error: BaseException | None = None

        def opening() -> None:
            try:
                self._result = open_telemetry(args, role, source)
            except BaseException as exc:  # handed to the caller's thread by result()
                self._error = exc

        self._thread = threading.Thread(target=opening, name=f"zenoh-open-{source}",
                                        daemon=True)
        self._thread.start()

    def result(self) -> AppTelemetry:
        """The telemetry, once open (waits for the thread)."""
        self._thread.join()
        if self._error is not None:
            raise self._error
        assert self._result is not None
        return self._result
