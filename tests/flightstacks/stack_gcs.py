"""The flight stacks' ground station: ``tests.gcs.GroundStation`` on the stack's own
connection, in the stack's simulated time.

It pumps every message of the stack into ``Seen`` (``tests.flightstacks.seen.observe``),
sends a GCS HEARTBEAT every simulated second (and at least every wall second: a stack that
stalls still hears its ground station), and waits for conditions in simulated seconds
(``wait``) with a wall-clock deadline for the whole scenario; commands are resent until
ACCEPTED (``command_acked``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from pymavlink import mavutil

from qfsitl.mavlink.ports import LOOPBACK, ardupilot_mavlink_port, gcs_port
from tests.flightstacks.seen import Seen, observe
from tests.gcs import GCS_COMPID, GCS_SYSID, GroundStation


class ScenarioError(Exception):
    """A phase did not complete."""


class Gcs(GroundStation):
    """A pymavlink ground station of a flight stack: pumps messages, heartbeats, commands
    with acks, all timed in the stack's simulated seconds."""

    def __init__(self, conn: Any, stack: str, seen: Seen, deadline_wall: float,
                 target_sys: int = 1) -> None:
        super().__init__(conn=conn, heartbeat_hz=None, vehicle_sysid=target_sys)
        self.stack = stack
        self.seen = seen
        self.deadline_wall = deadline_wall
        self.target_sys = target_sys
        self.target_comp = 1
        self._hb_sim = -1.0
        self._hb_wall = 0.0

    def _heartbeat(self) -> None:
        """GCS heartbeat at 1 Hz of simulated time and at least 1 Hz of wall time."""
        now = time.monotonic()
        if self.seen.t_s - self._hb_sim >= 1.0 or now - self._hb_wall >= 1.0:
            self._hb_sim, self._hb_wall = self.seen.t_s, now
            self.conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS,
                                         mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                         mavutil.mavlink.MAV_STATE_ACTIVE)

    def pump(self, wall_s: float = 0.05) -> None:
        """Receive and observe for up to ``wall_s`` of wall time (and what is queued)."""
        end = time.monotonic() + wall_s
        while True:
            self._heartbeat()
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

    def send_command(self, cmd: int, *params: float) -> None:
        """Send COMMAND_LONG once (7 params, missing ones 0); no wait for its ack."""
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(self.target_sys, self.target_comp, cmd, 0, *p)

    def command_acked(self, what: str, cmd: int, *params: float, sim_s: float = 30.0,
                      retry_sim_s: float = 2.0) -> float:
        """Send ``cmd`` until it is ACCEPTED (retrying every ``retry_sim_s``); its sim time."""
        n0 = len(self.seen.acks)

        def accepted() -> bool:
            return any(c == cmd and r == mavutil.mavlink.MAV_RESULT_ACCEPTED
                       for _, c, r in self.seen.acks[n0:])

        self.wait(what, accepted, sim_s, every=lambda: self.send_command(cmd, *params),
                  every_sim_s=retry_sim_s)
        return self.seen.t_s

    def set_interval(self, msg_id: int, rate_hz: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL (µs), sent once."""
        self.send_command(mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / rate_hz)


def connect(stack: str, instance: int, deadline_wall: float) -> Any:
    """The pymavlink connection to the stack's ground-station port, ardupilotmega dialect
    (a superset of common; importing ``qfsitl.mavlink`` pins common for the whole process,
    which would drop ArduPilot's EKF_STATUS_REPORT): PX4 streams to UDP ``gcs_port()``, ArduCopter
    serves TCP 5760 + 10·N (waited for until ``deadline_wall``, monotonic s)."""
    if stack == "px4":
        return mavutil.mavlink_connection(f"udpin:{LOOPBACK}:{gcs_port()}",
                                          source_system=GCS_SYSID, source_component=GCS_COMPID,
                                          dialect="ardupilotmega")
    port = ardupilot_mavlink_port(instance)
    last: Exception | None = None
    while time.monotonic() < deadline_wall:
        try:
            return mavutil.mavlink_connection(f"tcp:{LOOPBACK}:{port}", source_system=GCS_SYSID,
                                              source_component=GCS_COMPID, autoreconnect=False,
                                              dialect="ardupilotmega")
        except OSError as exc:  # not listening yet
            last = exc
            time.sleep(0.1)
    raise ScenarioError(f"ArduCopter never listened on tcp {port}: {last}")
