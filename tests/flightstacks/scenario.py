"""Fly a real flight stack on the bridged vehicle, as a ground station would, and measure it.

Runs **inside** a loopback-only network namespace (the stacks bind every interface); the
caller starts it as ``netns_prefix() + [python, -m, tests.flightstacks.scenario, ...]`` from
the repository root and reads the one JSON line it prints last on stdout.

What it does (``--stack ardupilot`` or ``px4``):

1. starts ``python -m qfsitl vehicle --bridge STACK --instance N --no-telemetry`` and waits
   until it holds its port (ArduPilot UDP 9002+10N, PX4 TCP 4560+N);
2. starts the stack (``qfsitl.runtime.flightstacks``): ArduCopter with copter.parm and
   ``sim_vehicle/data/ardupilot/qfsitl_plus.parm`` (``ardupilot_defaults``), home at sea
   level (``ARDUPILOT_HOME``), ``--speedup``; PX4 airframe none_iris with
   ``sim_vehicle/data/px4/qfsitl_plus.params`` + ``MIS_TAKEOFF_ALT``, lockstep,
   ``PX4_SIM_SPEED_FACTOR`` (which only stretches PX4's link-loss timeouts: in lockstep the
   pace is the bridge's and PX4's round trip);
3. connects with pymavlink (ArduPilot TCP 5760+10N, which it waits for before it starts;
   PX4's ground-station link, UDP 14550 from 18570+N), sends a GCS HEARTBEAT every simulated
   second (and at least every wall second), asks for the streams it needs with
   SET_MESSAGE_INTERVAL;
4. waits for the stack to be ready (pre-arm checks passed, EKF with an absolute horizontal
   position), arms, takes off to ``--alt`` (ArduCopter: MAV_CMD_NAV_TAKEOFF in GUIDED;
   PX4: MAV_CMD_NAV_TAKEOFF with MIS_TAKEOFF_ALT, then its AUTO.LOITER), holds ``--hold``
   simulated seconds, optionally flies a ``--step`` m step north (``fly_step``), lands
   (ArduCopter LAND mode, PX4 MAV_CMD_NAV_LAND) and waits for the stack to disarm by
   itself. Readiness is the GCS's business: PX4 passes its pre-arm checks before its EKF
   fuses GPS, so the scenario also waits for ESTIMATOR_STATUS / EKF_STATUS_REPORT to show
   an absolute horizontal position (or ArduPilot's "is using GPS", PX4's
   GLOBAL_POSITION_INT).

Measurements, simulated time from the stack's own messages (``time_boot_ms`` /
``time_usec``; both stacks run on the bridge's clock):

- **truth**: the bridge's true state as the stack hands it back: PX4 streams its ground
  truth (HIL_STATE_QUATERNION, i.e. what the bridge sent it), ArduPilot its SITL state
  (SIM_STATE, lat/lon as degE7 and alt in m, i.e. the JSON state). Heights are relative to
  the ground (the first sample), horizontal positions relative to the point of take-off.
- **estimate**: the stack's EKF (LOCAL_POSITION_NED) relative to its value when armed.
- hold window: from the first sample whose true height is within ``--reach-tol`` (5 cm) of
  ``--alt`` for ``--hold`` s: max |dz| (true height − alt), max horizontal distance from the
  position at the window's start and from the take-off point; the same for the estimate;
  where the max comes from (first sample, overshoot, second half, RMS); the stack's
  attitude over the window (max tilt, RMS body rate); its hover-thrust estimate after it.

Diagnostics: ``--ap-model quad`` flies ArduCopter's own SITL quad (no bridge) through the
same scenario, a baseline; ``--bridge-profile FILE`` runs the bridge under cProfile;
``--bridge-speed`` sets the bridge's ``--speed``; ``changes`` lists the EKF flag and
home/origin altitude changes, ``track`` the true position at 5 Hz.

The result line has ``ok`` (every phase passed), ``phase`` (the last one reached),
``error``, the times (``t_*_s``, simulated), wall times, the stack's status texts (ArduPilot
STATUSTEXT; PX4 has none: its events protocol ids and ``px4-commander check`` /
``px4-ekf2 status`` output), the bridge's counters and the log paths. Every process started
here is stopped by its pid (process group), also on errors, timeouts and SIGTERM; children
also get SIGKILL if this process dies (PR_SET_PDEATHSIG).

Run by hand (repository root)::

    unshare -n sh -c 'ip link set lo up && exec .venv/bin/python -m tests.flightstacks.scenario \
        --stack ardupilot --workdir /tmp/ap'
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink import mavutil

from qfsitl.mavlink.ardupilot_modes import CopterMode
from qfsitl.mavlink.ids import GCS_COMPID, GCS_SYSID
from qfsitl.mavlink.ports import (
    LOOPBACK,
    ardupilot_json_port,
    ardupilot_mavlink_port,
    gcs_port,
    px4_sim_port,
    tcp_url,
    udp_url,
)
from qfsitl.mavlink.px4_modes import AutoSubMode, MainMode, decode_custom_mode
from qfsitl.mavlink.state_link import ARMED_FLAG
from qfsitl.runtime import flightstacks as fs

ROOT = Path(__file__).resolve().parents[2]
EARTH_RADIUS_M = 6_371_000.0
RESULT_PREFIX = "SCENARIO_RESULT "

MAV_SYS_STATUS_PREARM_CHECK = 0x10000000
EKF_POS_HORIZ_ABS = 16
EKF_POS_VERT_ABS = 32
EKF_CONST_POS_MODE = 128


class ScenarioError(Exception):
    """A phase did not complete."""


# --- processes -----------------------------------------------------------------------------

def _die_with_parent() -> None:
    """In the child before exec: SIGKILL when this (the parent) process dies."""
    with contextlib.suppress(Exception):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def start_process(argv: list[str], log: Path, *, env: dict[str, str] | None = None,
                  cwd: Path | None = None) -> subprocess.Popen:
    """Start ``argv`` in its own session (process group = its pid), output to ``log``."""
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "wb") as out:
        return subprocess.Popen(argv, cwd=cwd, env={**os.environ, **(env or {})}, stdout=out,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True, preexec_fn=_die_with_parent)


def stop_process(proc: subprocess.Popen | None, timeout_s: float = 5.0) -> int | None:
    """SIGTERM to the process group of ``proc`` (its pid), SIGKILL after ``timeout_s``."""
    if proc is None:
        return None
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    # stragglers of the group (PX4's rcS helpers) once the leader is gone
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)
    return proc.returncode


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU time of a live process [s] (/proc/PID/stat), or None."""
    try:
        fields_ = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields_[11]) + int(fields_[12])) / os.sysconf("SC_CLK_TCK")


def port_taken(kind: int, port: int) -> bool:
    """True if 127.0.0.1:``port`` (SOCK_STREAM or SOCK_DGRAM) is bound by someone else."""
    s = socket.socket(socket.AF_INET, kind)
    try:
        s.bind((LOOPBACK, port))
    except OSError:
        return True
    finally:
        s.close()
    return False


def tail(path: Path, n: int = 40) -> list[str]:
    """The last ``n`` lines of a log (empty if missing)."""
    try:
        return path.read_text(errors="replace").splitlines()[-n:]
    except OSError:
        return []


# --- what the ground station has seen ------------------------------------------------------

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


class Gcs:
    """A pymavlink ground station: pumps messages, heartbeats, commands with acks."""

    def __init__(self, conn: Any, stack: str, seen: Seen, deadline_wall: float) -> None:
        self.conn = conn
        self.stack = stack
        self.seen = seen
        self.deadline_wall = deadline_wall
        self.target_sys = 1
        self.target_comp = 1
        self._hb_sim = -1.0
        self._hb_wall = 0.0

    def heartbeat(self) -> None:
        """GCS heartbeat at 1 Hz of simulated time and at least 1 Hz of wall time."""
        now = time.monotonic()
        if self.seen.t_s - self._hb_sim >= 1.0 or now - self._hb_wall >= 1.0:
            self._hb_sim, self._hb_wall = self.seen.t_s, now
            self.conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS,
                                         mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                         mavutil.mavlink.MAV_STATE_ACTIVE)

    def pump(self, wall_s: float = 0.05) -> None:
        """Receive and observe for up to ``wall_s`` of wall time."""
        end = time.monotonic() + wall_s
        while True:
            self.heartbeat()
            left = end - time.monotonic()
            m = self.conn.recv_match(blocking=True, timeout=max(0.0, min(left, 0.05)))
            if m is not None:
                if m.get_srcSystem() == self.target_sys and m.get_type() != "BAD_DATA":
                    observe(self.seen, m, self.stack)
                continue
            if time.monotonic() >= end:
                return

    def wait(self, what: str, pred: Callable[[], bool], sim_s: float,
             every: Callable[[], None] | None = None, every_sim_s: float = 1.0) -> None:
        """Pump until ``pred()``; ScenarioError after ``sim_s`` simulated seconds or at the
        wall deadline. ``every`` is called at once and every ``every_sim_s`` (retries)."""
        t0 = self.seen.t_s
        t_next = t0
        while not pred():
            if every is not None and self.seen.t_s >= t_next:
                every()
                t_next = self.seen.t_s + every_sim_s
            if self.seen.t_s - t0 > sim_s:
                raise ScenarioError(f"{what}: not within {sim_s:g} s of simulated time")
            if time.monotonic() > self.deadline_wall:
                raise ScenarioError(f"{what}: wall-clock deadline of the scenario passed")
            self.pump(0.02)

    def command(self, cmd: int, *params: float) -> None:
        """Send COMMAND_LONG (7 params, missing ones 0)."""
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(self.target_sys, self.target_comp, cmd, 0, *p)

    def command_acked(self, what: str, cmd: int, *params: float, sim_s: float = 30.0,
                      retry_sim_s: float = 2.0) -> float:
        """Send ``cmd`` until it is ACCEPTED (retrying every ``retry_sim_s``); its sim time."""
        n0 = len(self.seen.acks)

        def accepted() -> bool:
            return any(c == cmd and r == mavutil.mavlink.MAV_RESULT_ACCEPTED
                       for _, c, r in self.seen.acks[n0:])

        self.wait(what, accepted, sim_s, every=lambda: self.command(cmd, *params),
                  every_sim_s=retry_sim_s)
        return self.seen.t_s

    def set_interval(self, msg_id: int, rate_hz: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL (µs)."""
        self.command(mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / rate_hz)


# --- the flight -----------------------------------------------------------------------------

@dataclass
class Hold:
    """Errors over the hold window."""

    t_start: float | None = None
    start_truth: tuple[float, float, float] | None = None
    start_est: tuple[float, float, float] | None = None
    samples: int = 0
    max_dz_m: float = 0.0
    max_horiz_from_start_m: float = 0.0
    max_horiz_from_takeoff_m: float = 0.0
    est_max_dz_m: float = 0.0
    est_max_horiz_m: float = 0.0
    max_tilt_rad: float = 0.0
    rate_sq_sum: float = 0.0
    att_samples: int = 0
    yaw0: float | None = None
    max_yaw_dev_rad: float = 0.0
    dz: list[float] = field(default_factory=list)


def _horiz(a: tuple[float, float, float], b: tuple[float, float, float]) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def fly(gcs: Gcs, args: argparse.Namespace, result: dict[str, Any]) -> None:
    """The phases; fills ``result`` as it goes (``phase`` = the last one completed)."""
    seen, stack, alt = gcs.seen, args.stack, args.alt
    mav = mavutil.mavlink
    marks: dict[str, tuple[float, float]] = result.setdefault("marks", {})

    def mark(name: str) -> None:
        """(simulated, wall) time of a phase boundary; the bench's real-time factors."""
        marks[name] = (round(seen.t_s, 3), round(time.monotonic(), 3))

    # streams (resent until they arrive; the stacks drop requests while booting)
    streams = {"LOCAL_POSITION_NED": (32, 20.0), "ATTITUDE": (30, 20.0), "SYS_STATUS": (1, 2.0),
               "EXTENDED_SYS_STATE": (245, 2.0)}
    if stack == "ardupilot":
        streams.update({"SIM_STATE": (108, 20.0), "EKF_STATUS_REPORT": (193, 2.0),
                        "SYSTEM_TIME": (2, 2.0)})
    else:
        streams.update({"HIL_STATE_QUATERNION": (115, 20.0), "ESTIMATOR_STATUS": (230, 2.0)})
    # PX4's GCS link streams these at 50 Hz (px4-rc.mavlink): slowed down, the GCS shares
    # the CPU with the stack and the bridge. POSITION_TARGET_LOCAL_NED, GLOBAL_POSITION_INT,
    # ATTITUDE_QUATERNION, ATTITUDE_TARGET, SERVO_OUTPUT_RAW.
    slow = (85, 33, 31, 83, 36) if stack == "px4" else ()

    def request_streams() -> None:
        for mid in slow:
            gcs.set_interval(mid, 1.0)
        for name, (mid, hz) in streams.items():
            if seen.counts.get(name, 0) < 3:
                gcs.set_interval(mid, hz)

    gcs.wait("first heartbeat", lambda: seen.heartbeat is not None, sim_s=1e9)
    result["phase"] = "connected"
    mark("connected")

    required = ("LOCAL_POSITION_NED", "SYS_STATUS", "SIM_STATE" if stack == "ardupilot"
                else "HIL_STATE_QUATERNION")  # the others are reported when they come

    def need_streams() -> bool:
        return all(seen.counts.get(n, 0) >= 3 for n in required) and seen.truth is not None

    gcs.wait("streams", need_streams, sim_s=60.0, every=request_streams, every_sim_s=3.0)
    ground_truth = seen.truth
    result["phase"] = "streaming"

    def ready() -> bool:  # pre-arm checks passed and the EKF has an absolute position
        # (PX4: from ESTIMATOR_STATUS, GLOBAL_POSITION_INT only where that never comes)
        if stack == "ardupilot":
            ekf: tuple[str, ...] = ("ekf_pos_abs", "ekf_using_gps")
        elif seen.counts.get("ESTIMATOR_STATUS"):
            ekf = ("ekf_pos_abs",)
        else:
            ekf = ("global_position",)
        return "prearm_ok" in seen.firsts and any(k in seen.firsts for k in ekf)

    gcs.wait("pre-arm checks and EKF position", ready, sim_s=args.ready_timeout,
             every=request_streams, every_sim_s=3.0)
    result["t_ready_s"] = round(seen.t_s, 3)
    result["phase"] = "ready"
    mark("ready")
    if stack == "px4":
        result["px4_check_before_arm"] = px4_tool(args, "commander", "check")
        result["px4_ekf2_status"] = px4_tool(args, "ekf2", "status")

    if stack == "ardupilot":
        gcs.wait("GUIDED mode", lambda: seen.custom_mode == CopterMode.GUIDED, sim_s=20.0,
                 every=lambda: gcs.command(mav.MAV_CMD_DO_SET_MODE, 1, CopterMode.GUIDED),
                 every_sim_s=2.0)
        result["phase"] = "guided"
    t_arm_cmd = seen.t_s
    result["t_arm_ack_s"] = gcs.command_acked("arm", mav.MAV_CMD_COMPONENT_ARM_DISARM, 1,
                                              sim_s=60.0)
    gcs.wait("armed heartbeat", lambda: seen.armed, sim_s=5.0)
    result["arm_attempt_s"] = round(result["t_arm_ack_s"] - t_arm_cmd, 3)
    result["phase"] = "armed"
    takeoff_truth = seen.truth
    est0 = seen.est

    if stack == "ardupilot":
        gcs.command_acked("takeoff", mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt,
                          sim_s=10.0)
    else:
        nan = float("nan")
        gcs.command_acked("takeoff", mav.MAV_CMD_NAV_TAKEOFF, nan, 0, 0, nan, nan, nan, nan,
                          sim_s=10.0)
    t_takeoff = seen.t_s
    result["t_takeoff_cmd_s"] = round(t_takeoff, 3)
    result["phase"] = "taking off"

    def reached() -> bool:
        return seen.truth is not None and abs(seen.truth[2] - alt) <= args.reach_tol

    gcs.wait(f"reach {alt:g} m", reached, sim_s=args.climb_timeout)
    result["t_reached_s"] = round(seen.t_s, 3)
    result["climb_s"] = round(seen.t_s - t_takeoff, 3)
    result["phase"] = "reached"

    mark("hold_start")
    hold = Hold(t_start=seen.t_s, start_truth=seen.truth, start_est=seen.est)
    hold_mode = CopterMode.GUIDED if stack == "ardupilot" else None
    modes: set[int] = set()

    def sample(s: Seen, kind: str) -> None:
        if kind in ("SIM_STATE", "HIL_STATE_QUATERNION") and s.truth is not None:
            hold.samples += 1
            hold.max_dz_m = max(hold.max_dz_m, abs(s.truth[2] - alt))
            hold.max_horiz_from_start_m = max(hold.max_horiz_from_start_m,
                                              _horiz(s.truth, hold.start_truth))
            hold.max_horiz_from_takeoff_m = max(hold.max_horiz_from_takeoff_m,
                                                _horiz(s.truth, takeoff_truth))
            hold.dz.append(s.truth[2] - alt)
        elif kind == "LOCAL_POSITION_NED" and s.est is not None and est0 is not None:
            hold.est_max_dz_m = max(hold.est_max_dz_m, abs(s.est[2] - est0[2] - alt))
            if hold.start_est is not None:
                hold.est_max_horiz_m = max(hold.est_max_horiz_m, _horiz(s.est, hold.start_est))
        elif kind == "HEARTBEAT":
            modes.add(s.custom_mode)
        elif kind == "ATTITUDE" and s.att is not None:
            roll, pitch, yaw, p, q, r = s.att
            hold.att_samples += 1
            hold.max_tilt_rad = max(hold.max_tilt_rad, abs(roll), abs(pitch))
            hold.rate_sq_sum += p * p + q * q + r * r
            if hold.yaw0 is None:
                hold.yaw0 = yaw
            d = math.atan2(math.sin(yaw - hold.yaw0), math.cos(yaw - hold.yaw0))
            hold.max_yaw_dev_rad = max(hold.max_yaw_dev_rad, abs(d))

    seen.watchers.append(sample)
    t_hold_end = seen.t_s + args.hold
    gcs.wait("hold", lambda: seen.t_s >= t_hold_end, sim_s=args.hold + 5.0)
    seen.watchers.remove(sample)
    mark("hold_end")
    result["hold"] = {
        "window_s": args.hold, "samples": hold.samples, "max_dz_m": round(hold.max_dz_m, 4),
        "max_horiz_from_start_m": round(hold.max_horiz_from_start_m, 4),
        "max_horiz_from_takeoff_m": round(hold.max_horiz_from_takeoff_m, 4),
        "est_max_dz_m": round(hold.est_max_dz_m, 4),
        "est_max_horiz_m": round(hold.est_max_horiz_m, 4),
        "modes": sorted(modes), "armed_throughout": seen.armed,
        # the stack's attitude estimate over the window: how calm the hover is
        "max_tilt_deg": round(math.degrees(hold.max_tilt_rad), 2),
        "rms_rate_deg_s": round(math.degrees(math.sqrt(hold.rate_sq_sum / hold.att_samples)), 3)
        if hold.att_samples else None,
        "max_yaw_change_deg": round(math.degrees(hold.max_yaw_dev_rad), 2),
        # where the max comes from: the approach (the window opens at alt - reach_tol when
        # climbing), an overshoot, or the hover itself (the second half of the window)
        "dz_first_m": round(hold.dz[0], 4) if hold.dz else None,
        "overshoot_m": round(max(hold.dz), 4) if hold.dz else None,
        "rms_dz_m": round(math.sqrt(sum(d * d for d in hold.dz) / len(hold.dz)), 4)
        if hold.dz else None,
        "max_dz_second_half_m": round(max(abs(d) for d in hold.dz[len(hold.dz) // 2:]), 4)
        if hold.dz else None,
    }
    if stack == "px4":
        loiter = (MainMode.AUTO, AutoSubMode.LOITER)
        result["hold"]["loiter"] = all(decode_custom_mode(m) == loiter for m in modes)
    else:
        result["hold"]["guided"] = modes == {hold_mode}
    result["phase"] = "held"
    # the stack's own hover-thrust estimate after the hold (the thrust model's check:
    # m g / (4 b Ω_max²) = 0.189 for Table I)
    if stack == "ardupilot":
        seen.params.pop("MOT_THST_HOVER", None)
        gcs.wait("MOT_THST_HOVER", lambda: "MOT_THST_HOVER" in seen.params, sim_s=5.0,
                 every=lambda: gcs.conn.mav.param_request_read_send(
                     gcs.target_sys, gcs.target_comp, b"MOT_THST_HOVER", -1), every_sim_s=1.0)
        result["hover_thrust_learned"] = round(seen.params["MOT_THST_HOVER"], 4)
    else:
        result["px4_hover_thrust_estimate"] = px4_tool(args, "listener",
                                                       "hover_thrust_estimate")

    if args.step > 0:
        result["step"] = fly_step(gcs, args, result)
        result["phase"] = "stepped"

    if stack == "ardupilot":
        gcs.wait("LAND mode", lambda: seen.custom_mode == CopterMode.LAND, sim_s=10.0,
                 every=lambda: gcs.command(mav.MAV_CMD_DO_SET_MODE, 1, CopterMode.LAND),
                 every_sim_s=2.0)
    else:
        gcs.command_acked("land", mav.MAV_CMD_NAV_LAND, 0, 0, 0, float("nan"), float("nan"),
                          float("nan"), float("nan"), sim_s=10.0)
    t_land = seen.t_s
    result["phase"] = "landing"
    gcs.wait("touch down", lambda: seen.truth is not None and seen.truth[2] < 0.05,
             sim_s=args.land_timeout)
    result["t_touchdown_s"] = round(seen.t_s, 3)
    result["descent_s"] = round(seen.t_s - t_land, 3)
    gcs.wait("disarm", lambda: not seen.armed, sim_s=args.land_timeout)
    result["t_disarm_s"] = round(seen.t_s, 3)
    result["landed_truth_m"] = [round(x, 3) for x in seen.truth] if seen.truth else None
    result["landed_from_takeoff_m"] = round(_horiz(seen.truth, takeoff_truth), 3)
    result["ground_truth_m"] = ground_truth
    result["phase"] = "disarmed"
    mark("disarmed")
    rtf = {}
    for a, b in (("connected", "ready"), ("hold_start", "hold_end"), ("connected", "disarmed")):
        (s0, w0), (s1, w1) = marks[a], marks[b]
        rtf[f"{a}->{b}"] = round((s1 - s0) / (w1 - w0), 2) if w1 > w0 else None
    result["rtf_segments"] = rtf


def fly_step(gcs: Gcs, args: argparse.Namespace, result: dict[str, Any]) -> dict[str, Any]:
    """A ``--step`` m step north at constant height, by the stack's own position control
    (ArduCopter: GUIDED SET_POSITION_TARGET_LOCAL_NED; PX4: MAV_CMD_DO_REPOSITION in
    LOITER); the true response over ``--step-time`` s: overshoot, 10 cm settling time, the
    largest height change and tilt. How well the stack's loops fly this vehicle."""
    seen, mav, m = gcs.seen, mavutil.mavlink, args.step
    start = seen.truth
    assert start is not None and seen.est is not None
    t0 = seen.t_s
    if args.stack == "ardupilot":
        n, e, up = seen.est

        def send() -> None:
            gcs.conn.mav.set_position_target_local_ned_send(
                0, gcs.target_sys, gcs.target_comp, mav.MAV_FRAME_LOCAL_NED, 0b110111111000,
                n + m, e, -up, 0, 0, 0, 0, 0, 0, 0, 0)
    else:
        assert seen.gpos is not None
        lat, lon, alt = seen.gpos
        lat_t = lat + math.degrees(m / EARTH_RADIUS_M)

        def send() -> None:
            gcs.command(mav.MAV_CMD_DO_REPOSITION, -1, 1, 0, float("nan"), lat_t, lon, alt)
    send()
    rows: list[tuple[float, float, float, float]] = []  # t, north, |dz|, tilt

    def sample(s: Seen, kind: str) -> None:
        if kind in ("SIM_STATE", "HIL_STATE_QUATERNION") and s.truth is not None:
            tilt = max(abs(s.att[0]), abs(s.att[1])) if s.att else 0.0
            rows.append((s.t_s - t0, s.truth[0] - start[0], abs(s.truth[2] - start[2]), tilt))

    seen.watchers.append(sample)
    try:
        gcs.wait("step", lambda: seen.t_s - t0 >= args.step_time, sim_s=args.step_time + 5,
                 every=send if args.stack == "ardupilot" else None, every_sim_s=1.0)
    finally:
        seen.watchers.remove(sample)
    settled = None
    for t, north, _, _ in rows:
        if abs(north - m) > 0.1:
            settled = None
        elif settled is None:
            settled = t
    return {"step_m": m, "samples": len(rows),
            "overshoot_m": round(max(r[1] for r in rows) - m, 3) if rows else None,
            "t_settle_10cm_s": round(settled, 2) if settled is not None else None,
            "final_error_m": round(rows[-1][1] - m, 3) if rows else None,
            "max_dz_m": round(max(r[2] for r in rows), 3) if rows else None,
            "max_tilt_deg": round(math.degrees(max(r[3] for r in rows)), 1) if rows else None}


def px4_tool(args: argparse.Namespace, module: str, *cmd: str) -> str:
    """Output of ``px4/bin/px4-MODULE --instance N CMD`` (works inside the namespace)."""
    exe = fs.px4_dir() / "bin" / f"px4-{module}"
    try:
        r = subprocess.run([str(exe), "--instance", str(args.instance), *cmd],
                           capture_output=True, text=True, timeout=10)
        return (r.stdout + r.stderr).strip()[-4000:]
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"px4-{module} failed: {exc}"


# --- setup ---------------------------------------------------------------------------------

def px4_params(alt_m: float) -> dict[str, str]:
    """The shipped PX4 parameter file, plus the take-off altitude of this scenario."""
    return {**fs.px4_params(), "MIS_TAKEOFF_ALT": f"{alt_m:g}"}


def connect(args: argparse.Namespace, deadline_wall: float) -> Any:
    """The pymavlink connection to the stack's ground-station port, ardupilotmega dialect
    (a superset of common; importing ``qfsitl.mavlink`` pins common for the whole process,
    which would drop ArduPilot's EKF_STATUS_REPORT)."""
    if args.stack == "px4":
        return mavutil.mavlink_connection(udp_url(gcs_port()), source_system=GCS_SYSID,
                                          source_component=GCS_COMPID, dialect="ardupilotmega")
    port = ardupilot_mavlink_port(args.instance)
    last: Exception | None = None
    while time.monotonic() < deadline_wall:
        try:
            return mavutil.mavlink_connection(tcp_url(port), source_system=GCS_SYSID,
                                              source_component=GCS_COMPID, autoreconnect=False,
                                              dialect="ardupilotmega")
        except OSError as exc:  # not listening yet
            last = exc
            time.sleep(0.1)
    raise ScenarioError(f"ArduCopter never listened on tcp {port}: {last}")


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Start bridge and stack, fly, stop everything; the result dictionary."""
    wall0 = time.monotonic()
    deadline = wall0 + args.timeout
    work = Path(args.workdir).resolve()
    work.mkdir(parents=True, exist_ok=True)
    result: dict[str, Any] = {"stack": args.stack, "instance": args.instance, "ok": False,
                              "phase": "start", "error": None, "speedup": args.speedup,
                              "workdir": str(work)}
    if not fs.in_loopback_netns():
        result["error"] = "not inside a loopback-only network namespace: refusing to start"
        return result
    reason = fs.missing(args.stack)
    if reason:
        result["error"] = reason
        result["skipped"] = True
        return result
    seen = Seen()
    bridge = stack = None
    bridge_log, stack_log = work / "bridge.log", work / "stack.log"
    conn = None
    try:
        profile = ["-m", "cProfile", "-o", args.bridge_profile] if args.bridge_profile else []
        bridge_argv = [sys.executable, *profile, "-m", "qfsitl", "vehicle", "--bridge", args.stack,
                       "--instance", str(args.instance), "--no-telemetry",
                       "--speed", f"{args.bridge_speed or args.speedup:g}", *args.bridge_arg]
        if not args.ap_model:  # ArduPilot's own physics (a baseline): no bridge
            bridge = start_process(bridge_argv, bridge_log, cwd=ROOT,
                                   env={"PYTHONUNBUFFERED": "1"})
        kind, port = ((socket.SOCK_DGRAM, ardupilot_json_port(args.instance))
                      if args.stack == "ardupilot"
                      else (socket.SOCK_STREAM, px4_sim_port(args.instance)))
        while bridge is not None and not port_taken(kind, port):
            if bridge.poll() is not None or time.monotonic() > wall0 + 60:
                raise ScenarioError(f"bridge did not bind port {port}: "
                                    + "\n".join(tail(bridge_log)))
            time.sleep(0.05)
        result["bridge_start_wall_s"] = round(time.monotonic() - wall0, 2)
        if args.stack == "ardupilot":
            defaults = fs.ardupilot_defaults()  # copter.parm + the shipped one
            if args.parm:
                defaults = [*defaults[:-1], Path(args.parm)]
            cmd = fs.ardupilot_command(work / "ap", args.instance, defaults,
                                       speedup=args.speedup)
            if args.ap_model:  # e.g. "quad": ArduPilot's built-in SITL quad and copter.parm
                cmd.argv[cmd.argv.index(f"JSON:{LOOPBACK}")] = args.ap_model
                cmd.argv[cmd.argv.index("--defaults") + 1] = str(defaults[0])
        else:
            params = px4_params(args.alt)
            for kv in args.param:
                k, v = kv.split("=", 1)
                params[k] = v
            cmd = fs.px4_command(work / "px4", args.instance, params, speed=args.speedup)
        cmd.cwd.mkdir(parents=True, exist_ok=True)
        stack_log = cmd.log
        stack = start_process(cmd.argv, cmd.log, env=cmd.env, cwd=cmd.cwd)
        conn = connect(args, deadline)
        gcs = Gcs(conn, args.stack, seen, deadline)
        gcs.target_sys = 1 if args.stack == "ardupilot" else args.instance + 1
        t_fly = time.monotonic()
        fly(gcs, args, result)
        result["ok"] = True
        result["flight_wall_s"] = round(time.monotonic() - t_fly, 2)
    except ScenarioError as exc:
        result["error"] = str(exc)
    except Exception as exc:  # report, never leave processes behind
        result["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)  # stop everything, uninterrupted
        result["sim_s"] = round(seen.t_s, 3)
        result["wall_s"] = round(time.monotonic() - wall0, 2)
        if conn is not None:
            with contextlib.suppress(Exception):
                conn.close()
        if stack is not None and args.stack == "px4" and not result["ok"] and \
                stack.poll() is None:
            result["px4_check_at_failure"] = px4_tool(args, "commander", "check")
            result["px4_ekf2_status_at_failure"] = px4_tool(args, "ekf2", "status")
        cpu = {"scenario": round(time.process_time(), 2)}
        for name, proc in (("stack", stack), ("bridge", bridge)):
            if proc is not None and proc.poll() is None:
                cpu[name] = cpu_seconds(proc.pid)
        result["cpu_s"] = cpu  # where the CPU went (the stack's children not counted)
        result["stack_exit"] = stop_process(stack, 5.0)
        result["bridge_exit"] = stop_process(bridge, 5.0)
        result["firsts_s"] = seen.firsts
        result["texts"] = [f"{t:.2f} [{sev}] {txt}" for t, sev, txt in seen.texts][-80:]
        result["events"] = seen.events[-80:]
        result["acks"] = seen.acks[-40:]
        result["message_counts"] = seen.counts
        result["track"] = seen.track
        result["changes"] = seen.changes
        result["bridge_counters"] = bridge_counters(bridge_log)
        result["rtf"] = round(seen.t_s / result["wall_s"], 2) if result["wall_s"] else None
        result["logs"] = {"bridge": str(bridge_log), "stack": str(stack_log)}
        if not result["ok"]:
            result["stack_log_tail"] = tail(stack_log, 60)
            result["bridge_log_tail"] = tail(bridge_log, 20)
    return result


def bridge_counters(log: Path) -> dict[str, int] | None:
    """The counters ``qfsitl vehicle --bridge`` prints when it stops."""
    for line in reversed(tail(log, 20)):
        if " counters: " in line:
            with contextlib.suppress(ValueError):
                return json.loads(line.split(" counters: ", 1)[1])
    return None


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command line."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--stack", choices=("ardupilot", "px4"), required=True)
    p.add_argument("--instance", type=int, default=0)
    p.add_argument("--workdir", required=True)
    p.add_argument("--speedup", type=float, default=1.0,
                   help="ArduPilot --speedup / PX4_SIM_SPEED_FACTOR (and the bridge's --speed)")
    p.add_argument("--alt", type=float, default=2.0, help="take-off altitude, m")
    p.add_argument("--hold", type=float, default=10.0, help="hold window, simulated s")
    p.add_argument("--reach-tol", type=float, default=0.05,
                   help="the hold starts when the true height is this close to --alt, m")
    p.add_argument("--step", type=float, default=0.0,
                   help="after the hold, a step of this many m north (0: none)")
    p.add_argument("--step-time", type=float, default=10.0, help="its window, simulated s")
    p.add_argument("--ready-timeout", type=float, default=120.0, help="simulated s")
    p.add_argument("--climb-timeout", type=float, default=30.0, help="simulated s")
    p.add_argument("--land-timeout", type=float, default=30.0, help="simulated s")
    p.add_argument("--timeout", type=float, default=240.0, help="wall s for everything")
    p.add_argument("--ap-model", default=None,
                   help="ArduPilot: fly this built-in SITL model (e.g. quad) with copter.parm "
                        "only, no bridge: the stack's own baseline for the same scenario")
    p.add_argument("--parm", default=None, help="ArduCopter parameter file instead of ours")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="extra PX4 parameter (repeatable)")
    p.add_argument("--bridge-speed", type=float, default=None,
                   help="the bridge's --speed (PX4: freewheel pace before lockstep); default "
                        "--speedup")
    p.add_argument("--bridge-profile", default=None, metavar="FILE",
                   help="run the bridge under cProfile, statistics to FILE")
    p.add_argument("--bridge-arg", action="append", default=[],
                   help="extra argument for qfsitl vehicle (repeatable)")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """Run the scenario; print the result line; 0 if every phase passed."""
    args = parse_args(argv)

    def on_term(signum: int, _frame: object) -> None:
        raise ScenarioError(f"signal {signum}")

    signal.signal(signal.SIGTERM, on_term)
    result = run(args)
    print(RESULT_PREFIX + json.dumps(result), flush=True)
    return 0 if result["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
