"""The offboard link: native MAVLink 2 between the vehicle and its offboard controller.

Listens on ``vehicle_offboard_port(N)``, sends to ``offboard_port(N)`` (PX4 SITL's ports,
``qfsitl/mavlink/ports.py``). Out every control period, one datagram: the estimate (ODOMETRY,
what the controller sees; the lockstep's critical path: its frame first, so the controller
answers it as soon as it is read), then the truth (HIL_STATE_QUATERNION + ODOMETRY MOCAP),
layouts in ``qfsitl.mavlink.state_link`` (one system call a period, not two: each costs the
vehicle ≈ 7 µs and the offboard a read); when the lockstep's answer is late, one datagram
asking for it again (``resend``). In:
HIL_ACTUATOR_CONTROLS (rotor speeds, ``controls[i] = Ω_i/Ω_max``) or SET_ATTITUDE_TARGET
(closed on board), and services. A command that is NaN, infinite or out of range is refused
and counted; the last good one holds.

The link belongs to the system that established it (``sim_vehicle.links.owner.LinkOwner``:
system id, component id and address of the first valid frame). Anyone else's setpoints,
commands and services are refused and counted (a command gets COMMAND_ACK DENIED, sent to
the stranger); its heartbeats are only counted.
"""

from __future__ import annotations

import time
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.frames import Home
from qfsitl.mavlink.gcs_messages import command_ack
from qfsitl.mavlink.impairment import ImpairmentConfig
from qfsitl.mavlink.lean import HIL_ACTUATOR_CONTROLS, SRC_COMPONENT_AT, SRC_SYSTEM_AT
from qfsitl.mavlink.ports import LOOPBACK
from qfsitl.mavlink.state_link import StateEncoder, StateSample
from sim_vehicle.links.contract import VehiclePort
from sim_vehicle.links.mavlink_link import MavlinkLink
from sim_vehicle.links.owner import Address, LinkOwner, Peer
from sim_vehicle.period_trace import tracer

#: what went out in one period: (t [s], estimate, the true state as a list (layout in
#: ``sim_vehicle.dynamics``: ``truth_sample`` of it), specific force FLU [m/s²])
PeriodState = tuple[float, StateSample, list[float], tuple[float, float, float]]

STRANGER = "stranger on offboard link"  # the refusal's reason (STATUSTEXT, <= 26 characters)
_COMMANDS = (mavlink.MAVLINK_MSG_ID_COMMAND_LONG, mavlink.MAVLINK_MSG_ID_COMMAND_INT)
_HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
_stamp = tracer("vehicle")  # the lockstep's period (sim_vehicle.period_trace)
_ACTUATORS = HIL_ACTUATOR_CONTROLS
_TIME, _CONTROLS, _MODE = (_ACTUATORS.index[name] for name in ("time_usec", "controls", "mode"))


def truth_sample(y: list[float]) -> StateSample:
    """The true state ``y`` (``sim_vehicle.dynamics``' layout: position, velocity, the
    body-to-world quaternion, body rates) as the truth's frames carry it."""
    return StateSample((y[0], y[1], y[2]), (y[3], y[4], y[5]), (y[6], y[7], y[8], y[9]),
                       (y[10], y[11], y[12]))


class OffboardLink(MavlinkLink):
    """State out, commands in from its owner only; the vehicle process's lockstep partner."""

    name = "offboard"

    def __init__(self, port: VehiclePort, listen_port: int, peer_port: int, home: Home,
                 impairment: ImpairmentConfig | None = None) -> None:
        super().__init__(port, listen_port, (LOOPBACK, peer_port), impairment)
        self.encoder = StateEncoder(self.codec.mav, home)
        self.owner = LinkOwner()

    # --- out, every period ---------------------------------------------------------------

    def send_period(self, t_s: float, estimate: StateSample, truth: StateSample,
                    specific_force_flu_m_s2: tuple[float, float, float]) -> None:
        """The period's datagram: what the controller sees (the lockstep's critical path),
        then the true state, for logs and metrics (``StateEncoder.encode_period``)."""
        self.endpoint.send(self.encoder.encode_period(t_s, estimate, truth,
                                                      specific_force_flu_m_s2))

    def resend(self, previous: PeriodState | None, current: PeriodState) -> None:
        """The lockstep's answer is late: one datagram holding the previous period's truth
        (its row may be what the offboard waits for), the estimate and the truth, every frame
        packed anew (new sequence numbers: a byte-identical copy would be a signed replay)."""
        enc = self.encoder
        t, est, y, force = current
        # packed in the order sent: signed time stamps must rise frame by frame
        data = b"" if previous is None else enc.encode_truth(
            previous[0], truth_sample(previous[2]), previous[3])
        data += enc.encode_period(t, est, truth_sample(y), force)
        self.endpoint.send(data)

    # --- in ------------------------------------------------------------------------------

    def take(self, data: bytes, addr: Address) -> None:
        """One datagram. The lockstep's answer, one whole unsigned HIL_ACTUATOR_CONTROLS
        frame, is read without a message object (``MavCodec.decode_whole``: the same values,
        counters and signing policy) and goes where ``dispatch`` sends the decoded message:
        to the owner's command, or refused from a stranger. Anything else is decoded and
        dispatched (``MavlinkLink.take``)."""
        _stamp("Q")
        v = self.codec.decode_whole(_ACTUATORS, data)
        if v is None:
            super().take(data, addr)
        elif self.owner.admit(Peer(data[SRC_SYSTEM_AT], data[SRC_COMPONENT_AT], addr),
                              time.monotonic()):
            self._take_actuator_values(v[_TIME], v[_CONTROLS:_CONTROLS + 4], v[_MODE])
        else:
            self.port.refuse(STRANGER)

    def answer_taken(self, n_bytes: int, now_s: float) -> None:
        """What ``take`` does with the lockstep's answer, a whole unsigned
        HIL_ACTUATOR_CONTROLS frame of ``n_bytes`` from the owner whose checks were made
        compiled and whose command the process took (``sim_vehicle.lockstep_period``):
        counted as ``decode_whole`` counts it, the owner heard (``now_s``: wall s), one more
        command."""
        self.codec.count_whole(n_bytes)
        self.owner.heard(now_s)
        self.commands += 1

    def dispatch(self, m: Any, addr: Address) -> None:
        """The owner's message is handled; a stranger's refused (heartbeats only counted)."""
        peer = Peer(m.get_srcSystem(), m.get_srcComponent(), addr)
        if self.owner.admit(peer, time.monotonic()):
            super().dispatch(m, addr)
            return
        mid = m.get_msgId()
        if mid == _HEARTBEAT:
            return
        self.port.refuse(STRANGER)
        if mid in _COMMANDS:
            self.reply(addr, [command_ack(m.command, mavlink.MAV_RESULT_DENIED, peer.sysid,
                                          peer.compid)])

    def counters(self) -> dict[str, int]:
        """The shared counters, and who owned the link how often."""
        return {**super().counters(), "owner_claims": self.owner.claims,
                "stranger_messages": self.owner.strangers}
