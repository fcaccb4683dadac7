"""The one ground-station client of the tests, and a background offboard.

``GroundStation`` is pymavlink's ``mavutil`` on udp ``gcs_port(N)`` on the loopback (system 255,
component 190, as QGroundControl), sending its HEARTBEAT at 1 Hz while it listens, like QGC does
(``heartbeat_hz=None``: a silent listener). It keeps every message of the vehicle (system 1;
``vehicle_sysid=None``: of any system) with its wall-clock arrival time; with a signing key it signs
what it sends and checks what it receives (``mavutil.setup_signing``). ``listening()`` receives in a
background thread (while the test waits on a process instead). Given a connection of its own
(``conn``), it speaks on that one: ``tests.flightstacks.stack_gcs`` builds the flight stacks' ground
station on it.

``offboard`` runs ``qfsitl offboard`` in the background (``tests.sitl.process``: stopped by
its pid at the end, whatever happens).
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

import qfsitl.mavlink  # sets MAVLINK20=1, read by mavutil when a connection sets its dialect
from qfsitl.mavlink.ids import DEFAULT_COMPID, GCS_COMPID, GCS_SYSID
from qfsitl.mavlink.ports import LOOPBACK, gcs_port
from qfsitl.mavlink.px4_modes import MainMode, encode_custom_mode
from tests.sitl import MISSIONS, NO_PLOTS, TEST_SYSID, process, qfsitl

VEHICLE_SYSID = TEST_SYSID  # the system tests.sitl.vehicle pins
VEHICLE_COMPID = DEFAULT_COMPID
OFFBOARD_MODE = encode_custom_mode(MainMode.OFFBOARD)  # PX4 custom_mode of OFFBOARD
TEST_MISSIONS = Path(__file__).resolve().parent / "missions"

Predicate = Callable[[Any], bool]


class GroundStation:
    """A QGroundControl-like MAVLink 2 client of the vehicle's ground-station link."""

    def __init__(self, instance: int | None = None, heartbeat_hz: float | None = 1.0,
                 signing_key: bytes | None = None, *, vehicle_sysid: int | None = VEHICLE_SYSID,
                 conn: Any = None) -> None:
        """Listen on ``gcs_port(instance)`` (GCS_PORT + N), or speak on ``conn``."""
        if conn is None:
            assert instance is not None, "an instance or a connection"
            conn = mavutil.mavlink_connection(
                f"udpin:{LOOPBACK}:{gcs_port(instance)}", source_system=GCS_SYSID,
                source_component=GCS_COMPID, dialect="common")
        self.conn = conn
        if signing_key is not None:  # pymavlink's own signing, as a pymavlink user sets it up
            self.conn.setup_signing(signing_key, sign_outgoing=True)
        self.mav = self.conn.mav
        self.vehicle_sysid = vehicle_sysid
        self.received: list[tuple[float, Any]] = []  # (wall arrival time, message)
        self._hb_period_s = None if heartbeat_hz is None else 1.0 / heartbeat_hz
        self._hb_next = 0.0

    def close(self) -> None:
        """Release the socket."""
        self.conn.close()

    def __enter__(self) -> GroundStation:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # --- receiving -----------------------------------------------------------------------

    def _heartbeat(self) -> None:
        if self._hb_period_s is None:
            return
        now = time.monotonic()
        if now >= self._hb_next and self._peer_known():
            self._hb_next = now + self._hb_period_s
            self.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                    mavlink.MAV_STATE_ACTIVE)

    def _peer_known(self) -> bool:
        """True once the vehicle has written to us (mavutil's udpin then replies to it)."""
        return bool(getattr(self.conn, "clients", None) or getattr(self.conn, "last_address",
                                                                       None))

    def recv(self, timeout_s: float) -> Any | None:
        """The vehicle's next message (None if none within ``timeout_s``); heartbeats go
        out meanwhile."""
        limit = time.monotonic() + timeout_s
        while True:
            self._heartbeat()
            left = limit - time.monotonic()
            if left <= 0.0:
                return None
            m = self.conn.recv_match(blocking=True, timeout=min(left, 0.1))
            if m is None or m.get_type() == "BAD_DATA":
                continue
            if self.vehicle_sysid is not None and m.get_srcSystem() != self.vehicle_sysid:
                continue
            self.received.append((time.monotonic(), m))
            return m

    def wait_for(self, mtype: str, pred: Predicate | None = None, timeout_s: float = 10.0
                 ) -> Any:
        """The next message of type ``mtype`` (matching ``pred``); AssertionError if none."""
        limit = time.monotonic() + timeout_s
        while (left := limit - time.monotonic()) > 0.0:
            m = self.recv(left)
            if m is not None and m.get_type() == mtype and (pred is None or pred(m)):
                return m
        seen = sorted({m.get_type() for _, m in self.received[-200:]})
        last = next((m for _, m in reversed(self.received) if m.get_type() == mtype), None)
        raise AssertionError(f"no {mtype} (matching) from the vehicle within {timeout_s} s; "
                             f"recently seen: {seen}; the last {mtype}: {last}")

    def collect(self, duration_s: float) -> list[Any]:
        """Every message of the vehicle during the next ``duration_s`` seconds."""
        start = len(self.received)
        limit = time.monotonic() + duration_s
        while (left := limit - time.monotonic()) > 0.0:
            self.recv(left)
        return [m for _, m in self.received[start:]]

    def set_rate(self, msg_id: int, rate_hz: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL for one stream; asserts it is accepted."""
        ack = self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / rate_hz)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED, ack

    def texts(self) -> list[str]:
        """Every STATUSTEXT received so far."""
        return [m.text for _, m in self.received if m.get_type() == "STATUSTEXT"]

    def heartbeat_sources(self, duration_s: float) -> set[int]:
        """The systems whose HEARTBEAT arrives in the next ``duration_s`` seconds."""
        return {m.get_srcSystem() for m in self.collect(duration_s)
                if m.get_type() == "HEARTBEAT"}

    # --- receiving in the background ----------------------------------------------------

    @contextlib.contextmanager
    def listening(self) -> Iterator[GroundStation]:
        """Receive in a background thread while inside (the test meanwhile only reads
        ``received``, through ``wait_text`` and ``texts_since``)."""
        stop = threading.Event()

        def pump() -> None:
            while not stop.is_set():
                self.recv(0.05)

        thread = threading.Thread(target=pump, daemon=True)
        thread.start()
        try:
            yield self
        finally:
            stop.set()
            thread.join(2.0)

    def wait_text(self, text: str, timeout_s: float, proc: subprocess.Popen,
                  output: Callable[[], str] = str) -> float:
        """While ``listening``: wait for a STATUSTEXT equal to ``text`` (failing at once if
        ``proc`` exits, with ``output()``); its arrival time (monotonic s)."""
        limit = time.monotonic() + timeout_s
        while time.monotonic() < limit:
            for t, m in list(self.received):
                if m.get_type() == "STATUSTEXT" and m.text == text:
                    return t
            assert proc.poll() is None, f"process exited ({proc.returncode}):\n{output()}"
            time.sleep(0.02)
        raise AssertionError(f"no STATUSTEXT {text!r} in {timeout_s} s: {self.texts()}")

    def texts_since(self, t0: float) -> list[str]:
        """The STATUSTEXTs that arrived at or after ``t0`` (monotonic s)."""
        return [m.text for t, m in list(self.received)
                if t >= t0 and m.get_type() == "STATUSTEXT"]

    # --- sending -------------------------------------------------------------------------

    def command(self, command: int, *params: float, timeout_s: float = 5.0) -> Any:
        """COMMAND_LONG to the autopilot; its COMMAND_ACK (sent again each second, as QGC
        retries, until acked)."""
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        limit = time.monotonic() + timeout_s
        confirmation = 0
        while time.monotonic() < limit:
            self.mav.command_long_send(VEHICLE_SYSID, VEHICLE_COMPID, command, confirmation, *p)
            confirmation += 1
            with contextlib.suppress(AssertionError):
                return self.wait_for("COMMAND_ACK", lambda m: m.command == command,
                                     min(1.0, max(limit - time.monotonic(), 0.01)))
        raise AssertionError(f"command {command} not acked within {timeout_s} s")


def mission_path(name: str) -> str:
    """A mission file: a test mission (tests/missions) or a shipped one (missions/)."""
    test = TEST_MISSIONS / name
    return str(test if test.exists() else MISSIONS / name)


@contextlib.contextmanager
def offboard(tmp_path: Path, instance: int, mission: str, *extra: str, name: str = "offboard"
             ) -> Iterator[tuple[subprocess.Popen, Path, Path]]:
    """``qfsitl offboard`` in the background: (process, out dir, log); stopped at the end."""
    out = tmp_path / f"{name}_out"
    log = tmp_path / f"{name}.log"
    args = qfsitl("offboard", "--mission", mission_path(mission), "--instance", str(instance),
                  "--out", str(out), "--no-telemetry", "--quiet", *NO_PLOTS, *extra)
    with process(args, log) as p:
        yield p, out, log


def vehicle_counters(log: Path) -> dict[str, Any]:
    """The counters the vehicle printed on exit (its ``counters:`` JSON line)."""
    for line in log.read_text(errors="replace").splitlines():
        if line.startswith("qfsitl vehicle") and " counters: " in line:
            return json.loads(line.split(" counters: ", 1)[1])
    raise AssertionError(f"no counters line in {log}:\n" + log.read_text(errors="replace"))


def flying(m: Any) -> bool:
    """True for a HEARTBEAT of an armed vehicle in OFFBOARD mode (the offboard flies it)."""
    return bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED) and m.custom_mode == OFFBOARD_MODE
