"""Message-interval scheduler of the ground-station link (pure, simulated time).

One interval per message id. Defaults follow the project brief for a GCS link (PX4's
``MAVLINK_MODE_NORMAL`` in ``mavlink_main.cpp`` streams ATTITUDE 15 Hz,
ATTITUDE_QUATERNION 10 Hz, GLOBAL_POSITION_INT 5 Hz, LOCAL_POSITION_NED 1 Hz, GPS_RAW_INT
1 Hz, SYS_STATUS 1 Hz, EXTENDED_SYS_STATE 1 Hz, HOME_POSITION 0.5 Hz; we stream the
attitude and position a little faster because loopback bandwidth is free).

``MAV_CMD_SET_MESSAGE_INTERVAL`` semantics (param2, microseconds): ``0`` restores the
default, ``-1`` disables, ``> 0`` sets the interval. ``due(t_s)`` returns the ids to send now,
in a fixed order (HEARTBEAT first); a stream that falls behind is re-phased, never bursts.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

from pymavlink.dialects.v20 import common as mavlink

#: Default GCS-link rates [Hz] per message id.
DEFAULT_GCS_RATES_HZ: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 20.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 20.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
}

#: Ids that may be enabled on request although they are off by default.
OPTIONAL_STREAM_IDS: frozenset[int] = frozenset(
    {
        mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION,
        mavlink.MAVLINK_MSG_ID_HIL_SENSOR,
    }
)

#: Shortest interval accepted [s] (1 kHz).
MIN_INTERVAL_S = 0.001


class StreamScheduler:
    """Per-message-id intervals and their next due times, all in simulated seconds."""

    def __init__(
        self,
        defaults_hz: Mapping[int, float] | None = None,
        optional_ids: Iterable[int] = OPTIONAL_STREAM_IDS,
    ) -> None:
        rates = dict(DEFAULT_GCS_RATES_HZ if defaults_hz is None else defaults_hz)
        self._default_s: dict[int, float | None] = {
            mid: (1.0 / hz if hz > 0 else None) for mid, hz in rates.items()
        }
        for mid in optional_ids:
            self._default_s.setdefault(mid, None)
        self._interval_s: dict[int, float | None] = dict(self._default_s)
        self._next_t_s: dict[int, float | None] = dict.fromkeys(self._default_s)

    def supported(self, msg_id: int) -> bool:
        """True if this scheduler knows the message id (default or optional stream)."""
        return msg_id in self._default_s

    def interval_s(self, msg_id: int) -> float | None:
        """Current interval [s], or None if the stream is off or unknown."""
        return self._interval_s.get(msg_id)

    def interval_us(self, msg_id: int) -> int:
        """Interval as MESSAGE_INTERVAL reports it [us]: -1 off, 0 unknown id."""
        if msg_id not in self._interval_s:
            return 0
        iv = self._interval_s[msg_id]
        return -1 if iv is None else round(iv * 1e6)

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        """Apply MAV_CMD_SET_MESSAGE_INTERVAL (0 default, -1 off, > 0 interval [us]).

        Returns False (nothing changed) for an unknown id or an invalid interval.
        """
        if msg_id not in self._default_s or not math.isfinite(interval_us):
            return False
        if interval_us == 0:
            new = self._default_s[msg_id]
        elif interval_us == -1:
            new = None
        elif interval_us > 0:
            new = max(interval_us * 1e-6, MIN_INTERVAL_S)
        else:
            return False
        self._interval_s[msg_id] = new
        self._next_t_s[msg_id] = None  # send at the next due() and re-phase from there
        return True

    def set_rate_hz(self, msg_id: int, rate_hz: float) -> bool:
        """Convenience: set a rate [Hz] (<= 0 disables)."""
        return self.set_interval(msg_id, 1e6 / rate_hz if rate_hz > 0 else -1)

    def due(self, t_s: float) -> list[int]:
        """Message ids to send at simulated time ``t_s`` [s]; advances their due times."""
        out: list[int] = []
        nxt = self._next_t_s
        for mid, iv in self._interval_s.items():
            if iv is None:
                continue
            t_next = nxt[mid]
            if t_next is None or t_s >= t_next:
                out.append(mid)
                t_next = t_s + iv if t_next is None else t_next + iv
                if t_next <= t_s:  # fell behind (or time jumped): re-phase, no burst
                    t_next = t_s + iv
                nxt[mid] = t_next
        return out

    def active(self) -> dict[int, float]:
        """Enabled streams and their rates [Hz]."""
        return {mid: 1.0 / iv for mid, iv in self._interval_s.items() if iv is not None}
