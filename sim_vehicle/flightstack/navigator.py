"""The navigator (PX4-like, pure): what the vehicle flies in AUTO.TAKEOFF, AUTO.LOITER,
AUTO.RTL, AUTO.MISSION (the stored plan: ``mission_flight.py``) and AUTO.LAND, and the ground
station's takeoff, return, reposition ("go to"), mission start and set-current commands.

The commander owns the modes; the navigator turns the mode in force into a position
setpoint each period (``step``), a point of a straight-line trajectory with a trapezoidal
speed profile (``sim_vehicle.flightstack.trajectory``), flown by the onboard position loop
(the paper's flatness loop, ``OnboardLoops.track``). No offboard is needed.

Protocol, as PX4 (``Commander.cpp``, ``navigator_main.cpp``, ``takeoff.cpp``) and as MAVSDK
sends it (``action_impl.cpp``):

- MAV_CMD_NAV_TAKEOFF (MAVSDK: COMMAND_LONG, every param NaN): switches to AUTO.TAKEOFF
  (ACCEPTED; TEMPORARILY_REJECTED if the mode is refused). param7 is the altitude **AMSL**
  (NaN: home + MIS_TAKEOFF_ALT; below that: MIS_TAKEOFF_ALT, "Using minimum takeoff
  altitude"), param4 the yaw [rad] (NaN: keep). Disarmed, the vehicle waits in AUTO.TAKEOFF
  and climbs when armed. At the altitude it switches to AUTO.LOITER there, as PX4 does.
- MAV_CMD_NAV_RETURN_TO_LAUNCH (MAVProxy ``rtl``; MAVSDK's return_to_launch() sets the mode
  AUTO.RTL with DO_SET_MODE instead): AUTO.RTL. Climb to RTL_RETURN_ALT above home (or stay
  higher), fly home, land (the AUTO.LAND descent), disarm after COM_DISARM_LAND.
- MAV_CMD_DO_REPOSITION (MAVSDK goto_location(): COMMAND_INT, frame MAV_FRAME_GLOBAL_INT,
  x/y = lat/lon degE7 as int32, z = altitude AMSL, param2 = MAV_DO_REPOSITION_FLAGS_
  CHANGE_MODE, param4 = yaw in **radians**, param1 and param3 NaN; MAVSDK first sets
  AUTO.LOITER). In COMMAND_LONG param5/param6 are lat/lon in float degrees, param7 AMSL.
  Frames GLOBAL(_INT) (AMSL) and GLOBAL_RELATIVE_ALT(_INT) (above home) are taken; NaN
  lat/lon (or INT32_MAX x/y) keep the horizontal position, NaN z the altitude, NaN param4
  the yaw (a heading, NED); param1 > 0 is the speed [m/s] (NaN: MPC_XY_CRUISE). param2
  bit 0 switches to AUTO.LOITER; the target is flown when armed and in AUTO.LOITER (PX4 ignores it
  otherwise, still ACCEPTED). Values no vehicle could fly (non-finite, beyond
  ``MAX_REPOSITION_DISTANCE_M``, below the ground, above ``MAX_ALTITUDE_M``, other frames)
  are DENIED.

- MAV_CMD_MISSION_START (param1: the first item, 0 keeps the current one): AUTO.MISSION;
  MAV_CMD_DO_SET_MISSION_CURRENT (param1 seq): ACCEPTED if the item is in the plan, else
  DENIED (PX4); in AUTO.MISSION the vehicle flies to it at once.
- AUTO.RTL returns to the nearest (horizontally, from where RTL began) of home and the
  stored rally points, at RTL_RETURN_ALT, and lands there.
- AUTO.LAND (alone or a plan's NAV_LAND) descends holding the horizontal point where the
  descent began (the onboard ``land`` loop), instead of only levelling.

Entering AUTO.LOITER holds the current position (or, after a takeoff, the takeoff point);
a new trajectory starts from rest where the vehicle is.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from enum import Enum

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.frames import DEFAULT_HOME, Home, geodetic_to_nwu, yaw_ned_to_nwu
from qfsitl.mavlink.gcs_messages import command_ack
from qfsitl.mavlink.message import MAVLinkMessage
from qfsitl.mavlink.px4_modes import AutoSubMode, MainMode
from qfsitl.mavlink.routing import addressed_to, sender_of
from sim_vehicle.flightstack.commander import Commander, CommandOutcome, FlightEvent, Motion
from sim_vehicle.flightstack.mission_flight import MissionFlight
from sim_vehicle.flightstack.pilot import PositionSetpoint
from sim_vehicle.flightstack.plan_items import (
    GLOBAL_FRAMES,
    MAX_ALTITUDE_M,
    MAX_DISTANCE_M,
    MAX_SPEED_M_S,
    RALLY,
    RELATIVE_FRAMES,
)
from sim_vehicle.flightstack.trajectory import Limits, Segment

Vec3 = tuple[float, float, float]

MAX_REPOSITION_DISTANCE_M = MAX_DISTANCE_M  # farther targets are refused (the plans' bound)
INT32_MAX = 2**31 - 1  # COMMAND_INT x/y "not set"
GLOBAL_AMSL_FRAMES = GLOBAL_FRAMES  # the plans' frame sets (plan_items)
GLOBAL_RELATIVE_FRAMES = RELATIVE_FRAMES
CHANGE_MODE_FLAG = 1  # MAV_DO_REPOSITION_FLAGS_CHANGE_MODE


@dataclass
class NavigatorConfig:
    """Navigator settings; PX4's parameter names in brackets (PX4's defaults)."""

    takeoff_alt_m: float = 2.5  # [MIS_TAKEOFF_ALT] above home
    rtl_return_alt_m: float = 60.0  # [RTL_RETURN_ALT] above home
    cruise_speed_m_s: float = 5.0  # [MPC_XY_CRUISE]
    takeoff_speed_m_s: float = 1.5  # [MPC_TKO_SPEED]
    speed_up_m_s: float = 3.0  # [MPC_Z_V_AUTO_UP]
    speed_down_m_s: float = 1.5  # [MPC_Z_V_AUTO_DN]
    acc_xy_m_s2: float = 3.0  # [MPC_ACC_HOR]
    acc_z_m_s2: float = 3.0  # [QFS_ACC_Z] vertical acceleration limit, up and down
    yaw_rate_deg_s: float = 45.0  # [MPC_YAWRAUTO_MAX]
    arrival_xy_m: float = 0.5  # a leg is over when the reference has arrived and the
    arrival_z_m: float = 0.3  # vehicle is this close to it


#: Parameter name -> (NavigatorConfig field, unit, min, max, description).
NAV_PARAMS: dict[str, tuple[str, str, float, float, str]] = {
    "MIS_TAKEOFF_ALT": ("takeoff_alt_m", "m", 0.5, 100.0, "Takeoff altitude"),
    "RTL_RETURN_ALT": ("rtl_return_alt_m", "m", 0.5, 500.0, "RTL return altitude"),
    "MPC_XY_CRUISE": ("cruise_speed_m_s", "m/s", 0.5, MAX_SPEED_M_S, "Cruise speed"),
    "MPC_TKO_SPEED": ("takeoff_speed_m_s", "m/s", 0.2, 5.0, "Takeoff climb rate"),
    "MPC_Z_V_AUTO_UP": ("speed_up_m_s", "m/s", 0.2, 8.0, "Auto climb rate"),
    "MPC_Z_V_AUTO_DN": ("speed_down_m_s", "m/s", 0.2, 4.0, "Auto descent rate"),
    "MPC_ACC_HOR": ("acc_xy_m_s2", "m/s^2", 0.5, 10.0, "Horizontal acceleration"),
    "QFS_ACC_Z": ("acc_z_m_s2", "m/s^2", 0.5, 10.0, "Vertical acceleration"),
    "MPC_YAWRAUTO_MAX": ("yaw_rate_deg_s", "deg/s", 5.0, 360.0, "Auto yaw rate"),
}


class Phase(Enum):
    """What the navigator flies now."""

    IDLE = "idle"  # not navigating (disarmed, offboard, landing, failsafe)
    TAKEOFF = "takeoff"
    HOLD = "hold"  # AUTO.LOITER: hold a point, or fly to a reposition target
    RTL_CLIMB = "rtl_climb"
    RTL_RETURN = "rtl_return"
    RTL_LAND = "rtl_land"
    MISSION = "mission"  # AUTO.MISSION: the plan (``mission_flight``)
    LAND = "land"  # AUTO.LAND: descend over the point it began at


@dataclass(frozen=True)
class Reposition:
    """A go-to target (paper frame), yaw [rad] (None: keep) and speed [m/s] (None: cruise)."""

    pos_m: Vec3
    psi_rad: float | None
    speed_m_s: float | None


class Navigator:
    """Position setpoints for the AUTO modes (see the module docstring for the rules)."""

    COMMANDS = frozenset({mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
                          mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_CMD_MISSION_START,
                          mavlink.MAV_CMD_DO_SET_MISSION_CURRENT})

    def __init__(self, config: NavigatorConfig | None = None, home: Home = DEFAULT_HOME) -> None:
        self.config = config if config is not None else NavigatorConfig()
        self.home = home
        self.phase = Phase.IDLE
        self._sub: int | None = None  # the AUTO sub mode the current plan belongs to
        self._segment: Segment | None = None
        self._pos_m: Vec3 = (0.0, 0.0, 0.0)  # last observed position and yaw
        self._psi_rad = 0.0
        self._takeoff_request: tuple[float | None, float | None] = (None, None)  # z, psi
        self._reposition: Reposition | None = None
        self._hold_after_takeoff: tuple[Vec3, float] | None = None
        self._mode_request: tuple[int, int] | None = None  # (from sub mode, to sub mode)
        self._notes: list[tuple[str, int]] = []  # (text, MAV_SEVERITY) for STATUSTEXT
        self.mission = MissionFlight()  # its store is the plan server's (the stack's)
        self._rtl_xy_m: tuple[float, float] = (0.0, 0.0)

    # --- parameters ----------------------------------------------------------------------

    def apply_param(self, name: str, value: float) -> bool:
        """Apply a parameter change (``NAV_PARAMS``); False if the name is not ours."""
        spec = NAV_PARAMS.get(name)
        if spec is None:
            return False
        self.config = dataclasses.replace(self.config, **{spec[0]: float(value)})
        return True

    def limits(self, speed_xy_m_s: float | None = None, speed_up_m_s: float | None = None
               ) -> Limits:
        """Trajectory limits from the settings (a leg may ask for other speeds)."""
        c = self.config
        return Limits(c.cruise_speed_m_s if speed_xy_m_s is None else speed_xy_m_s,
                      c.speed_up_m_s if speed_up_m_s is None else speed_up_m_s,
                      c.speed_down_m_s, c.acc_xy_m_s2, c.acc_z_m_s2,
                      math.radians(c.yaw_rate_deg_s))

    # --- what the stack asks each period -------------------------------------------------

    def observe(self, pos_m: Vec3, psi_rad: float) -> None:
        """The vehicle's estimate of position (paper frame) and yaw, every period."""
        self._pos_m = pos_m
        self._psi_rad = psi_rad

    @property
    def position_m(self) -> Vec3:
        """The last observed position (paper frame)."""
        return self._pos_m

    def release(self) -> None:
        """Not navigating (another motion flies): the next ``step`` plans afresh."""
        self.phase = Phase.IDLE
        self._sub = None
        self._segment = None
        self._reposition = None
        self._hold_after_takeoff = None
        self.mission.leave()

    def take_mode_request(self) -> tuple[int, int] | None:
        """A mode change the navigator wants (takeoff done -> AUTO.LOITER): (from sub mode,
        to sub mode); the stack applies it if the commander is still in the first."""
        req, self._mode_request = self._mode_request, None
        return req

    def take_notes(self) -> list[tuple[str, int]]:
        """Messages for the ground station since the last call: (text, MAV_SEVERITY)."""
        notes, self._notes = self._notes, []
        return notes

    def step(self, t_s: float, sub_mode: int, on_ground: bool
             ) -> tuple[Motion, PositionSetpoint | None]:
        """The motion and setpoint for AUTO ``sub_mode`` at ``t_s`` (call while armed in
        AUTO.TAKEOFF / LOITER / RTL / MISSION, and descending in AUTO.LAND)."""
        if sub_mode != self._sub:
            self._enter(sub_mode, t_s, on_ground)
        if self._reposition is not None and self.phase is Phase.HOLD:
            self._fly_to(self._reposition, t_s)
            self._reposition = None
        self._advance(t_s, on_ground)
        seg = self._segment
        if seg is None:  # RTL or hold on the ground
            return (Motion.LANDED if on_ground else Motion.DESCEND), None
        p, v, a = seg.sample(t_s)
        sp = PositionSetpoint(p, v, a, seg.psi_at(t_s))
        if self.landing:  # descend over the point the return (or the leg) ended at
            return (Motion.LANDED if on_ground else Motion.DESCEND), sp
        return Motion.HOLD, sp

    # --- planning ------------------------------------------------------------------------

    def _leg(self, end_m: Vec3, t_s: float, limits: Limits | None = None,
             psi_end_rad: float | None = None, start_m: Vec3 | None = None) -> Segment:
        start = self._pos_m if start_m is None else start_m
        psi0 = self._psi_rad if self._segment is None else self._segment.psi_at(t_s)
        return Segment(start, end_m, t_s, self.limits() if limits is None else limits,
                       psi0, psi0 if psi_end_rad is None else psi_end_rad)

    @property
    def landing(self) -> bool:
        """Descending (or landed) holding a horizontal point: AUTO.LAND, RTL's landing, a
        plan's NAV_LAND."""
        return self.phase in (Phase.RTL_LAND, Phase.LAND) or (
            self.phase is Phase.MISSION and self.mission.landing)

    def _enter(self, sub_mode: int, t_s: float, on_ground: bool) -> None:
        self._sub = sub_mode
        if sub_mode != AutoSubMode.MISSION:
            self.mission.leave()
        if sub_mode == AutoSubMode.LAND:  # hold the point the descent began at
            self.phase = Phase.LAND
            point, psi = self._pos_m, (self._psi_rad if self._segment is None
                                       else self._segment.psi_at(t_s))
            self._segment = Segment(point, point, t_s, self.limits(), psi, psi)
            return
        self._segment = None
        handover, self._hold_after_takeoff = self._hold_after_takeoff, None
        x, y, z = self._pos_m
        cfg = self.config
        if sub_mode == AutoSubMode.TAKEOFF:
            self.phase = Phase.TAKEOFF
            z_req, psi_req = self._takeoff_request
            self._takeoff_request = (None, None)
            z_to = cfg.takeoff_alt_m
            if z_req is not None and z_req > z_to:
                z_to = z_req
            elif z_req is not None and z_req < z_to - 0.1:
                self._notes.append((f"Using minimum takeoff altitude: {z_to:.2f} m",
                                    mavlink.MAV_SEVERITY_WARNING))
            if z >= z_to:
                self._notes.append(("Already higher than takeoff altitude",
                                    mavlink.MAV_SEVERITY_INFO))
                z_to = z
            self._segment = self._leg((x, y, z_to), t_s, self.limits(
                speed_up_m_s=cfg.takeoff_speed_m_s), psi_req)
        elif sub_mode == AutoSubMode.RTL:
            if on_ground:
                self.phase = Phase.RTL_LAND
                return
            self.phase = Phase.RTL_CLIMB
            self._rtl_xy_m = self._rtl_destination()
            self._segment = self._leg((x, y, max(z, cfg.rtl_return_alt_m)), t_s)
            self._notes.append(("RTL: climbing", mavlink.MAV_SEVERITY_INFO))
        elif sub_mode == AutoSubMode.MISSION:
            self.phase = Phase.MISSION
            self.mission.enter(self, t_s, on_ground)
        else:  # AUTO.LOITER (and any other AUTO mode the commander lets fly: hold)
            self.phase = Phase.HOLD
            if on_ground and handover is None:  # armed on the ground: stay there, motors
                return  # idle, as PX4 waits for a takeoff (and a disarm is allowed)
            point, psi = handover or (self._pos_m, self._psi_rad)
            self._segment = Segment(point, point, t_s, self.limits(), psi, psi)

    def _fly_to(self, rep: Reposition, t_s: float) -> None:
        seg = self._segment
        start = seg.end_m if seg is not None and seg.done(t_s) else self._pos_m
        self._segment = self._leg(rep.pos_m, t_s, self.limits(speed_xy_m_s=rep.speed_m_s),
                                  rep.psi_rad, start_m=start)

    def _arrived(self, t_s: float, xy: bool = True, z: bool = True) -> bool:
        seg = self._segment
        if seg is None or not seg.done(t_s):
            return False
        e = [a - b for a, b in zip(self._pos_m, seg.end_m, strict=True)]
        ok_xy = math.hypot(e[0], e[1]) <= self.config.arrival_xy_m
        ok_z = abs(e[2]) <= self.config.arrival_z_m
        return (ok_xy or not xy) and (ok_z or not z)

    def _rtl_destination(self) -> tuple[float, float]:
        """Where RTL lands: the nearest (horizontally) of home and the rally points."""
        x, y, _ = self._pos_m
        best, best_d = (0.0, 0.0), math.hypot(x, y)
        for it in self.mission.store.items[RALLY]:
            px, py, _ = it.position_nwu_m(self.home)
            d = math.hypot(px - x, py - y)
            if d < best_d:
                best, best_d = (px, py), d
        return best

    def _advance(self, t_s: float, on_ground: bool) -> None:
        """Leg changes: takeoff -> hold there; RTL climb -> return -> land; the plan's."""
        if self.phase is Phase.MISSION:
            self.mission.advance(self, t_s, on_ground)
            return
        seg = self._segment
        if self.phase is Phase.TAKEOFF and self._mode_request is None and self._arrived(
                t_s, xy=False):
            assert seg is not None
            self._hold_after_takeoff = (seg.end_m, seg.psi_end_rad)
            self._mode_request = (int(AutoSubMode.TAKEOFF), int(AutoSubMode.LOITER))
        elif self.phase is Phase.RTL_CLIMB and self._arrived(t_s, xy=False):
            assert seg is not None
            self.phase = Phase.RTL_RETURN
            self._segment = self._leg((*self._rtl_xy_m, seg.end_m[2]), t_s, start_m=seg.end_m)
            where = "home" if self._rtl_xy_m == (0.0, 0.0) else "to rally point"
            self._notes.append((f"RTL: returning {where}", mavlink.MAV_SEVERITY_INFO))
        elif self.phase is Phase.RTL_RETURN and self._arrived(t_s):
            self.phase = Phase.RTL_LAND  # the return's end point stays the reference
            self._notes.append(("RTL: landing", mavlink.MAV_SEVERITY_INFO))

    # --- commands ------------------------------------------------------------------------

    def handle(self, msg: MAVLinkMessage, t_s: float, commander: Commander
               ) -> CommandOutcome | None:
        """NAV_TAKEOFF, NAV_RETURN_TO_LAUNCH, DO_REPOSITION (COMMAND_LONG or _INT) -> the
        ack PX4 gives; None for other messages. ``commander`` switches the modes."""
        if msg.get_type() not in ("COMMAND_LONG", "COMMAND_INT"):
            return None
        cmd = int(msg.command)
        if cmd not in self.COMMANDS:
            return None
        cfg = commander.config
        if not addressed_to(msg, cfg.sysid, cfg.compid):
            return CommandOutcome()
        out = CommandOutcome()
        m = mavlink
        if cmd == m.MAV_CMD_NAV_TAKEOFF:
            result = self._takeoff(msg, t_s, commander, out)
        elif cmd == m.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = self._switch(commander, AutoSubMode.RTL, t_s, out)
        elif cmd == m.MAV_CMD_DO_SET_MISSION_CURRENT:
            result = self._set_current(float(msg.param1))
        elif cmd == m.MAV_CMD_MISSION_START:
            p1 = float(msg.param1)
            result = m.MAV_RESULT_ACCEPTED
            if p1 != 0.0 and not math.isnan(p1):  # param1: the first item (0: as it is)
                result = self._set_current(p1)
            if result == m.MAV_RESULT_ACCEPTED:
                result = self._switch(commander, AutoSubMode.MISSION, t_s, out)
        else:
            result = self._reposition_command(msg, t_s, commander, out)
        out.ack = command_ack(cmd, result, *sender_of(msg))
        return out

    def _set_current(self, seq: float) -> int:
        """MAV_CMD_DO_SET_MISSION_CURRENT param1 (PX4: DENIED if not in the plan)."""
        ok = math.isfinite(seq) and seq == int(seq) and self.mission.store.set_current(int(seq))
        return mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_DENIED

    def _switch(self, commander: Commander, sub_mode: int, t_s: float,
                out: CommandOutcome) -> int:
        result, events = commander.set_mode(MainMode.AUTO, sub_mode, t_s)
        out.events.extend(events)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        return result

    def _takeoff(self, msg: MAVLinkMessage, t_s: float, commander: Commander,
                 out: CommandOutcome) -> int:
        alt = float(msg.param7) if msg.get_type() == "COMMAND_LONG" else float(msg.z)
        psi = float(msg.param4)
        z_req = None
        if not math.isnan(alt):
            z_req = alt - self.home.alt_amsl_m
            if not (math.isfinite(z_req) and z_req <= MAX_ALTITUDE_M):
                return mavlink.MAV_RESULT_DENIED
        if math.isinf(psi):
            return mavlink.MAV_RESULT_DENIED
        result = self._switch(commander, AutoSubMode.TAKEOFF, t_s, out)
        if result == mavlink.MAV_RESULT_ACCEPTED:
            self._takeoff_request = (z_req, None if math.isnan(psi) else yaw_ned_to_nwu(psi))
            self._sub = None  # a takeoff command while in AUTO.TAKEOFF plans again
        return result

    def _target(self, msg: MAVLinkMessage) -> Vec3 | None:
        """The reposition target in the paper frame, or None if it cannot be flown."""
        x, y, z = self._pos_m
        if msg.get_type() == "COMMAND_INT":
            if msg.frame in GLOBAL_AMSL_FRAMES:
                home_alt = 0.0
            elif msg.frame in GLOBAL_RELATIVE_FRAMES:
                home_alt = self.home.alt_amsl_m
            else:
                return None
            unset = INT32_MAX in (msg.x, msg.y)
            lat, lon = (math.nan, math.nan) if unset else (msg.x * 1e-7, msg.y * 1e-7)
            alt = float(msg.z) + home_alt
        else:
            lat, lon, alt = float(msg.param5), float(msg.param6), float(msg.param7)
        if math.isfinite(lat) and math.isfinite(lon):
            if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                return None
            x, y, _ = geodetic_to_nwu(lat, lon, self.home.alt_amsl_m, self.home)
        elif not (math.isnan(lat) or math.isnan(lon)):
            return None  # infinite
        if not math.isnan(alt):
            z = alt - self.home.alt_amsl_m
        if not (math.isfinite(z) and 0.0 <= z <= MAX_ALTITUDE_M):
            return None
        if math.hypot(x, y) > MAX_REPOSITION_DISTANCE_M:
            return None
        return (x, y, z)

    def _reposition_command(self, msg: MAVLinkMessage, t_s: float, commander: Commander,
                            out: CommandOutcome) -> int:
        target = self._target(msg)
        psi, speed, flags = float(msg.param4), float(msg.param1), float(msg.param2)
        if target is None or math.isinf(psi):
            return mavlink.MAV_RESULT_DENIED
        change_mode = math.isfinite(flags) and int(flags) & CHANGE_MODE_FLAG
        if change_mode:
            result = self._switch(commander, AutoSubMode.LOITER, t_s, out)
            if result != mavlink.MAV_RESULT_ACCEPTED:
                return result
        in_hold = commander.main_mode == MainMode.AUTO and commander.sub_mode == AutoSubMode.LOITER
        if not commander.armed:
            self._notes.append(("Reposition ignored: not armed", mavlink.MAV_SEVERITY_INFO))
        elif in_hold:
            ok_speed = math.isfinite(speed) and 0.0 < speed <= MAX_SPEED_M_S
            self._reposition = Reposition(target, None if math.isnan(psi) else yaw_ned_to_nwu(psi),
                                          speed if ok_speed else None)
        return mavlink.MAV_RESULT_ACCEPTED

    # --- events --------------------------------------------------------------------------

    def events(self, t_s: float, commander: Commander) -> list[FlightEvent]:
        """Apply a pending mode request and turn the notes into flight events."""
        events: list[FlightEvent] = []
        req = self.take_mode_request()
        if req is not None and commander.main_mode == MainMode.AUTO and (
                commander.sub_mode == req[0]):
            events.extend(commander.set_mode(MainMode.AUTO, req[1], t_s)[1])
        for text, severity in self.take_notes():
            events.append(commander.note(t_s, text, severity))
        return events
