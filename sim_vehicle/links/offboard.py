"""The offboard link: native MAVLink 2 between the vehicle and its offboard controller.

Listens on 127.0.0.1:14580+N, sends to 14540+N (PX4 SITL's ports). Out every control period:
the estimate (ODOMETRY, what the controller sees; the lockstep's critical path), then the
truth (HIL_STATE_QUATERNION + ODOMETRY MOCAP), layouts in ``qfsitl.mavlink.state_link``. In:
HIL_ACTUATOR_CONTROLS (rotor speeds, ``controls[i] = Ω_i/Ω_max``) or SET_ATTITUDE_TARGET
(closed on board), and services. A command that is NaN, infinite or out of range is refused
and counted; the last good one holds.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from qfsitl.mavlink.state_link import StateEncoder, StateSample
from sim_vehicle.links.mavlink_link import MavlinkLink

if TYPE_CHECKING:
    from sim_vehicle.process import VehicleProcess

LISTEN_PORT = 14580
PEER_PORT = 14540


class OffboardLink(MavlinkLink):
    """State out, commands in; the vehicle process's lockstep partner."""

    name = "offboard"

    def __init__(self, proc: VehicleProcess, listen_port: int, peer_port: int) -> None:
        super().__init__(proc, listen_port, peer_port)
        self.encoder = StateEncoder(self.codec.mav, proc.home)

    # --- out, every period ---------------------------------------------------------------

    def send_estimate(self, t_s: float, estimate: StateSample) -> None:
        """Datagram 1: what the controller sees (the lockstep's critical path)."""
        self.endpoint.send(self.encoder.encode_estimate(t_s, estimate))

    def send_truth(self, t_s: float, truth: StateSample, specific_force_flu_m_s2: tuple
                   ) -> None:
        """Datagram 2: the true state, for logs and metrics."""
        self.endpoint.send(self.encoder.encode_truth(t_s, truth, specific_force_flu_m_s2))

    # --- in ------------------------------------------------------------------------------

    def receive(self) -> None:
        """Every waiting datagram: commands to the pilot, services to the flight stack."""
        dispatch = self.dispatch
        for data, _addr in self.endpoint.datagrams():
            for m in self.codec.decode(data):
                dispatch(m)

