"""The vehicle's commander (PX4-like, pure): arming, modes, commands, the offboard failsafe.

No sockets, no clocks: every call takes the simulated time ``t_s`` [s]. The commander
decides *what* the vehicle should do (``Commander.motion``: follow the offboard, hold, level,
descend); the pilot (``sim_vehicle.flightstack.pilot``) turns it into rotor commands; the
vehicle process reports ground contact through ``update(t_s, on_ground)``.

PX4 conventions reproduced (so QGroundControl, MAVSDK and MAVProxy decode the modes):

- HEARTBEAT ``type`` MAV_TYPE_QUADROTOR, ``autopilot`` MAV_AUTOPILOT_PX4;
- ``custom_mode`` is PX4's ``px4_custom_mode`` union (``px4_custom_mode.h``): bytes 0-1
  reserved, byte 2 main mode, byte 3 sub mode, i.e. ``main << 16 | sub << 24``
  (OFFBOARD = 393216, AUTO.LAND = 100925440);
- ``base_mode`` has CUSTOM_MODE_ENABLED, SAFETY_ARMED when armed, and the
  MANUAL_INPUT/STABILIZE/GUIDED/AUTO flags PX4 sets for the reported mode;
- MAV_CMD_COMPONENT_ARM_DISARM param1 1/0, param2 21196 forces; MAV_CMD_DO_SET_MODE param1
  base mode with the custom flag, param2 main mode, param3 sub mode;
- offboard entry: PX4 requires a setpoint stream at > 2 Hz, present for more than a second
  before switching to (or arming in) OFFBOARD (docs.px4.io, "Offboard Mode"), and leaves
  OFFBOARD when setpoints are older than COM_OF_LOSS_T (PX4 ``offboardCheck.cpp``). Here:
  ``offboard_min_rate_hz`` (2), ``offboard_min_stream_s`` (1.0), ``setpoint_timeout_s``
  (0.5; PX4's own default is 1.0 s);
- auto-disarm: COM_DISARM_LAND (2 s landed after a flight), COM_DISARM_PRFLT (10 s armed
  without taking off).

Offboard loss failsafe (only while armed in OFFBOARD): the reported mode becomes AUTO.LAND,
system_status CRITICAL, phases LEVEL (``failsafe_level_s``) -> DESCEND -> LANDED -> disarm.
It is cleared by disarming or by any accepted mode change (OFFBOARD again only with a fresh
stream), like PX4, which never re-enters OFFBOARD by itself.

Supported modes: OFFBOARD, AUTO.LOITER (Hold), AUTO.TAKEOFF, AUTO.RTL, AUTO.MISSION (what
they fly, and the takeoff, return, reposition and mission commands, is the navigator's:
``navigator.py``), AUTO.LAND. A mode may also be refused for the moment by ``mode_guard``
(the stack's: AUTO.MISSION without a stored mission plan, as PX4 "no valid mission").
The manual modes are refused like PX4 refuses them without RC ("no manual control input");
other AUTO sub modes are denied.

The stream and capability commands (REQUEST_MESSAGE, SET/GET_MESSAGE_INTERVAL, …) are
``stream_commands.StreamCommands``'s, as PX4's mavlink module answers them, not its commander.

MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN param1 1 (disarmed only) reboots the flight stack: settings
PX4 applies only at reboot (MAV_SYS_ID) take effect (``OnboardFlightStack.reboot``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.gcs_messages import command_ack, statustext
from qfsitl.mavlink.ids import DEFAULT_COMPID, DEFAULT_SYSID
from qfsitl.mavlink.message import MAVLinkMessage
from qfsitl.mavlink.px4_modes import (
    FORCE_MAGIC,
    MANUAL_MODES,
    MODE_FLAGS,
    AutoSubMode,
    MainMode,
    decode_custom_mode,
    encode_custom_mode,
    mode_name,
)
from qfsitl.mavlink.routing import addressed_to, sender_of


class FailsafePhase(Enum):
    """Offboard-loss failsafe phase; the vehicle app implements the motion of each."""

    NONE = "none"
    LEVEL = "level"  # hold attitude level, thrust for hover
    DESCEND = "descend"  # descend level at a gentle rate
    LANDED = "landed"  # on the ground, motors idle, waiting for the disarm


class Motion(Enum):
    """What the vehicle app should do now."""

    IDLE = "idle"  # disarmed: motors off
    EXTERNAL = "external"  # OFFBOARD: apply the offboard commands
    HOLD = "hold"  # AUTO.LOITER/TAKEOFF/RTL: fly the navigator's setpoint (hold, climb, go)
    LEVEL = "level"  # failsafe phase 1
    DESCEND = "descend"  # failsafe phase 2, or AUTO.LAND in the air
    LANDED = "landed"  # on the ground in a landing: motors idle until the disarm


#: (main, sub) modes the vehicle app implements.
SUPPORTED_MODES: frozenset[tuple[int, int]] = frozenset(
    {
        (MainMode.OFFBOARD, 0),
        (MainMode.AUTO, AutoSubMode.LOITER),
        (MainMode.AUTO, AutoSubMode.TAKEOFF),
        (MainMode.AUTO, AutoSubMode.RTL),
        (MainMode.AUTO, AutoSubMode.LAND),
        (MainMode.AUTO, AutoSubMode.MISSION),
    }
)


@dataclass
class CommanderConfig:
    """Commander settings; times in simulated seconds. Param names in brackets."""

    sysid: int = DEFAULT_SYSID
    compid: int = DEFAULT_COMPID
    setpoint_timeout_s: float = 0.5  # [COM_OF_LOSS_T] setpoint age that triggers failsafe
    offboard_min_rate_hz: float = 2.0  # stream must be faster than this (max gap 1/rate)
    offboard_min_stream_s: float = 1.0  # [QFS_OF_STREAM_T] stream age before OFFBOARD
    failsafe_level_s: float = 0.5  # [QFS_FS_LEVEL_T] LEVEL phase before DESCEND
    disarm_land_s: float = 2.0  # [COM_DISARM_LAND] landed time before auto-disarm (<0 off)
    disarm_preflight_s: float = 10.0  # [COM_DISARM_PRFLT] armed without takeoff (<=0 off)
    initial_mode: tuple[int, int] = (MainMode.AUTO, AutoSubMode.LOITER)
    supported_modes: frozenset[tuple[int, int]] = SUPPORTED_MODES


#: Parameter name -> CommanderConfig field, for ``Commander.apply_param``.
PARAM_FIELDS: dict[str, str] = {
    "COM_OF_LOSS_T": "setpoint_timeout_s",
    "COM_DISARM_LAND": "disarm_land_s",
    "COM_DISARM_PRFLT": "disarm_preflight_s",
    "QFS_OF_STREAM_T": "offboard_min_stream_s",
    "QFS_FS_LEVEL_T": "failsafe_level_s",
}


@dataclass(frozen=True)
class HeartbeatFields:
    """Everything HEARTBEAT carries (see ``gcs_messages.heartbeat``)."""

    type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int
    mavlink_version: int = 3


@dataclass(frozen=True)
class FlightEvent:
    """Something the commander did, for STATUSTEXT and telemetry (``qfsitl/<v>/events``)."""

    t_s: float
    kind: str  # armed, disarmed, mode, rejected, failsafe, failsafe_phase, failsafe_cleared,
    # emergency
    text: str
    severity: int  # MAV_SEVERITY_*
    mode: str  # mode name after the event
    armed: bool  # armed after the event

    def statustext(self) -> MAVLinkMessage:
        """The STATUSTEXT announcing this event."""
        return statustext(self.text, self.severity)


@dataclass
class CommandOutcome:
    """Result of handling one command: the ack, extra replies, ids to send, events."""

    ack: MAVLinkMessage | None = None
    messages: list[MAVLinkMessage] = field(default_factory=list)
    send_now: list[int] = field(default_factory=list)  # build + send right after the ack
    events: list[FlightEvent] = field(default_factory=list)
    reboot: bool = False  # MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN accepted: reboot after the ack

    def replies(self) -> list[MAVLinkMessage]:
        """Ack, extra messages and event STATUSTEXTs, in sending order (not ``send_now``)."""
        out = [] if self.ack is None else [self.ack]
        out.extend(self.messages)
        out.extend(ev.statustext() for ev in self.events)
        return out


def _as_int(x: float, default: int = -1) -> int:
    try:
        return int(x)
    except (ValueError, OverflowError, TypeError):
        return default


class Commander:
    """PX4-like commander state machine (see the module docstring for the rules)."""

    def __init__(self, config: CommanderConfig | None = None) -> None:
        self.config = config if config is not None else CommanderConfig()
        self._armed = False
        self._main, self._sub = (int(v) for v in self.config.initial_mode)
        self._phase = FailsafePhase.NONE
        self._phase_t_s = 0.0
        self._emergency = False
        self._on_ground = True
        self._armed_t_s = 0.0
        self._has_flown = False
        self._landed_since_t_s: float | None = 0.0
        self._last_sp_t_s: float | None = None
        self._stream_start_t_s: float | None = None
        #: (main, sub) -> why the mode cannot be entered now, or None (set by the stack)
        self.mode_guard: Callable[[int, int], str | None] | None = None

    # --- state ---------------------------------------------------------------------------

    @property
    def armed(self) -> bool:
        """True while the motors are armed."""
        return self._armed

    @property
    def main_mode(self) -> int:
        """Reported PX4 main mode (AUTO during a failsafe)."""
        return self._main

    @property
    def sub_mode(self) -> int:
        """Reported PX4 sub mode (0 unless AUTO)."""
        return self._sub

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT custom_mode, PX4 encoding."""
        return encode_custom_mode(self._main, self._sub)

    @property
    def mode_name(self) -> str:
        """Reported mode as PX4 names it (``OFFBOARD``, ``AUTO.LAND``...)."""
        return mode_name(self._main, self._sub)

    @property
    def failsafe_phase(self) -> FailsafePhase:
        """Offboard-loss failsafe phase (NONE when not in failsafe)."""
        return self._phase

    @property
    def in_failsafe(self) -> bool:
        """True during an offboard-loss failsafe."""
        return self._phase is not FailsafePhase.NONE

    @property
    def system_status(self) -> int:
        """MAV_STATE: EMERGENCY, CRITICAL (failsafe), ACTIVE (armed) or STANDBY."""
        if self._emergency:
            return mavlink.MAV_STATE_EMERGENCY
        if self.in_failsafe:
            return mavlink.MAV_STATE_CRITICAL
        return mavlink.MAV_STATE_ACTIVE if self._armed else mavlink.MAV_STATE_STANDBY

    @property
    def motion(self) -> Motion:
        """What the vehicle app should do now (see ``Motion``)."""
        if not self._armed:
            return Motion.IDLE
        phase = self._phase
        if phase is FailsafePhase.LEVEL:
            return Motion.LEVEL
        if phase is FailsafePhase.DESCEND:
            return Motion.DESCEND
        if phase is FailsafePhase.LANDED:
            return Motion.LANDED
        if self._main == MainMode.OFFBOARD:
            return Motion.EXTERNAL
        if self._main == MainMode.AUTO and self._sub == AutoSubMode.LAND:
            return Motion.LANDED if self._on_ground and self._has_flown else Motion.DESCEND
        return Motion.HOLD

    def heartbeat_fields(self) -> HeartbeatFields:
        """HEARTBEAT content for the current state."""
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MODE_FLAGS.get(self._main, 0)
        if self._armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        return HeartbeatFields(
            type=mavlink.MAV_TYPE_QUADROTOR,
            autopilot=mavlink.MAV_AUTOPILOT_PX4,
            base_mode=base,
            custom_mode=self.custom_mode,
            system_status=self.system_status,
        )

    def landed_state(self, on_ground: bool | None = None) -> int:
        """MAV_LANDED_STATE for EXTENDED_SYS_STATE (``on_ground`` defaults to the last one)."""
        ground = self._on_ground if on_ground is None else on_ground
        if not self._armed or ground:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.motion is Motion.DESCEND:
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    # --- setpoint stream -----------------------------------------------------------------

    def note_setpoint(self, t_s: float) -> None:
        """Record an offboard setpoint/actuator command received at ``t_s`` [s]."""
        max_gap = 1.0 / self.config.offboard_min_rate_hz
        last = self._last_sp_t_s
        if last is None or t_s - last > max_gap or t_s < last:
            self._stream_start_t_s = t_s
        self._last_sp_t_s = t_s

    def setpoint_age_s(self, t_s: float) -> float:
        """Time since the last setpoint [s] (inf if none yet)."""
        return math.inf if self._last_sp_t_s is None else t_s - self._last_sp_t_s

    def offboard_signal_ok(self, t_s: float) -> bool:
        """PX4 proof of life: stream faster than the minimum rate, for the minimum time."""
        cfg = self.config
        if self._last_sp_t_s is None or self._stream_start_t_s is None:
            return False
        max_age_s = min(1.0 / cfg.offboard_min_rate_hz, cfg.setpoint_timeout_s)
        fresh = t_s - self._last_sp_t_s <= max_age_s
        return fresh and t_s - self._stream_start_t_s >= cfg.offboard_min_stream_s

    # --- actions (also usable in-process, without MAVLink) --------------------------------

    def _event(self, t_s: float, kind: str, text: str, severity: int) -> FlightEvent:
        return FlightEvent(t_s, kind, text, severity, self.mode_name, self._armed)

    def note(self, t_s: float, text: str, severity: int) -> FlightEvent:
        """An informational flight event (kind ``info``), e.g. the navigator's."""
        return self._event(t_s, "info", text, severity)

    def arm_denial(self, t_s: float) -> str | None:
        """Why arming would be refused now (None: the pre-arm checks pass). SYS_STATUS reports
        the answer as MAV_SYS_STATUS_PREARM_CHECK, which MAVSDK reads as ``is_armable``."""
        if self._emergency:
            return "Arming denied: emergency"
        if self.in_failsafe:
            return "Arming denied: failsafe active"
        if self._main == MainMode.AUTO and self._sub == AutoSubMode.LAND:
            return "Arming denied: Land mode"
        if self._main == MainMode.OFFBOARD and not self.offboard_signal_ok(t_s):
            return "Arming denied: no offboard signal"
        return None

    @property
    def in_emergency(self) -> bool:
        """True from a physics divergence until a forced arm or a disarm clears it."""
        return self._emergency

    def arm(self, t_s: float, force: bool = False) -> tuple[int, list[FlightEvent]]:
        """Arm; returns (MAV_RESULT, events). ``force`` skips the checks (PX4 21196)."""
        if self._armed:
            return mavlink.MAV_RESULT_ACCEPTED, []
        if not force:
            reason = self.arm_denial(t_s)
            if reason is not None:
                ev = self._event(t_s, "rejected", reason, mavlink.MAV_SEVERITY_CRITICAL)
                return mavlink.MAV_RESULT_DENIED, [ev]
        self._armed = True
        self._emergency = False  # only a forced arm gets here during an emergency
        self._armed_t_s = t_s
        self._has_flown = not self._on_ground
        self._landed_since_t_s = t_s if self._on_ground else None
        text = "Armed (forced)" if force else "Armed"
        return mavlink.MAV_RESULT_ACCEPTED, [
            self._event(t_s, "armed", text, mavlink.MAV_SEVERITY_INFO)
        ]

    def disarm(
        self, t_s: float, force: bool = False, reason: str = "Disarmed"
    ) -> tuple[int, list[FlightEvent]]:
        """Disarm (refused in the air unless ``force``); returns (MAV_RESULT, events)."""
        if not self._armed:
            return mavlink.MAV_RESULT_ACCEPTED, []
        if not force and not self._on_ground:
            ev = self._event(
                t_s, "rejected", "Disarming denied: not landed", mavlink.MAV_SEVERITY_CRITICAL
            )
            return mavlink.MAV_RESULT_DENIED, [ev]
        self._armed = False
        self._phase = FailsafePhase.NONE
        self._emergency = False
        return mavlink.MAV_RESULT_ACCEPTED, [
            self._event(t_s, "disarmed", reason, mavlink.MAV_SEVERITY_INFO)
        ]

    def set_mode(self, main_mode: int, sub_mode: int, t_s: float) -> tuple[int, list[FlightEvent]]:
        """Switch mode; returns (MAV_RESULT, events). OFFBOARD needs the setpoint stream."""
        if main_mode != MainMode.AUTO:
            sub_mode = 0
        name = mode_name(main_mode, sub_mode)
        warn = mavlink.MAV_SEVERITY_WARNING
        if (main_mode, sub_mode) not in self.config.supported_modes:
            if main_mode in MANUAL_MODES:
                text = f"Switching to {name} not possible: no manual control input"
                return mavlink.MAV_RESULT_TEMPORARILY_REJECTED, [
                    self._event(t_s, "rejected", text, warn)
                ]
            text = f"Mode {name} not supported"
            return mavlink.MAV_RESULT_DENIED, [self._event(t_s, "rejected", text, warn)]
        why = None if self.mode_guard is None else self.mode_guard(main_mode, sub_mode)
        if why is not None:
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED, [
                self._event(t_s, "rejected", f"Switching to {name} rejected: {why}", warn)
            ]
        if main_mode == MainMode.OFFBOARD and not self.offboard_signal_ok(t_s):
            text = "Switching to Offboard rejected: no offboard signal"
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED, [
                self._event(t_s, "rejected", text, warn)
            ]
        events: list[FlightEvent] = []
        was_failsafe = self.in_failsafe
        changed = (main_mode, sub_mode) != (self._main, self._sub) or was_failsafe
        self._main, self._sub = int(main_mode), int(sub_mode)
        if was_failsafe:
            self._phase = FailsafePhase.NONE
            text = f"Failsafe cleared: {name}"
            events.append(self._event(t_s, "failsafe_cleared", text, mavlink.MAV_SEVERITY_NOTICE))
        if changed:
            events.append(self._event(t_s, "mode", f"Mode: {name}", mavlink.MAV_SEVERITY_INFO))
        return mavlink.MAV_RESULT_ACCEPTED, events

    def trigger_emergency(self, t_s: float, reason: str) -> list[FlightEvent]:
        """Report an emergency (e.g. the physics diverged): system_status EMERGENCY."""
        self._emergency = True
        return [
            self._event(t_s, "emergency", f"Emergency: {reason}", mavlink.MAV_SEVERITY_EMERGENCY)
        ]

    def apply_param(self, name: str, value: float) -> bool:
        """Apply a parameter change (``PARAM_FIELDS``); False if the name is not ours."""
        fld = PARAM_FIELDS.get(name)
        if fld is None:
            return False
        change: dict[str, Any] = {fld: float(value)}  # a float field of CommanderConfig
        self.config = dataclasses.replace(self.config, **change)
        return True

    # --- periodic update -----------------------------------------------------------------

    def update(self, t_s: float, on_ground: bool) -> list[FlightEvent]:
        """Advance the state machine to ``t_s`` [s] with the vehicle's ground contact."""
        cfg = self.config
        events: list[FlightEvent] = []
        self._on_ground = on_ground
        if not self._armed:
            return events
        if on_ground:
            if self._landed_since_t_s is None:
                self._landed_since_t_s = t_s
        else:
            self._landed_since_t_s = None
            self._has_flown = True

        # offboard loss -> failsafe
        if (
            self._main == MainMode.OFFBOARD
            and self._phase is FailsafePhase.NONE
            and self.setpoint_age_s(t_s) > cfg.setpoint_timeout_s
        ):
            self._main, self._sub = int(MainMode.AUTO), int(AutoSubMode.LAND)
            self._phase = FailsafePhase.LANDED if on_ground else FailsafePhase.LEVEL
            self._phase_t_s = t_s
            text = "Failsafe: offboard signal lost, landing"
            events.append(self._event(t_s, "failsafe", text, mavlink.MAV_SEVERITY_CRITICAL))

        # failsafe phases
        if self._phase is FailsafePhase.LEVEL and on_ground:
            self._set_phase(t_s, FailsafePhase.LANDED, "Failsafe: landed", events)
        elif self._phase is FailsafePhase.LEVEL and t_s - self._phase_t_s >= cfg.failsafe_level_s:
            self._set_phase(t_s, FailsafePhase.DESCEND, "Failsafe: descending", events)
        elif self._phase is FailsafePhase.DESCEND and on_ground:
            self._set_phase(t_s, FailsafePhase.LANDED, "Failsafe: landed", events)

        # auto-disarm
        landed_for = None if self._landed_since_t_s is None else t_s - self._landed_since_t_s
        if landed_for is not None:
            if self._phase is FailsafePhase.LANDED or self._has_flown:
                if cfg.disarm_land_s >= 0 and landed_for >= cfg.disarm_land_s:
                    _, evs = self.disarm(t_s, reason="Landing detected: disarmed")
                    events.extend(evs)
            elif cfg.disarm_preflight_s > 0 and t_s - self._armed_t_s >= cfg.disarm_preflight_s:
                _, evs = self.disarm(t_s, reason="Disarmed: no takeoff after arming")
                events.extend(evs)
        return events

    def _set_phase(
        self, t_s: float, phase: FailsafePhase, text: str, events: list[FlightEvent]
    ) -> None:
        self._phase = phase
        self._phase_t_s = t_s
        events.append(self._event(t_s, "failsafe_phase", text, mavlink.MAV_SEVERITY_WARNING))

    # --- MAVLink -------------------------------------------------------------------------

    def handle(self, msg: MAVLinkMessage, t_s: float) -> CommandOutcome | None:
        """Dispatch COMMAND_LONG, COMMAND_INT and SET_MODE; None for other messages."""
        mtype = msg.get_type()
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            return self.handle_command(msg, t_s)
        if mtype == "SET_MODE":
            return self.handle_set_mode(msg, t_s)
        return None

    def handle_set_mode(self, msg: MAVLinkMessage, t_s: float) -> CommandOutcome:
        """SET_MODE (deprecated message): applied like DO_SET_MODE, acked as PX4 does."""
        if getattr(msg, "target_system", 0) not in (0, self.config.sysid):
            return CommandOutcome()
        sender = sender_of(msg)
        cmd = mavlink.MAV_CMD_DO_SET_MODE
        if not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return CommandOutcome(ack=command_ack(cmd, mavlink.MAV_RESULT_DENIED, *sender))
        main, sub = decode_custom_mode(msg.custom_mode)
        result, events = self.set_mode(main, sub, t_s)
        return CommandOutcome(ack=command_ack(cmd, result, *sender), events=events)

    def handle_command(self, msg: MAVLinkMessage, t_s: float) -> CommandOutcome:
        """COMMAND_LONG / COMMAND_INT -> COMMAND_ACK (+ replies); unknown -> UNSUPPORTED."""
        cfg = self.config
        if not addressed_to(msg, cfg.sysid, cfg.compid):
            return CommandOutcome()
        cmd = int(msg.command)
        sender = sender_of(msg)
        p1, p2, p3 = float(msg.param1), float(msg.param2), float(msg.param3)
        out = CommandOutcome()
        result = mavlink.MAV_RESULT_UNSUPPORTED
        m = mavlink

        if cmd == m.MAV_CMD_COMPONENT_ARM_DISARM:
            force = p2 == FORCE_MAGIC  # NaN (MAVSDK's unused param2) is not the magic
            if p1 == 1.0:
                result, out.events = self.arm(t_s, force=force)
            elif p1 == 0.0:
                result, out.events = self.disarm(t_s, force=force)
            else:
                result = m.MAV_RESULT_DENIED
        elif cmd == m.MAV_CMD_DO_SET_MODE:
            if _as_int(p1, 0) & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                result, out.events = self.set_mode(_as_int(p2), _as_int(p3, 0), t_s)
            else:
                result = m.MAV_RESULT_DENIED
        elif cmd == m.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            # param1 1 = reboot the autopilot (PX4 refuses it while armed); shutdown and
            # bootloader are refused: no input ends the process
            if p1 == 1.0 and not self._armed:
                result, out.reboot = m.MAV_RESULT_ACCEPTED, True
            else:
                result = m.MAV_RESULT_DENIED
        elif cmd == m.MAV_CMD_PREFLIGHT_STORAGE:
            # PX4 (Commander.cpp): param1 only, the parameters (0 load, 1 save, 2 reset);
            # param2 (mission storage) is not read, plans stay as they are. Here the table
            # lives in memory: load and save have nothing to do; reset is refused
            if self._armed:
                result = m.MAV_RESULT_TEMPORARILY_REJECTED
            else:
                result = m.MAV_RESULT_ACCEPTED if p1 in (0.0, 1.0) else m.MAV_RESULT_DENIED
        elif cmd == m.MAV_CMD_NAV_LAND:
            result, out.events = self.set_mode(MainMode.AUTO, AutoSubMode.LAND, t_s)

        out.ack = command_ack(cmd, result, *sender)
        return out
