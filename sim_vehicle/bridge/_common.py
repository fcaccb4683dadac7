"""Small pieces both bridges share: optional telemetry and the state sample."""

from __future__ import annotations

from typing import Any, Protocol

from qfsitl.math.rotations import quat_to_euler

__all__ = ["NullTelemetry", "TelemetryLike", "state_fields"]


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

    def wants(self, topic: str) -> bool:
        """Nothing goes out: no sample is built."""
        return False

    def publish_status(self, t_sim_s: float, counters: Any = None, link: Any = None) -> None:
        """Drop a status sample."""

    def close(self) -> None:
        """Nothing to release."""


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
