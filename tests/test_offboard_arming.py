"""The mission's t = 0 is the vehicle's first armed state, however the arm command and the
lockstep's resends interleave. The vehicle arms while it waits in some period, after that
period's estimate went out; when the arm command came after the answer that released the
period it followed, the vehicle takes it one period later, and a copy of that later period's
estimate (a resend: its answer was late) can reach the offboard after the ack. That copy is
still a state on the start pose: taken as t = 0, the offboard's whole flight ran one period
ahead of the vehicle's (every command one period late: the flight no longer ``simulate``'s).

An ack read after the offboard's one-second retry began (``slow_ack``: a loaded machine)
still starts the mission at the vehicle's first armed state; before, the retry had cleared
the arm command sent, and the mission started periods later than the vehicle's.

In process: the offboard's ``_preflight`` against a scripted vehicle (no sockets, its own
clock; nothing timed) that reads the offboard's datagrams in order, stops at the answer to
the state it sent last (what came after it waits for its next period, as the vehicle's
busy-poll leaves it), and resends that state whenever it has read everything without its
answer."""

from __future__ import annotations

from collections import deque
from types import SimpleNamespace
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

import qfsitl.apps.offboard.app as app_module
from qfsitl.apps.offboard.app import OffboardApp, OffboardOptions
from qfsitl.mavlink.codec import MavCodec
from qfsitl.mavlink.frames import DEFAULT_HOME
from qfsitl.mavlink.gcs_messages import command_ack
from qfsitl.mavlink.ids import DEFAULT_COMPID, DEFAULT_SYSID
from qfsitl.mavlink.state_link import StateEncoder, StateSample
from qfsitl.mission import load_mission
from tests.gcs import mission_path
from tests.sitl import free_instance

MISSION = "hold_1m.yaml"  # starts at rest at (0, 0, 1), yaw 0: the vehicle is held there
AT_START = StateSample((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
DT_S = 0.004  # the mission's control period (250 Hz)
MAX_PERIODS = 5000  # the preflight takes ≈ 800 (1.2 s of setpoints, 2 s to settle)
RETRY_S = 1.0  # the offboard's wait for an ack before it tries the mode and arming again
_ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
_ANSWERS = ("HIL_ACTUATOR_CONTROLS", "SET_ATTITUDE_TARGET")


class ScriptedVehicle:
    """The vehicle's side of the preflight, as the offboard's ``_recv`` and ``_sendto``."""

    def __init__(self, app: OffboardApp, slow_ack: bool) -> None:
        self.app = app
        self.slow_ack = slow_ack
        self.wall_s = 0.0  # the offboard's wall clock (time.monotonic), advanced here
        self.codec = MavCodec(DEFAULT_SYSID, DEFAULT_COMPID)
        self.encoder = StateEncoder(self.codec.mav, DEFAULT_HOME)
        self.inbox: deque[bytes] = deque()  # the offboard's datagrams, not read yet
        self.outbox: deque[bytes] = deque()  # datagrams for the offboard
        self.k = -1
        self.armed = False
        self.first_armed_k: int | None = None  # the period the vehicle leaves its start in
        self._next_period()

    def t_us(self, k: int) -> int:
        """The time stamp of period k's state."""
        return round(k * DT_S * 1e6)

    def sendto(self, data: bytes, _addr: Any) -> None:
        self.inbox.append(data)

    def monotonic(self) -> float:
        return self.wall_s

    def recv(self, _timeout_s: float) -> list[Any]:
        self.wall_s += 1e-4
        if not self.outbox:
            self._wait()
        return self.app.codec.decode(self.outbox.popleft())

    def _next_period(self) -> None:
        self.k += 1
        assert self.k < MAX_PERIODS, "the offboard never took a state as the mission's t = 0"
        if self.armed and self.first_armed_k is None:
            self.first_armed_k = self.k  # held until now, flying from here
        self.outbox.append(self.encoder.encode_estimate(self.k * DT_S, AT_START))

    def _wait(self) -> None:
        """Read what the offboard sent, in order (the answer to the state sent last starts
        the next period; the rest is read in its wait), then send the state of the period
        it is in again: its answer is late (every answer is, by a resend's time)."""
        while self.inbox:
            answered = False
            for m in self.codec.decode(self.inbox.popleft()):
                if m.get_type() == "COMMAND_LONG":
                    if m.command == _ARM and m.param1 == 1.0:
                        self.armed = True
                        if self.slow_ack:  # the ack is read after the offboard's retry time
                            self.wall_s += 2 * RETRY_S
                    self.outbox.append(self.codec.pack(command_ack(
                        m.command, mavlink.MAV_RESULT_ACCEPTED, m.get_srcSystem(),
                        m.get_srcComponent())))
                elif m.get_type() in _ANSWERS and m.time_usec == self.t_us(self.k):
                    answered = True
            if answered:
                self._next_period()
        self.outbox.append(self.encoder.encode_estimate(self.k * DT_S, AT_START))


@pytest.mark.parametrize("slow_ack", [False, True])
@pytest.mark.parametrize("lockstep", [False, True])
def test_the_mission_starts_at_the_vehicles_first_armed_state(tmp_path, monkeypatch, lockstep,
                                                              slow_ack) -> None:
    app = OffboardApp(OffboardOptions(load_mission(mission_path(MISSION)), tmp_path,
                                      instance=free_instance(), progress=False,
                                      lockstep=lockstep))
    try:
        vehicle = ScriptedVehicle(app, slow_ack)
        monkeypatch.setattr(app_module, "time", SimpleNamespace(monotonic=vehicle.monotonic))
        app.target_system = DEFAULT_SYSID
        app._recv = vehicle.recv  # type: ignore[method-assign]
        app._sendto = vehicle.sendto
        first = app._preflight()
        assert first is not None
        est = app._classify(first)[0]
        assert vehicle.first_armed_k is not None, (
            f"t = 0 taken at {est.time_usec} us, a state before the vehicle armed")
        assert est.time_usec == vehicle.t_us(vehicle.first_armed_k), (
            est.time_usec, vehicle.t_us(vehicle.first_armed_k))
    finally:
        app.close()
