"""ArduCopter's external navigation from the bridge: the paper's position sensor as EKF3's
position and velocity source, as PX4's ``paper`` profile has it as EKF2's vision.

SITL makes ArduCopter's GPS itself, and EKF3 weights a GPS fix less the harder the vehicle
accelerates (``AP_NavEKF3_PosVelFusion.cpp``: position variance + (0.05 · |a|)², velocity
likewise), so through Fig. 3's 55° tilts it integrates its IMU almost alone and comes out
45-95 mm behind the vehicle (docs/flight-stacks.md). An external navigation fix carries its
own variance, with no such term: the bridge sends the paper's position sensor (the
mission's ``sensors.position_std_m``, ``Environment.position``) as MAVLink ``ODOMETRY`` on
a serial port of SITL's (``ardupilot_mavlink_port(N, EXTNAV_SERIAL)``, TCP, SITL listens;
we connect), stamped with the simulated time of the state it carries.

Checked against ArduPilot ``46ae78597c``:

- ``GCS_MAVLINK::handle_odometry``: ``frame_id`` must be MAV_FRAME_LOCAL_FRD and
  ``child_frame_id`` MAV_FRAME_BODY_FRD (else ignored); position x, y, z as given (SITL's
  local frame is NED from home, ours too); velocity in the child frame, rotated to NED with
  ``q``; ``pose_covariance[0]`` NaN ⇒ the error is ``VISO_POS_M_NSE``
  (``AP_VisualOdom_MAV``: ``constrain(posErr, VISO_POS_M_NSE, 100)``); the stamp goes
  through the link's jitter correction (``correct_offboard_timestamp_usec_to_ms``, ms).
- ``NavEKF3_core::writeExtNavData``/``writeExtNavVelData``: one fix per
  ``extNavIntervalMin_ms`` = 20 ms at most (a closer one is dropped), stamped
  − ``VISO_DELAY_MS`` − half the filter step; fused with variance posErr² (floored at
  0.01 m) — no manoeuvre term.

One part: ``ExtNavLink`` (no sockets: when a fix is due, its frame) and ``ExtNavSender``
(the TCP transport at the edge: connect, send, drain what SITL sends back, count).
"""

from __future__ import annotations

import math
import socket
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.codec import MavCodec
from qfsitl.mavlink.frames import quat_nwu_flu_to_ned_frd, rotate_world_to_body, vec_flu_to_frd
from qfsitl.mavlink.ids import ARDUPILOT_SYSID, EXTNAV_COMPID
from qfsitl.mavlink.ports import LOOPBACK, ardupilot_mavlink_port
from sim_vehicle.bridge.environment import Environment
from sim_vehicle.bridge.rates import ARDUPILOT_EXTNAV_RATE_HZ
from sim_vehicle.bridge.rates import ARDUPILOT_EXTNAV_SERIAL as EXTNAV_SERIAL

#: wall seconds between connection attempts while SITL's port is not up yet
RECONNECT_S = 0.5
COUNTER_NAMES: tuple[str, ...] = ("extnav_sent", "extnav_connects", "extnav_send_errors",
                                  "extnav_bytes_in")


@dataclass
class ExtNavLink:
    """The fixes, no sockets: ``frame(t_s, y)`` is the ODOMETRY frame due at the simulated
    time ``t_s`` [s] for the vehicle state ``y`` (NWU/FLU, ``Vehicle.y``), or None."""

    environment: Environment
    rate_hz: float = ARDUPILOT_EXTNAV_RATE_HZ

    def __post_init__(self) -> None:
        self.codec = MavCodec(ARDUPILOT_SYSID, EXTNAV_COMPID)
        self.period_us = round(1e6 / self.rate_hz)
        self.next_us = 0

    def frame(self, t_s: float, y: list[float]) -> bytes | None:
        """The fix at ``t_s`` if one is due (at most one per ``rate_hz`` period; a clock that
        went back, SITL's physics reset, starts the schedule again)."""
        t_us = round(t_s * 1e6)
        if t_us < self.next_us - self.period_us:
            self.next_us = t_us
        if t_us < self.next_us:
            return None
        self.next_us = t_us + self.period_us
        return self.codec.pack(odometry_frd(t_us, self.environment, y))


def odometry_frd(t_us: int, environment: Environment, y: list[float]
                 ) -> mavlink.MAVLink_odometry_message:
    """ODOMETRY as ArduPilot reads it: the position sensor's NED position from home [m],
    its velocity in body FRD [m/s], the true attitude (FRD → NED) and rates [rad/s]; no
    covariance (``VISO_POS_M_NSE``/``VISO_VEL_M_NSE`` say it), quality 100."""
    fix = environment.position(y)
    q_ned_frd = quat_nwu_flu_to_ned_frd((y[6], y[7], y[8], y[9]))
    vx, vy, vz = rotate_world_to_body(q_ned_frd, fix.vel_ned_m_s)
    p, q, r = vec_flu_to_frd((y[10], y[11], y[12]))
    pn, pe, pd = fix.pos_ned_m
    nan = [math.nan] * 21
    return mavlink.MAVLink_odometry_message(
        t_us, mavlink.MAV_FRAME_LOCAL_FRD, mavlink.MAV_FRAME_BODY_FRD, pn, pe, pd,
        list(q_ned_frd), vx, vy, vz, p, q, r, nan, nan, 0, mavlink.MAV_ESTIMATOR_TYPE_VISION,
        100)


class ExtNavSender:
    """The TCP transport: connects to SITL's ``EXTNAV_SERIAL`` port of ``instance`` (or
    ``port``: tests), again every ``RECONNECT_S`` of wall time until it is up; sends each
    due fix; reads and drops what SITL sends on it (its heartbeats). Never raises."""

    def __init__(self, link: ExtNavLink, instance: int = 0, port: int | None = None) -> None:
        self.link = link
        self.address = (LOOPBACK, ardupilot_mavlink_port(instance, EXTNAV_SERIAL)
                        if port is None else port)
        self.sock: socket.socket | None = None
        self._next_try = 0.0
        self.counters: dict[str, int] = dict.fromkeys(COUNTER_NAMES, 0)

    def after_step(self, t_s: float, y: list[float]) -> None:
        """Send the fix due at ``t_s`` (the state the next reply carries), if connected."""
        data = self.link.frame(t_s, y)
        if data is None:
            return
        sock = self.sock or self._connect()
        if sock is None:
            return
        try:
            sock.sendall(data)
        except OSError:  # SITL gone, or its port not read (a full buffer): connect again
            self.counters["extnav_send_errors"] += 1
            self.close()
            return
        self.counters["extnav_sent"] += 1
        self._drain(sock)

    def _connect(self) -> socket.socket | None:
        now = time.monotonic()
        if now < self._next_try:
            return None
        self._next_try = now + RECONNECT_S
        try:
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        except OSError:  # no descriptor left: try again later
            return None
        try:
            s.settimeout(0.05)
            s.connect(self.address)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            s.setblocking(False)
        except OSError:
            s.close()
            return None
        self.counters["extnav_connects"] += 1
        self.sock = s
        return s

    def _drain(self, sock: socket.socket) -> None:
        """Read and drop what SITL sent; its end of the connection closed or reset: close."""
        while True:
            try:
                got = sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                got = b""
            if not got:
                self.close()
                return
            self.counters["extnav_bytes_in"] += len(got)

    def close(self) -> None:
        """Close the connection (the next due fix connects again)."""
        if self.sock is not None:
            self.sock.close()
            self.sock = None
