"""Small pieces both links share: the stop flag, optional telemetry, the state sample, and
the one serving loop (``serve_bridge``)."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any, Protocol

from qfsitl.math.rotations import quat_to_euler

__all__ = ["BridgeServer", "NullTelemetry", "StopFlag", "TelemetryLike",
           "serve_bridge", "state_fields", "stop_requested", "telemetry_enabled"]


class TelemetryLike(Protocol):
    """What the links call on a telemetry object (``qfsitl.telemetry`` publishers fit)."""

    def publish(self, topic: str, t_sim_s: float, **fields: Any) -> Any: ...
    def event(self, t_s: float, kind: str, text: str) -> Any: ...


class NullTelemetry:
    """Telemetry that drops everything."""

    def publish(self, topic: str, t_sim_s: float, **fields: Any) -> None:
        """Drop a sample."""

    def event(self, t_s: float, kind: str, text: str) -> None:
        """Drop an event."""


def telemetry_enabled(tm: object) -> bool:
    """False for telemetry that drops everything (``NullTelemetry``, or an app's publisher
    without a session, ``--no-telemetry``): the links then skip building samples."""
    return not isinstance(tm, NullTelemetry) and getattr(tm, "session", True) is not None


StopFlag = threading.Event | Callable[[], bool] | None


def stop_requested(stop: StopFlag) -> bool:
    """True once ``stop`` (an Event, a callable returning bool, or None = never) says so."""
    if stop is None:
        return False
    if isinstance(stop, threading.Event):
        return stop.is_set()
    return bool(stop())


def state_fields(y: list[float], on_ground: bool) -> dict[str, Any]:
    """The ``state`` topic's fields from a state list (NWU / FLU, layout of dynamics.py)."""
    q = (y[6], y[7], y[8], y[9])
    return {
        "pos_m": [y[0], y[1], y[2]],
        "vel_m_s": [y[3], y[4], y[5]],
        "quat_wxyz": list(q),
        "euler_rad": list(quat_to_euler(q)),
        "omega_body_rad_s": [y[10], y[11], y[12]],
        "rotor_rad_s": [y[13], y[14], y[15], y[16]],
        "on_ground": bool(on_ground),
    }


class BridgeServer(Protocol):
    """A bridge's transport, as ``serve_bridge`` runs it."""

    @property
    def address(self) -> tuple[str, int]:
        """Where it listens (host, port)."""
        ...

    def serve_once(self, stop: StopFlag) -> None:
        """One turn: handle what comes, seeing ``stop`` within about 0.1 s of wall time."""
        ...

    def counters(self) -> dict[str, int]:
        """The link's counters."""
        ...

    def close(self) -> None:
        """Stop listening."""
        ...


def serve_bridge(server: BridgeServer, stop: StopFlag,
                 on_listening: Callable[[tuple[str, int]], None] | None = None
                 ) -> dict[str, int]:
    """The bridges' one serving loop: ``server.serve_once`` until ``stop``; returns the
    counters. ``on_listening(address)`` is called first (tests listen on port 0)."""
    if on_listening is not None:
        on_listening(server.address)
    try:
        while not stop_requested(stop):
            server.serve_once(stop)
    finally:
        server.close()
    return server.counters()
