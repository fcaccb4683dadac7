"""``OnboardFlightStack``: commander, pilot, parameters, missions and streams of one vehicle.

The links hand it every service message (commands, parameters, missions) and send what it
answers; the vehicle process asks it each period what to fly. A changed parameter reaches
every consumer: the commander's settings, the simulated vehicle's physics, and the onboard
loops (rebuilt by the factory for the new parameters, so the mixer and thrust limits follow).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from sim_vehicle.flightstack.commander import Commander, CommanderConfig, FlightEvent
from sim_vehicle.flightstack.missions import EmptyMissionServer
from sim_vehicle.flightstack.parameters import (
    SIM_PARAM_FIELDS,
    ParameterServer,
    ParamValue,
    vehicle_param_specs,
)
from sim_vehicle.flightstack.pilot import OnboardFactory, Pilot
from sim_vehicle.flightstack.streams import StreamScheduler
from sim_vehicle.sensors import Measurement
from sim_vehicle.vehicle import Vehicle

MAVLinkMessage = mavlink.MAVLink_message
Omega4 = tuple[float, float, float, float]


@dataclass
class ServiceReply:
    """What a service message got: replies, message ids to build and send right after, and
    flight events (the other links hear of those too)."""

    messages: list[MAVLinkMessage] = field(default_factory=list)
    send_now: list[int] = field(default_factory=list)
    events: list[FlightEvent] = field(default_factory=list)


class OnboardFlightStack:
    """The vehicle's flight stack; ``vehicle`` is the block it flies (its params change)."""

    def __init__(self, vehicle: Vehicle, onboard: OnboardFactory,
                 config: CommanderConfig) -> None:
        self.vehicle = vehicle
        self.onboard = onboard
        self.streams = StreamScheduler()
        self.commander = Commander(config, streams=self.streams)
        p = vehicle.params
        self.pilot = Pilot(onboard(p), p.mass_kg * p.gravity_m_s2)
        self.params = ParameterServer(vehicle_param_specs(p, config),
                                      on_change=self._param_changed, sysid=config.sysid)
        self.missions = EmptyMissionServer(sysid=config.sysid)
        self.reboot_requested = False  # a reboot command was accepted: the process reboots us

    def _param_changed(self, name: str, value: ParamValue) -> None:
        if self.commander.apply_param(name, float(value)):
            return
        fld = SIM_PARAM_FIELDS.get(name)
        if fld is not None:  # a physical parameter: the vehicle and the onboard loops change
            params = self.vehicle.params.replace(**{fld: float(value)})
            self.vehicle.set_params(params)
            self.pilot.loops = self.onboard(params)

    def handle(self, msg: MAVLinkMessage, t_s: float) -> ServiceReply | None:
        """A command, parameter or mission message; None if no service takes it."""
        outcome = self.commander.handle(msg, t_s)
        if outcome is not None:
            self.reboot_requested |= outcome.reboot
            return ServiceReply(outcome.replies(), list(outcome.send_now), list(outcome.events))
        replies = self.params.handle(msg)
        if replies is None:
            replies = self.missions.handle(msg)
        return None if replies is None else ServiceReply(replies)

    @property
    def sysid(self) -> int:
        """The MAVLink system id in force (MAV_SYS_ID as it was at the last boot)."""
        return self.commander.config.sysid

    def reboot(self, t_s: float) -> FlightEvent:
        """Reboot (disarmed): a fresh commander and default streams; the parameters keep their
        values and those PX4 applies only at boot take effect (MAV_SYS_ID: the new system id
        answers every service from now on). The vehicle's physics are not touched."""
        self.reboot_requested = False
        sysid = int(self.params.get("MAV_SYS_ID"))
        config = dataclasses.replace(self.commander.config, sysid=sysid)
        self.streams = StreamScheduler()
        self.commander = Commander(config, streams=self.streams)
        self.params.sysid = sysid
        self.missions.sysid = sysid
        return FlightEvent(t_s, "info", f"Rebooted: system id {sysid}", mavlink.MAV_SEVERITY_INFO,
                           self.commander.mode_name, False)

    def update(self, t_s: float, on_ground: bool) -> list[FlightEvent]:
        """Advance the commander (failsafe, auto-disarm) to ``t_s``."""
        return self.commander.update(t_s, on_ground)

    def command(self, meas: Measurement, t_s: float) -> Omega4:
        """Rotor speed commands for the current motion."""
        c = self.commander
        return self.pilot.command(c.motion, meas, c.setpoint_age_s(t_s))
