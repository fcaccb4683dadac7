"""The offboard dies in flight: the vehicle fails safe, lands, disarms, and is flown again.

Processes on 127.0.0.1: ``qfsitl vehicle --lockstep``, ``qfsitl offboard`` hovering at 1 m
(tests/missions/hold_1m.yaml), killed with SIGKILL after 3 simulated seconds of flight, a
ground station (tests.gcs), then a new ``qfsitl offboard`` taking off from where the vehicle
landed (tests/missions/takeoff_1m.yaml).

In lockstep the vehicle's time stands still while it waits for the dead offboard: only its
wall-clock lockstep timeout (0.5 s) lets it run on, in real time, until the setpoints are
COM_OF_LOSS_T (0.5 s) of simulated time old and the failsafe lands it.

Once the offboard is dead, the test listens on the offboard's port itself: the vehicle sends
its state there every period (simulated time stamps) and its STATUSTEXTs in the same stream,
so the failsafe's moment and the descent are measured on the simulated clock, to the period.

One flight for the module: ``killed`` (the kill and the landing, as the ground station and
the offboard's port saw them), ``descent`` (that landing on the simulated clock) and
``reflown`` (the second offboard's flight, then the vehicle stopped); one test per behaviour.
"""

from __future__ import annotations

import functools
import json
import math
import os
import signal
import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.analysis.timeseries import read_csv
from qfsitl.compose.blocks import vehicle_params
from qfsitl.compose.closed_loop import simulate
from qfsitl.math.rotations import quat_to_euler
from qfsitl.mavlink.codec import MavCodec
from qfsitl.mavlink.ids import GCS_SYSID
from qfsitl.mavlink.ports import LOOPBACK, offboard_port
from qfsitl.mavlink.px4_modes import AutoSubMode, MainMode, encode_custom_mode
from qfsitl.mission import load_mission
from sim_vehicle.lockstep import VEHICLE_TIMEOUT_S
from tests.gcs import GroundStation, flying, mission_path, offboard, vehicle_counters
from tests.sitl import free_instance, stop, vehicle

#: tier (see pyproject.toml): real processes on loopback
pytestmark = pytest.mark.sitl

M = mavlink
HOLD = load_mission(mission_path("hold_1m.yaml"))  # the mission flown here
DT_S = 1.0 / HOLD.controller.rate_hz  # its control period
SETPOINT_TIMEOUT_S = 0.5  # COM_OF_LOSS_T, the vehicle's --failsafe-timeout default
LEVEL_PHASE_S = 0.5  # QFS_FS_LEVEL_T: level first, then descend
DESCEND_SPEED_M_S = 0.7  # qfsitl.control.onboard.OnboardAutopilot default (0.28 below 1 m)
FLOWN_BEFORE_KILL_S = 3.0
LEVEL_TOL_RAD = 0.02  # as test_sitl_gcs: hover keeps |roll|, |pitch| < 2 mrad
OPEN_LOOP_S = SETPOINT_TIMEOUT_S + DT_S  # the dead offboard's last command held this long
#: The onboard loop that levels (the mission's attitude design: ζ = 1, critically damped).
LEVEL_LOOP = HOLD.controller.attitude


def levelled_rad(tilt_rad: float, rate_rad_s: float, t_s: float) -> float:
    """What is left of a tilt (and its rate) ``t_s`` after a critically damped loop of
    ``LEVEL_LOOP``'s ωn took over: |θ0 + (θ̇0 + ωn θ0) t| e^(-ωn t)."""
    wn = LEVEL_LOOP.natural_frequency_rad_s
    return abs(tilt_rad + (rate_rad_s + wn * tilt_rad) * t_s) * math.exp(-wn * t_s)


@functools.cache
def open_loop_tilt_bound() -> tuple[float, float]:
    """(tilt [rad], rate [rad/s]) the vehicle can reach holding one command of the hover
    open loop for OPEN_LOOP_S, and the tilt it can reach while the failsafe brakes that rate.

    Per period of the in-process hover of hold_1m.yaml (before its step), per axis: the
    angle, plus the rate times OPEN_LOOP_S, plus half the command's angular acceleration
    U/J times OPEN_LOOP_S² (typically 0.2 rad, 0.72 rad at most); then braking from the rate
    reached, r = |rate| + |U/J| OPEN_LOOP_S, a critically damped loop overshoots by at most
    max_t r t e^(-ωn t) = r / (e ωn).
    """
    mission = load_mission(mission_path("hold_1m.yaml"))
    cols = simulate(mission, progress=False).columns
    params = vehicle_params(mission)
    sel = cols["t"] < mission.reference.steps[0].t_s
    tilt2 = np.zeros(int(np.sum(sel)))
    rate2 = np.zeros_like(tilt2)
    for angle, rate, torque, inertia in (("phi", "p", "U2", params.ixx_kg_m2),
                                         ("theta", "q", "U3", params.iyy_kg_m2)):
        acc = np.abs(cols[torque][sel]) / inertia
        r = np.abs(cols[rate][sel]) + acc * OPEN_LOOP_S
        th = (np.abs(cols[angle][sel]) + np.abs(cols[rate][sel]) * OPEN_LOOP_S
              + 0.5 * acc * OPEN_LOOP_S**2)
        th += r / (math.e * LEVEL_LOOP.natural_frequency_rad_s)
        tilt2 += th**2
        rate2 += r**2
    return float(np.sqrt(tilt2.max())), float(np.sqrt(rate2.max()))
AUTO_LAND_MODE = encode_custom_mode(MainMode.AUTO, AutoSubMode.LAND)  # PX4's AUTO.LAND
#: wall s beyond the lockstep's timeout that the vehicle is given to count an offboard gone
GONE_MARGIN_S = 1.5
FAILSAFE_TEXTS = ("Failsafe: offboard signal lost, landing", "Failsafe: descending",
                  "Failsafe: landed", "Landing detected: disarmed")


class OffboardPortListener(threading.Thread):
    """Receives what the vehicle sends to the offboard's port: states and texts, in order."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.sock = _bind_when_free(port)
        self.codec = MavCodec(GCS_SYSID)
        self.events: list[tuple[str, Any]] = []  # ("est", t_s) | ("truth", m) | ("text", s)
        self._done = threading.Event()

    def run(self) -> None:
        self.sock.settimeout(0.05)
        while not self._done.is_set():
            try:
                data = self.sock.recv(65535)
            except TimeoutError:
                continue
            for m in self.codec.decode(data):
                if m.get_type() == "ODOMETRY":
                    if m.estimator_type == M.MAV_ESTIMATOR_TYPE_MOCAP:
                        self.events.append(("truth", m))
                    else:
                        self.events.append(("est", m.time_usec * 1e-6))
                elif m.get_type() == "STATUSTEXT":
                    self.events.append(("text", m.text))

    def close(self) -> None:
        self._done.set()
        self.join(5.0)
        self.sock.close()


def _bind_when_free(port: int) -> socket.socket:
    limit = time.monotonic() + 10.0
    while True:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        try:
            s.bind((LOOPBACK, port))
            return s
        except OSError:
            s.close()
            if time.monotonic() > limit:
                raise
            time.sleep(0.005)


def _armed(m) -> bool:
    return bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)


def _index(msgs: list, start: int, mtype: str, pred: Any = None) -> int | None:
    """The first message of ``mtype`` (matching ``pred``) at or after ``start``, or None."""
    for i in range(start, len(msgs)):
        if msgs[i].get_type() == mtype and (pred is None or pred(msgs[i])):
            return i
    return None


#: what the ground station waits for after the kill, each after the one before: (name, type,
#: condition) and the wall time it may take (s; only a hung vehicle reaches them)
LANDING_SEQUENCE = (
    ("failsafe_text", "STATUSTEXT", lambda m: m.text == FAILSAFE_TEXTS[0], 10.0),
    ("failsafe_heartbeat", "HEARTBEAT", None, 5.0),
    ("landing", "EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_LANDING,
     10.0),
    ("disarmed", "HEARTBEAT", lambda m: not _armed(m), 30.0),
    ("landed_state", "EXTENDED_SYS_STATE", None, 5.0),
    ("landed_position", "LOCAL_POSITION_NED", None, 5.0),
    ("landed_heartbeat", "HEARTBEAT", None, 5.0),
)


def landing_sequence(msgs: list) -> dict[str, Any]:
    """The messages of ``LANDING_SEQUENCE`` found in ``msgs``, each after the one before
    (stops at the first one missing)."""
    found: dict[str, Any] = {}
    at = 0
    for name, mtype, pred, _ in LANDING_SEQUENCE:
        i = _index(msgs, at, mtype, pred)
        if i is None:
            break
        found[name] = msgs[i]
        at = i + 1
    return found


@dataclass
class Killed:
    """The flight up to the landing after the kill."""

    veh: Any
    gcs: GroundStation
    instance: int
    tmp: Path
    msgs: list  # what the ground station received since the kill
    events: list  # what the offboard's port received since the kill (OffboardPortListener)

    @property
    def sequence(self) -> dict[str, Any]:
        return landing_sequence(self.msgs)

    def texts(self) -> list[str]:
        return [m.text for m in self.msgs if m.get_type() == "STATUSTEXT"]


@pytest.fixture(scope="module")
def killed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Killed]:
    """hold_1m.yaml flown by an offboard killed after 3 simulated seconds; yielded once the
    ground station saw the landing sequence (or its wall time ran out), the vehicle on."""
    tmp_path = tmp_path_factory.mktemp("failsafe")
    n = free_instance()
    with (vehicle(tmp_path, n, mission=mission_path("hold_1m.yaml")) as veh,
          GroundStation(n) as gcs):
        # lockstep runs tens of times faster than real time: faster streams than QGC's
        # defaults, so that the short wall-clock moments of the flight are seen
        gcs.wait_for("HEARTBEAT", timeout_s=30.0)
        gcs.set_rate(M.MAVLINK_MSG_ID_HEARTBEAT, 20.0)
        gcs.set_rate(M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 20.0)
        gcs.set_rate(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50.0)
        gcs.set_rate(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 50.0)

        with offboard(tmp_path, n, "hold_1m.yaml") as (offb, _, _):
            gcs.wait_for("HEARTBEAT", flying, timeout_s=60.0)
            t_armed_ms = gcs.wait_for("LOCAL_POSITION_NED").time_boot_ms
            gcs.wait_for("LOCAL_POSITION_NED",
                         lambda m: m.time_boot_ms >= t_armed_ms + FLOWN_BEFORE_KILL_S * 1e3,
                         timeout_s=30.0)
            os.kill(offb.pid, signal.SIGKILL)
            offb.wait(10.0)
        listener = OffboardPortListener(offboard_port(n))
        listener.start()
        killed_from = len(gcs.received)
        try:
            limit = time.monotonic() + sum(step[-1] for step in LANDING_SEQUENCE)
            while time.monotonic() < limit:
                msgs = [m for _, m in gcs.received[killed_from:]]
                if len(landing_sequence(msgs)) == len(LANDING_SEQUENCE):
                    break
                gcs.recv(0.1)
        finally:
            listener.close()
        yield Killed(veh, gcs, n, tmp_path, [m for _, m in gcs.received[killed_from:]],
                     listener.events)


# --- the failsafe, as the ground station sees it -------------------------------------------


def test_the_ground_station_hears_the_failsafe_texts_in_order(killed: Killed) -> None:
    texts = killed.texts()
    assert [t for t in texts if t in FAILSAFE_TEXTS] == list(FAILSAFE_TEXTS), texts


def test_the_failsafe_is_reported_critical_armed_in_auto_land(killed: Killed) -> None:
    hb = killed.sequence.get("failsafe_heartbeat")
    assert hb is not None, killed.texts()
    assert hb.system_status == M.MAV_STATE_CRITICAL and _armed(hb), hb
    assert hb.custom_mode == AUTO_LAND_MODE, hb  # reported as AUTO.LAND, like PX4


def test_the_vehicle_reports_landing_then_disarms(killed: Killed) -> None:
    seq = killed.sequence
    assert "landing" in seq and "disarmed" in seq, (sorted(seq), killed.texts())


def test_once_disarmed_it_is_on_the_ground_at_rest_and_standby(killed: Killed) -> None:
    seq = killed.sequence
    assert "landed_heartbeat" in seq, (sorted(seq), killed.texts())
    assert seq["landed_state"].landed_state == M.MAV_LANDED_STATE_ON_GROUND
    pos = seq["landed_position"]
    assert abs(pos.z) <= 1e-3 and abs(pos.vz) <= 1e-3, pos
    hb = seq["landed_heartbeat"]
    assert hb.system_status == M.MAV_STATE_STANDBY, hb  # failsafe over with the disarm


# --- the failsafe on the simulated clock (the offboard link, every period) -----------------


@dataclass
class Descent:
    """The vehicle's true state after the kill, on the simulated clock."""

    t_first: float  # the first estimate sent to the dead offboard, s (~ last answer + 2 dt)
    t_fs: float  # the last estimate before the failsafe's text, s
    t: np.ndarray
    z_up: np.ndarray
    vz_up: np.ndarray
    tilt: np.ndarray
    landed_at: tuple[float, float]  # paper frame (NWU), m

    @property
    def after(self) -> np.ndarray:
        return self.t >= self.t_fs

    @property
    def descending(self) -> np.ndarray:
        return self.t >= self.t_fs + LEVEL_PHASE_S


@pytest.fixture(scope="module")
def descent(killed: Killed) -> Descent:
    ev = killed.events
    t_first = next(e[1] for e in ev if e[0] == "est")
    i_fs = next(i for i, e in enumerate(ev) if e == ("text", FAILSAFE_TEXTS[0]))
    t_fs = max(e[1] for e in ev[:i_fs] if e[0] == "est")
    truth = [e[1] for e in ev if e[0] == "truth"]
    euler = np.array([quat_to_euler((m.q[0], m.q[1], -m.q[2], -m.q[3])) for m in truth])
    return Descent(t_first, t_fs, t=np.array([m.time_usec * 1e-6 for m in truth]),
                   z_up=-np.array([m.z for m in truth]), vz_up=-np.array([m.vz for m in truth]),
                   tilt=np.hypot(euler[:, 0], euler[:, 1]),
                   landed_at=(truth[-1].x, -truth[-1].y))


def test_the_failsafe_starts_within_com_of_loss_t_of_the_last_setpoint(descent: Descent) -> None:
    d = descent
    assert 0.0 < d.t_fs - d.t_first <= SETPOINT_TIMEOUT_S + DT_S, (d.t_first, d.t_fs)


# Until the failsafe the vehicle held the dead offboard's last rotor speeds (see
# open_loop_tilt_bound): it tilts and drifts; the failsafe levels it within its LEVEL phase
# (the loop's ωn·LEVEL_PHASE_S = 13: 2e-5 of the tilt is left) and descends level, as level
# as a hover, drifting on with the velocity it had.


def test_the_tilt_stays_within_the_open_loop_bound(descent: Descent) -> None:
    max_tilt_rad, _ = open_loop_tilt_bound()
    tilt = descent.tilt[descent.after]
    assert np.max(tilt) <= max_tilt_rad, (np.max(tilt), max_tilt_rad)


def test_the_descent_is_level_after_the_level_phase(descent: Descent) -> None:
    max_tilt_rad, max_rate_rad_s = open_loop_tilt_bound()
    left_rad = levelled_rad(max_tilt_rad, max_rate_rad_s, LEVEL_PHASE_S)
    assert left_rad < 0.01 * LEVEL_TOL_RAD  # levelled: only the hover's wobble is left
    tilt = descent.tilt[descent.descending]
    assert np.all(tilt <= left_rad + LEVEL_TOL_RAD), np.max(tilt)


def test_the_descent_is_no_faster_than_the_descend_speed(descent: Descent) -> None:
    vz_up = descent.vz_up[descent.descending]
    assert np.all(vz_up >= -DESCEND_SPEED_M_S * 1.1), np.min(vz_up)


def test_the_vehicle_never_climbs_while_descending(descent: Descent) -> None:
    assert np.all(np.diff(descent.z_up[descent.descending]) <= 1e-4), "climbs during the descent"


def test_it_descends_from_the_hover_to_the_ground(descent: Descent) -> None:
    z_up = descent.z_up
    assert z_up[descent.after][0] >= 0.9 and z_up[-1] == 0.0, (z_up[descent.after][0], z_up[-1])


# --- a new offboard takes the vehicle again: arms, takes off, flies -----------------------


@dataclass
class Reflown:
    """The second offboard's flight, and the vehicle stopped after it."""

    again: list  # what the ground station received during it
    rc: int | None
    log: Path
    out: Path
    vehicle_rc: int


@pytest.fixture(scope="module")
def reflown(killed: Killed) -> Reflown:
    gcs = killed.gcs
    reacquired_from = len(gcs.received)
    with offboard(killed.tmp, killed.instance, "takeoff_1m.yaml", "--check",
                  name="offboard2") as (offb2, out2, log2):
        limit = time.monotonic() + 120.0
        while offb2.poll() is None and time.monotonic() < limit:
            gcs.recv(0.1)
        rc = offb2.poll()
    # the vehicle sees this offboard gone too before it is stopped: its lockstep waits
    # VEHICLE_TIMEOUT_S of wall time for the answer that no longer comes, then counts the
    # timeout (stopped at once, it sometimes had not yet: one timeout counted, not two)
    gcs.collect(VEHICLE_TIMEOUT_S + GONE_MARGIN_S)
    again = [m for _, m in gcs.received[reacquired_from:]]
    stop(killed.veh)
    return Reflown(again, rc, log2, out2, killed.veh.returncode)


def test_a_new_offboard_arms_and_flies_the_landed_vehicle(reflown: Reflown) -> None:
    assert reflown.rc == 0, reflown.log.read_text()
    again = reflown.again
    assert any(m.get_type() == "HEARTBEAT" and flying(m)
               and m.system_status == M.MAV_STATE_ACTIVE for m in again)
    # the height as the ground station saw it, from both position messages at 50 Hz of wall
    # time: the 12 s take-off flies in about 0.15 s (ci70: no GLOBAL_POSITION_INT at the
    # default rate came while it was up)
    heights_m = [m.relative_alt * 1e-3 for m in again if m.get_type() == "GLOBAL_POSITION_INT"]
    heights_m += [-m.z for m in again if m.get_type() == "LOCAL_POSITION_NED"]
    assert max(heights_m) >= 0.9, max(heights_m)


def test_the_vehicle_exits_0_when_stopped(reflown: Reflown) -> None:
    assert reflown.vehicle_rc == 0


# The takeoff starts on the ground, but where the failsafe landed the vehicle (it drifts with
# the velocity it had when levelled), not at the reference's start (0, 0, 0). So the early
# flight is a transient no tolerance of the paper applies to; what must hold: the whole
# mission flown (exit 0, complete), bounded (no overshoot above 10 %, never tipped over, never
# further from the reference's axis than where it started: the transient's tilt grows with
# the distance, 33 deg from 2.6 m and 46 deg from 4 m in-process), and at the reference (0, 0,
# 1 m) after the position loop's settling: within 2 cm (the Fig. 2 RMS tolerance of a 1 m
# step) from t = 8 s. In-process runs of takeoff_1m.yaml from 0.5 m, 2.6 m and 4 m off are
# within 1 mm by then.


def test_the_second_mission_is_flown_complete_and_passes_its_check(reflown: Reflown) -> None:
    metrics = json.loads((reflown.out / "metrics.json").read_text())
    assert metrics["complete"] and metrics["check"]["failures"] == []


def test_the_takeoff_from_where_it_landed_is_bounded(reflown: Reflown, descent: Descent
                                                     ) -> None:
    offset_m = math.hypot(*descent.landed_at)
    cols = read_csv(reflown.out / "timeseries.csv")
    assert cols["z"][0] == 0.0  # on the ground at the mission's t = 0
    assert np.max(cols["z"]) <= 1.1
    assert np.max(np.hypot(cols["phi"], cols["theta"])) <= math.radians(80.0)
    assert np.max(np.hypot(cols["x"], cols["y"])) <= offset_m + 0.05, offset_m


def test_the_takeoff_settles_at_the_reference(reflown: Reflown, descent: Descent) -> None:
    offset_m = math.hypot(*descent.landed_at)
    cols = read_csv(reflown.out / "timeseries.csv")
    late = cols["t"] >= 8.0
    err = np.hypot(np.hypot(cols["x"][late], cols["y"][late]), cols["z"][late] - 1.0)
    assert np.max(err) <= 0.02, (np.max(err), offset_m)


def test_the_vehicle_counts_one_lockstep_timeout_per_offboard_gone(
        reflown: Reflown, killed: Killed) -> None:
    counters = vehicle_counters(killed.tmp / "vehicle.log")
    # one lockstep timeout per offboard gone: the killed one, and the second at its end
    assert counters["lockstep_timeouts"] == 2, counters
    assert counters["refused_commands"] == 0, counters
