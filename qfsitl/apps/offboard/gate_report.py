"""The companion's side of the companion gate (``sim_vehicle.bridge.companion_gate``).

With ``--companion-gate`` (``qfsitl run --stack`` sets it) the companion tells the bridged
vehicle how far it has got, so that the simulated clock waits for it: after each estimate it
is done with, ``SYSTEM_TIME`` with ``time_boot_ms`` = that estimate's stack time (the
companion's clock in the lockstep is the stack's) to ``vehicle_gate_port(N)`` on loopback;
when it leaves the loop, a ``HEARTBEAT`` with ``system_status`` MAV_STATE_STANDBY; while it
waits for the stack with nothing new for ``WAITING_S`` of wall time, the newest time again
(the gate, holding the stack, then gives it a step more: the stack's estimate may have come
later than the bound). It reports from ``start`` (the take-off) on, once the estimates come at the
control rate (``AT_RATE`` intervals in a row within ``AT_RATE_SLACK`` periods), until
``release``: ArduCopter, asked at the take-off for ``paper --stack``'s 250 Hz, streamed at
≈ 30 Hz for a while, and a gate held 1.75 periods past each answer never let its next
estimate out (the take-off crawled until it timed out). A send error is counted, never raised.
"""

from __future__ import annotations

import contextlib
import socket

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink import lean
from qfsitl.mavlink.ids import GCS_COMPID, GCS_SYSID
from qfsitl.mavlink.ports import LOOPBACK, vehicle_gate_port

SYSTEM_TIME = lean.Layout(mavlink.MAVLink_system_time_message)
#: wall s without input after which a waiting companion says so again (``waiting``): a
#: stack held at the gate's bound whose next estimate lies beyond it costs this, not the
#: gate's timeout
WAITING_S = 0.02
#: the estimates come at the control rate once this many intervals in a row were at most
#: ``AT_RATE_SLACK`` control periods (PX4 at 250 Hz alternates 4 and 8 ms)
AT_RATE = 9
AT_RATE_SLACK = 2.0
_UINT32 = 0xFFFFFFFF


class GateReport:
    """The companion's progress to the vehicle's gate of ``instance`` (None: no gate, every
    call does nothing)."""

    def __init__(self, instance: int | None, period_ms: float = 20.0,
                 at_rate: int = AT_RATE) -> None:
        self.enabled = instance is not None
        self.period_ms = period_ms  # the companion's control period
        self.at_rate = at_rate  # intervals in a row at the control rate before reporting
        self.started = False  # start() called: reporting once the estimates are at rate
        self._last_ms = -1  # the newest estimate seen since start()
        self._at_rate = 0  # intervals in a row at the control rate
        self.address = (LOOPBACK, vehicle_gate_port(instance or 0))
        self.mav = mavlink.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
        self.sock: socket.socket | None = None
        if self.enabled:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.setblocking(False)
        self.active = False
        self.sent_ms = -1  # the newest time reported
        self.reports = 0
        self.waits = 0
        self.errors = 0

    def start(self) -> None:
        """From now on every estimate done is reported, once they come at the control rate."""
        self.started = self.enabled

    def done(self, t_ms: int | None) -> None:
        """The companion is done with the estimate of stack time ``t_ms`` [ms] (answered or
        dropped): reported once, if newer than the last."""
        if not self.active:
            if not self.started or t_ms is None or t_ms <= self._last_ms:
                return
            at_rate = self._last_ms >= 0 and t_ms - self._last_ms <= AT_RATE_SLACK * self.period_ms
            self._last_ms = t_ms
            self._at_rate = self._at_rate + 1 if at_rate else 0
            if self._at_rate < self.at_rate:
                return
            self.active = True
        if t_ms is None or t_ms <= self.sent_ms:
            return
        self.sent_ms = t_ms
        self.reports += 1
        self._send(lean.pack(self.mav, SYSTEM_TIME, 0, t_ms & _UINT32))

    def waiting(self) -> None:
        """Nothing new has come for ``WAITING_S``: the newest time again, which tells a gate
        that holds the stack that the companion waits for it (its stream came late)."""
        if self.active and self.sent_ms >= 0:
            self.waits += 1
            self._send(lean.pack(self.mav, SYSTEM_TIME, 0, self.sent_ms & _UINT32))

    def release(self) -> None:
        """The companion leaves the loop: the gate stands down."""
        self.started = False
        if not self.active:
            return
        self.active = False
        msg = self.mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                        mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                        mavlink.MAV_STATE_STANDBY)
        self._send(msg.pack(self.mav))

    def _send(self, frame: bytes) -> None:
        sock = self.sock
        if sock is None:
            return
        try:
            sock.sendto(frame, self.address)
        except OSError:
            self.errors += 1

    def counters(self) -> dict[str, int]:
        """Reports, waits and send errors (``metrics.json`` ``gate``)."""
        return {"reports": self.reports, "waits": self.waits, "errors": self.errors}

    def close(self) -> None:
        """Release (if still reporting) and close the socket."""
        self.release()
        if self.sock is not None:
            with contextlib.suppress(OSError):
                self.sock.close()
            self.sock = None
