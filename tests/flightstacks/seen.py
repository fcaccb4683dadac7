"""What the flight stack's ground station has seen: the newest state of the stack (``Seen``)
and the one function that updates it from each received message (``observe``).

Simulated time comes from the stack's own messages (``time_boot_ms`` / ``time_usec``; both
stacks run on the bridge's clock). Truth is the bridge's state as the stack hands it back
(PX4 HIL_STATE_QUATERNION, ArduPilot SIM_STATE) in metres (north, east, up) from its first
sample; the estimate is the stack's LOCAL_POSITION_NED as (north, east, up).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from qfsitl.mavlink.state_link import ARMED_FLAG

EARTH_RADIUS_M = 6_371_000.0
MAV_SYS_STATUS_PREARM_CHECK = 0x10000000
EKF_POS_HORIZ_ABS = 16
EKF_POS_VERT_ABS = 32
EKF_CONST_POS_MODE = 128


@dataclass
class Seen:
    """The newest state of the stack as received, plus the records the report needs."""

    t_s: float = 0.0  # simulated time (the stack's clock)
    heartbeat: Any = None
    armed: bool = False
    custom_mode: int = 0
    health: int = 0
    ekf_flags: int = 0
    landed_state: int = 0
    truth: tuple[float, float, float] | None = None  # (north, east, up) m from the origin
    truth_origin: tuple[float, float, float] | None = None  # lat deg, lon deg, alt m
    est: tuple[float, float, float] | None = None  # LOCAL_POSITION_NED as (north, east, up)
    est_speed_m_s: float | None = None  # LOCAL_POSITION_NED: |(vx, vy, vz)|
    att: tuple[float, ...] | None = None  # ATTITUDE: roll, pitch, yaw, rates (rad, rad/s)
    gpos: tuple[float, float, float] | None = None  # GLOBAL_POSITION_INT lat, lon deg, alt m
    texts: list[tuple[float, int, str]] = field(default_factory=list)
    events: list[tuple[float, int]] = field(default_factory=list)
    acks: list[tuple[float, int, int]] = field(default_factory=list)
    params: dict[str, float] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    firsts: dict[str, float] = field(default_factory=dict)  # condition -> first sim time
    watchers: list[Callable[[Seen, str], None]] = field(default_factory=list)
    track: list[list[float]] = field(default_factory=list)  # [t, n, e, up] true, 5 Hz
    changes: list[tuple[float, str, Any]] = field(default_factory=list)  # EKF flags, home

    def first(self, name: str) -> None:
        """Record the first simulated time ``name`` held."""
        self.firsts.setdefault(name, round(self.t_s, 3))

    def set_truth(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        """A true position: to metres (north, east, up) from the first one."""
        if self.truth_origin is None:
            self.truth_origin = (lat_deg, lon_deg, alt_m)
        lat0, lon0, alt0 = self.truth_origin
        n = math.radians(lat_deg - lat0) * EARTH_RADIUS_M
        e = math.radians(lon_deg - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
        self.truth = (n, e, alt_m - alt0)
        if not self.track or self.t_s - self.track[-1][0] >= 0.2:
            self.track.append([round(self.t_s, 3), round(n, 3), round(e, 3),
                               round(alt_m - alt0, 3)])


def observe(seen: Seen, m: Any, stack: str) -> None:
    """Update ``seen`` from one message of the stack."""
    kind = m.get_type()
    seen.counts[kind] = seen.counts.get(kind, 0) + 1
    tb = getattr(m, "time_boot_ms", None)
    if isinstance(tb, int) and tb > 0:
        seen.t_s = max(seen.t_s, tb * 1e-3)
    if kind == "HEARTBEAT":
        seen.heartbeat = m
        seen.armed = bool(m.base_mode & ARMED_FLAG)
        seen.custom_mode = m.custom_mode
    elif kind == "SYS_STATUS":
        seen.health = m.onboard_control_sensors_health
        if m.onboard_control_sensors_health & MAV_SYS_STATUS_PREARM_CHECK:  # PX4: health only
            seen.first("prearm_ok")
    elif kind in ("EKF_STATUS_REPORT", "ESTIMATOR_STATUS"):
        if m.flags != seen.ekf_flags:
            seen.changes.append((round(seen.t_s, 3), "ekf_flags", m.flags))
        seen.ekf_flags = m.flags
        # ArduPilot's CONST_POS_MODE means "no GPS"; PX4 sets it whenever it fuses its fake
        # position on the ground at rest (ekf_helper.cpp: fake_pos || valid_fake_pos), GPS
        # or not: there an absolute horizontal and vertical position is the sign
        if stack == "ardupilot":
            ok = m.flags & EKF_POS_HORIZ_ABS and not m.flags & EKF_CONST_POS_MODE
        else:
            ok = m.flags & EKF_POS_HORIZ_ABS and m.flags & EKF_POS_VERT_ABS
        if ok:
            seen.first("ekf_pos_abs")
    elif kind == "EXTENDED_SYS_STATE":
        seen.landed_state = m.landed_state
    elif kind == "GLOBAL_POSITION_INT":
        seen.gpos = (m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3)
        if stack == "px4":  # PX4 sends it once its EKF has a global position
            seen.first("global_position")
    elif kind == "ATTITUDE":
        seen.att = (m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed)
    elif kind == "LOCAL_POSITION_NED":
        seen.est = (m.x, m.y, -m.z)
        seen.est_speed_m_s = math.sqrt(m.vx * m.vx + m.vy * m.vy + m.vz * m.vz)
    elif kind == "HIL_STATE_QUATERNION":
        seen.t_s = max(seen.t_s, m.time_usec * 1e-6)
        seen.set_truth(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3)
    elif kind == "SIM_STATE":
        lat_int = getattr(m, "lat_int", 0)
        lon_int = getattr(m, "lon_int", 0)
        if lat_int or lon_int:
            seen.set_truth(lat_int * 1e-7, lon_int * 1e-7, m.alt)
        else:  # older stacks: float degrees (≈ 0.4 m resolution)
            seen.set_truth(m.lat, m.lon, m.alt)
    elif kind == "STATUSTEXT":
        seen.texts.append((round(seen.t_s, 3), m.severity, m.text))
        low = m.text.lower()
        if "using gps" in low:
            seen.first("ekf_using_gps")
        if "pre-arm good" in low or "prearm good" in low:
            seen.first("prearm_text")
    elif kind in ("HOME_POSITION", "GPS_GLOBAL_ORIGIN"):
        alt_m = round(m.altitude * 1e-3, 3)
        if not any(k == kind and v == alt_m for _, k, v in seen.changes):
            seen.changes.append((round(seen.t_s, 3), kind, alt_m))
    elif kind == "PARAM_VALUE":
        seen.params[m.param_id] = m.param_value
    elif kind == "COMMAND_ACK":
        seen.acks.append((round(seen.t_s, 3), m.command, m.result))
    elif kind == "UNKNOWN_410":  # PX4 EVENT: id is the first uint32 of the payload
        payload = bytes(getattr(m, "data", b"") or b"")
        if len(payload) >= 4:
            seen.events.append((round(seen.t_s, 3), int.from_bytes(payload[:4], "little")))
    for w in seen.watchers:
        w(seen, kind)
