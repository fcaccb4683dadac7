"""``OnboardFlightStack``: commander, navigator, pilot, parameters, waypoint plans (the
mission protocol's storage), geofence and streams of one vehicle.

The links hand it every service message (commands, parameters, missions) and send what it
answers; the vehicle process asks it each period what to fly. A changed parameter reaches
every consumer: the commander's settings, the simulated vehicle's physics, and the onboard
loops (rebuilt by the factory for the new parameters, so the mixer and thrust limits follow).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.frames import DEFAULT_HOME, Home
from qfsitl.mavlink.gcs_messages import statustext
from qfsitl.mavlink.message import MAVLinkMessage
from qfsitl.mavlink.px4_modes import AutoSubMode, MainMode
from sim_vehicle.flightstack.commander import Commander, CommanderConfig, FlightEvent, Motion
from sim_vehicle.flightstack.geofence import GF_HOLD, GF_LAND, GF_RTL, GF_TERMINATE, Geofence
from sim_vehicle.flightstack.missions import PlanServer
from sim_vehicle.flightstack.navigator import Navigator, NavigatorConfig, Phase
from sim_vehicle.flightstack.parameters import (
    SIM_PARAM_FIELDS,
    ParameterServer,
    ParamValue,
    vehicle_param_specs,
)
from sim_vehicle.flightstack.pilot import OnboardFactory, Pilot, PositionSetpoint
from sim_vehicle.flightstack.plan_items import MISSION
from sim_vehicle.flightstack.stream_commands import StreamCommands
from sim_vehicle.flightstack.streams import StreamScheduler
from sim_vehicle.sensors import Measurement
from sim_vehicle.vehicle import Vehicle

#: GF_ACTION -> the AUTO sub mode it switches to (4, terminate, is not simulated: land).
_FENCE_MODES = {GF_HOLD: AutoSubMode.LOITER, GF_RTL: AutoSubMode.RTL,
                GF_TERMINATE: AutoSubMode.LAND, GF_LAND: AutoSubMode.LAND}
Omega4 = tuple[float, float, float, float]


@dataclass
class ServiceReply:
    """What a service message got: replies, message ids to build and send right after, and
    flight events (the other links hear of those too)."""

    messages: list[MAVLinkMessage] = field(default_factory=list)
    send_now: list[int] = field(default_factory=list)
    events: list[FlightEvent] = field(default_factory=list)


class OnboardFlightStack:
    """The vehicle's flight stack; ``vehicle`` is the block it flies (its params change);
    ``home`` is the geodetic origin of its local frame (for the go-to commands)."""

    def __init__(self, vehicle: Vehicle, onboard: OnboardFactory,
                 config: CommanderConfig, navigator: NavigatorConfig | None = None,
                 home: Home = DEFAULT_HOME) -> None:
        self.vehicle = vehicle
        self.onboard = onboard
        self.streams = StreamScheduler()
        self.stream_commands = StreamCommands(self.streams)
        self.commander = Commander(config)
        self.navigator = Navigator(navigator, home)
        self.fence = Geofence(self.navigator.mission.store, home)
        p = vehicle.params
        self.pilot = Pilot(onboard(p), p.mass_kg * p.gravity_m_s2)
        self.params = ParameterServer(vehicle_param_specs(p, config, self.navigator.config,
                                                          self.fence.config),
                                      on_change=self._param_changed, sysid=config.sysid)
        self._on_ground = True
        self.missions = PlanServer(sysid=config.sysid, home=home,
                                   store=self.navigator.mission.store)
        self.commander.mode_guard = self._mode_guard
        self.reboot_requested = False  # a reboot command was accepted: the process reboots us

    def _mode_guard(self, main_mode: int, sub_mode: int) -> str | None:
        if (main_mode, sub_mode) == (MainMode.AUTO, AutoSubMode.MISSION) and not (
                self.missions.store.items[MISSION]):
            return "no mission plan"
        return None

    def _param_changed(self, name: str, value: ParamValue) -> None:
        if self.commander.apply_param(name, float(value)):
            return
        if self.navigator.apply_param(name, float(value)):
            return
        if self.fence.apply_param(name, float(value)):
            return
        fld = SIM_PARAM_FIELDS.get(name)
        if fld is not None:  # a physical parameter: the vehicle and the onboard loops change
            params = self.vehicle.params.replace(**{fld: float(value)})
            self.vehicle.set_params(params)
            self.pilot.loops = self.onboard(params)

    def handle(self, msg: MAVLinkMessage, t_s: float) -> ServiceReply | None:
        """A command, parameter or mission message; None if no service takes it."""
        outcome = self.navigator.handle(msg, t_s, self.commander)
        if outcome is None:
            outcome = self.stream_commands.handle(msg, self.commander.config)
        if outcome is None:
            outcome = self.commander.handle(msg, t_s)
        if outcome is not None:
            self.reboot_requested |= outcome.reboot
            return ServiceReply(outcome.replies(), list(outcome.send_now), list(outcome.events))
        replies = self.params.handle(msg)
        if replies is None:
            replies = self.missions.handle(msg)
            if replies is not None:
                replies += self._plan_notes()
        return None if replies is None else ServiceReply(replies)

    def _plan_notes(self) -> list[MAVLinkMessage]:
        return [statustext(text, sev) for text, sev in self.missions.take_notes()]

    def plan_messages(self) -> list[MAVLinkMessage]:
        """The mission protocol's periodic output (retries, MISSION_CURRENT, reached items)
        and its STATUSTEXTs, for every ground station."""
        return self.missions.poll() + self._plan_notes()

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
        self.stream_commands = StreamCommands(self.streams)
        self.commander = Commander(config)
        self.commander.mode_guard = self._mode_guard
        self.params.sysid = sysid
        self.missions.sysid = sysid
        return FlightEvent(t_s, "info", f"Rebooted: system id {sysid}", mavlink.MAV_SEVERITY_INFO,
                           self.commander.mode_name, False)

    def update(self, t_s: float, on_ground: bool) -> list[FlightEvent]:
        """Advance the commander (failsafe, auto-disarm) and the navigator's mode changes
        (takeoff done -> AUTO.LOITER) to ``t_s``."""
        self._on_ground = on_ground
        events = self.commander.update(t_s, on_ground)
        events += self._fence_check(t_s, on_ground)
        return events + self.navigator.events(t_s, self.commander)

    def _fence_check(self, t_s: float, on_ground: bool) -> list[FlightEvent]:
        """The geofence, each period: a breach's STATUSTEXT and GF_ACTION's mode change."""
        c = self.commander
        breach = self.fence.check(self.navigator.position_m, c.armed and not on_ground)
        if breach is None:
            return []
        action, why = breach
        events = [c.note(t_s, f"Geofence breached: {why}", mavlink.MAV_SEVERITY_CRITICAL)]
        sub = _FENCE_MODES.get(action)
        if sub is not None:
            if (c.main_mode, c.sub_mode) == (MainMode.AUTO, sub):
                self.navigator.release()  # in that mode already (a go-to in Hold): anew
            events += c.set_mode(MainMode.AUTO, sub, t_s)[1]
        return events

    def fence_status(self) -> tuple[bool, bool]:
        """(a geofence is set, the vehicle is inside it) for SYS_STATUS."""
        return self.fence.enabled, not self.fence.breached

    def landed_state(self) -> int:
        """MAV_LANDED_STATE: the commander's, TAKEOFF while the navigator climbs off the
        ground and LANDING while it lands (AUTO.RTL), as PX4 reports them."""
        state = self.commander.landed_state()
        if state == mavlink.MAV_LANDED_STATE_IN_AIR:
            phase = self.navigator.phase
            if phase is Phase.TAKEOFF:
                return mavlink.MAV_LANDED_STATE_TAKEOFF
            if self.navigator.landing:
                return mavlink.MAV_LANDED_STATE_LANDING
        return state

    def command(self, meas: Measurement, t_s: float) -> Omega4:
        """Rotor speed commands for the current motion (the navigator's in the AUTO modes
        it flies)."""
        c = self.commander
        nav = self.navigator
        nav.observe(meas.pos_m, meas.euler_rad[2])
        motion = c.motion
        setpoint: PositionSetpoint | None = None
        if motion is Motion.HOLD or (motion is Motion.DESCEND and not c.in_failsafe and (
                c.main_mode, c.sub_mode) == (MainMode.AUTO, AutoSubMode.LAND)):
            motion, setpoint = nav.step(t_s, c.sub_mode, self._on_ground)
        else:
            nav.release()
        return self.pilot.command(motion, meas, c.setpoint_age_s(t_s), setpoint)
