"""``qfsitl offboard --stack px4|ardupilot``: the paper's position loop as a companion
computer flying a real flight stack, which closes attitude (as on the real vehicle).

Per control period, on the stack's own clock: the stack's estimate (LOCAL_POSITION_NED +
ATTITUDE_QUATERNION, requested at the control rate with MAV_CMD_SET_MESSAGE_INTERVAL; the
newest of whatever has arrived, the older ones skipped and counted, so that the companion never
falls behind a stack running faster than it can take every sample) goes through the flatness
position loop and yaw compensator (eqs. 8-9, 12-13), and the attitude reference and thrust
go back as SET_ATTITUDE_TARGET (quaternion NED <- FRD, rates ignored,
``thrust = U1 / (4 b Ω_max²)``, the normalized thrust of the stack's thrust model — see
``sim_vehicle/data/{px4,ardupilot}``, where the stacks' thrust curves are set to the
vehicle's quadratic one).

- PX4: the API link (PX4 sends from ``vehicle_offboard_port(N)`` to ``offboard_port(N)``,
  where we listen); a GCS heartbeat at 1 Hz (PX4 wants a data link to arm); the setpoint
  stream for a second before the switch to OFFBOARD, then arming; at the end AUTO.LOITER,
  on Ctrl-C AUTO.LAND.
- ArduCopter: MAVLink on TCP 5760+10N; GUIDED_NOGPS with ``GUID_OPTIONS`` bit 3 (thrust is
  thrust) and ``ATC_ANGLE_BOOST`` 0 (the loop's U1 is the whole thrust already), both set
  here by PARAM_SET; at the end GUIDED (position hold), on Ctrl-C LAND.

The companion flies one system, ``--sysid`` (default: PX4 instance N is system N + 1, as PX4's
``rcS`` sets ``MAV_SYS_ID``; ArduCopter is system 1, its ``MAV_SYSID``, on every
instance): messages from any other system (ArduCopter routes its ground stations' messages to
every link) are ignored and counted. Mid-mission it watches the stack's HEARTBEAT: when the
stack leaves the companion's mode or disarms (a ground station switching mode, a failsafe), it
stops commanding, warns naming the mode, records the event (telemetry ``warning``), leaves the
vehicle to whoever took it and exits EXIT_MODE_LOST (4), as ``qfsitl offboard`` does.

The link (:mod:`qfsitl.apps.offboard.stack_link`) decodes only the six ids the companion
reads (HEARTBEAT, COMMAND_ACK, STATUSTEXT, the two estimate messages and GPS_GLOBAL_ORIGIN,
which ArduCopter must have sent before it is armed: ``StackCompanion._prepare``), with the lean
codec; the stack is asked to stop streaming every other id it sends (MAV_CMD_SET_MESSAGE_INTERVAL
with interval -1: "stop the stream" in PX4's ``MavlinkReceiver::set_message_interval`` and
"stop sending" in ArduPilot's ``GCS_MAVLINK::set_message_interval``), at most
``QUIET_ATTEMPTS`` times per id (an id that is no stream keeps coming and stays skipped).
The companion's GCS heartbeat goes out every second of the stack's time or of wall time,
whichever comes first (in lockstep the stack's link timeouts run on its own clock).

The phases (boot, ekf_ready, takeoff, settle, mission, handover) are recorded with wall
time, stack time and the companion's CPU time in ``metrics.json`` (``phases``):
``bench/bridge.py`` reads them.

Before the mission's t = 0 the vehicle takes off and settles at the reference's start pose
under the same loop. The run log takes the stack's estimate as the vehicle's state (the
bridged vehicle's truth is in its telemetry); rotor columns are NaN (the stack mixes).
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.apps.offboard.approach import approach_config, rest_rule, start_rule
from qfsitl.apps.offboard.gate_report import WAITING_S, GateReport
from qfsitl.apps.offboard.stack_link import StackLink
from qfsitl.compose import blocks as setup
from qfsitl.control.controller import FlatnessController
from qfsitl.math.rotations import Quat, quat_to_euler
from qfsitl.mavlink import lean
from qfsitl.mavlink.ardupilot_modes import GUID_OPTIONS_THRUST_AS_THRUST, CopterMode
from qfsitl.mavlink.frames import (
    pos_ned_to_nwu,
    quat_ned_frd_to_nwu_flu,
    quat_nwu_flu_to_ned_frd,
    rates_frd_to_flu,
    vel_ned_to_nwu,
)
from qfsitl.mavlink.ids import ARDUPILOT_SYSID, sysid_for_instance, valid_sysid
from qfsitl.mavlink.px4_modes import (
    AutoSubMode,
    MainMode,
    decode_custom_mode,
    encode_custom_mode,
    mode_name,
)
from qfsitl.mission import Mission
from qfsitl.runtime import phases, run_log
from qfsitl.runtime.collector import hold_collector
from qfsitl.runtime.exit_codes import (
    EXIT_CHECK_FAILED,
    EXIT_INTERRUPTED,
    EXIT_MODE_LOST,
    EXIT_OK,
    EXIT_VEHICLE_LOST,
)
from qfsitl.runtime.options import STACK_RATE_HZ
from qfsitl.runtime.output import report_log
from qfsitl.runtime.plot_workers import PlotWorkers
from qfsitl.runtime.progress import Progress
from qfsitl.runtime.run_log import RunLog

M = mavlink


def px4_mode_name(custom_mode: int) -> str:
    """PX4's name of a custom_mode: ``OFFBOARD``, ``AUTO.LOITER``."""
    return mode_name(*decode_custom_mode(custom_mode))


def copter_mode_name(custom_mode: int) -> str:
    """ArduCopter's name of a custom_mode: ``GUIDED_NOGPS``, ``LAND``; ``MODE(n)`` if unknown."""
    try:
        return CopterMode(custom_mode).name
    except ValueError:
        return f"MODE({custom_mode})"


IGNORE_RATES = (M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                | M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                | M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)

#: the ids the companion reads; every other id is skipped by its header
LPN = lean.Layout(M.MAVLink_local_position_ned_message)
ATT = lean.Layout(M.MAVLink_attitude_quaternion_message)
ORIGIN = lean.Layout(M.MAVLink_gps_global_origin_message)
READ_LAYOUTS = (lean.Layout(M.MAVLink_heartbeat_message),
                lean.Layout(M.MAVLink_command_ack_message),
                lean.Layout(M.MAVLink_statustext_message), LPN, ATT, ORIGIN)
#: the streams the companion asks for, at the control rate
ESTIMATE_IDS = (LPN.msgid, ATT.msgid)
#: wall seconds between requests of the streams (and of the EKF origin) while not ready
REQUEST_S = 2.0
#: times a stream is asked to stop (1 s of wall time apart) before it is left alone
QUIET_ATTEMPTS = 3
#: the companion's phases, in order (``metrics.json`` ``phases``; ``bench/bridge.py``)
PHASES = ("boot", "ekf_ready", "takeoff", "settle", "mission", "handover")


@dataclass(frozen=True)
class StackProfile:
    """What differs between the stacks for a companion."""

    name: str
    autopilot: int  # MAV_AUTOPILOT of its heartbeat
    fly_mode: int  # custom_mode flown by the companion
    hold_mode: int
    land_mode: int
    params: tuple[tuple[str, float], ...]  # set by PARAM_SET before flying
    stream_before_mode_s: float  # setpoints streamed before the mode switch
    default_sysid: Callable[[int], int]  # the stack's system id for an instance
    name_mode: Callable[[int], str]  # custom_mode -> the stack's name for it
    #: ready to arm only once the stack says where its EKF origin is (GPS_GLOBAL_ORIGIN):
    #: see ``StackCompanion._prepare``
    needs_origin: bool = False


PROFILES = {
    "px4": StackProfile("px4", M.MAV_AUTOPILOT_PX4, encode_custom_mode(MainMode.OFFBOARD),
                        encode_custom_mode(MainMode.AUTO, AutoSubMode.LOITER),
                        encode_custom_mode(MainMode.AUTO, AutoSubMode.LAND), (), 1.0,
                        sysid_for_instance, px4_mode_name),
    "ardupilot": StackProfile("ardupilot", M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                              CopterMode.GUIDED_NOGPS, CopterMode.GUIDED, CopterMode.LAND,
                              (("GUID_OPTIONS", GUID_OPTIONS_THRUST_AS_THRUST),
                               ("ATC_ANGLE_BOOST", 0.0)), 0.0,
                              lambda _instance: ARDUPILOT_SYSID, copter_mode_name,
                              needs_origin=True),
}


def mode_text(profile: StackProfile, custom_mode: int | None, armed: bool) -> str:
    """The stack's mode as a person reads it: ``AUTO.LOITER (armed)``, ``LAND (disarmed)``."""
    name = "no mode heard" if custom_mode is None else profile.name_mode(custom_mode)
    return f"{name} ({'armed' if armed else 'disarmed'})"


class SystemFilter:
    """Which messages are the flown stack's: those of system ``sysid``; any other system's
    are counted per system id and dropped (frames the link could not decode are counted by
    its reader: ``undecoded_messages``)."""

    def __init__(self, sysid: int) -> None:
        self.sysid = sysid
        self.foreign: Counter[int] = Counter()  # system id -> messages ignored

    def accept(self, msg: Any) -> bool:
        """True for a message of the flown system; False (and counted) for any other."""
        src = msg.get_srcSystem()
        if src == self.sysid:
            return True
        self.foreign[src] += 1
        return False


@dataclass
class CompanionOptions:
    """Everything ``qfsitl offboard --stack`` can be told."""

    mission: Mission
    out_dir: Path
    stack: str = "px4"
    instance: int = 0
    sysid: int | None = None  # the stack's system id; None: the stack's default for instance
    check: bool = False
    rate_hz: float = STACK_RATE_HZ
    ready_timeout_s: float = 180.0  # wall time for the stack to be ready to arm
    lost_timeout_s: float = 5.0
    settle_timeout_s: float = 30.0  # stack time to settle at the start pose
    progress: bool = True
    log_format: str = "csv"  # the timeseries file, streamed: "csv" or "parquet"
    plots: bool = True  # the PNG plots beside it (``--no-plots``: none)
    attitude_steps: bool = False  # the attitude step experiment before the mission
    #: report each estimate done to the bridged vehicle's companion gate (qfsitl run --stack)
    companion_gate: bool = False


class StackCompanion:
    """Connect, prepare, arm, settle, fly, report. ``run()`` returns the exit status."""

    def __init__(self, opts: CompanionOptions, telemetry: Any,
                 plot_workers: PlotWorkers | None = None) -> None:
        self.opts = opts
        self.plot_workers = plot_workers  # forked before the flight (else plots drawn here)
        self.profile = PROFILES[opts.stack]
        self._attitude_steps: Callable[[StackCompanion], list[dict[str, Any]]] | None = None
        if opts.attitude_steps:  # imported here, while the stack boots, and only for it: the
            # fit's scipy.optimize is a third of the companion's imports (0.3-0.4 CPU s)
            from qfsitl.apps.offboard.attitude_steps import run_attitude_steps
            self._attitude_steps = run_attitude_steps
        self.telemetry = telemetry
        mission = opts.mission.model_copy(deep=True)
        mission.controller.rate_hz = opts.rate_hz
        self.mission = mission
        self.side = setup.build_control_side(mission)
        setup.warm_up(self.side)  # compiled code loaded while the stack boots: the stack
        run_log.warm_up()  # does not wait for a companion compiling in its first periods
        self.thrust_scale = 1.0 / self.side.controller.estimates.u1_max_n
        self.link = StackLink(opts.stack, opts.instance, READ_LAYOUTS)
        # take-off and settle with integral action (approach_config), as the offboard does:
        # under a PD with a mass estimate 20 % low (Fig. 5) it would hang 0.85 m below
        self.approach = FlatnessController(approach_config(self.side.config),
                                           self.side.controller.estimates)
        #: every ATTITUDE_QUATERNION polled goes here too while a list is set (the
        #: attitude step experiment fits all of them, not only the newest)
        self.attitude_sink: list[Any] | None = None
        sysid = self.profile.default_sysid(opts.instance) if opts.sysid is None else opts.sysid
        if not valid_sysid(sysid):
            raise ValueError(f"system id {sysid} is not a vehicle's (--sysid)")
        self.systems = SystemFilter(sysid)
        self.target = (sysid, 1)
        self.statustexts: list[str] = []
        self.acks: dict[int, int] = {}
        self.mode: int | None = None
        self.armed = False
        self._att: Any = None
        self.origin_heard = False  # a GPS_GLOBAL_ORIGIN of the stack came (``_prepare``)
        self._stop = False
        self._hb_next = 0.0
        self._hb_next_stack_ms = 0
        self.t_stack_ms: int | None = None  # the newest stack time heard [ms since boot]
        self.estimates_skipped = 0  # LOCAL_POSITION_NED superseded before being flown
        self.estimates_skipped_mission = 0  # of those, in the mission
        self._in_mission = False
        self.periods_flown = 0  # mission periods flown (the rest skipped: newest first)
        self._heard_autopilot: tuple[int, int] | None = None  # its HEARTBEAT's (sys, comp)
        self._quiet: Counter[int] = Counter()  # message id -> stop requests sent
        self._quiet_seen: dict[int, int] = {}  # message id -> frames skipped at the last look
        self._quiet_next = 0.0
        self.phases: list[dict[str, float | str | None]] = []
        self.log = RunLog(opts.out_dir, opts.log_format)  # streamed as the flight goes
        #: the companion gate: each estimate done is reported (from the take-off on, once
        #: the estimates come at the control rate)
        self.gate = GateReport(opts.instance if opts.companion_gate else None,
                               1e3 / opts.rate_hz)
        self._taken_ms: int | None = None  # stack time of the estimate poll returned last

    def set_stop(self, *_args: Any) -> None:
        """Ask the flight to end (signal handler)."""
        self._stop = True

    @property
    def stopping(self) -> bool:
        """True once SIGINT/SIGTERM asked the companion to stop (``set_stop``)."""
        return self._stop

    @property
    def attitude(self) -> Any:
        """The stack's newest ATTITUDE_QUATERNION (None before the first; NED/FRD)."""
        return self._att

    # --- link ----------------------------------------------------------------------------

    def _mark(self, phase: str) -> None:
        """Note that ``phase`` ended now: wall time (``time.time``), stack time, our CPU."""
        t = None if self.t_stack_ms is None else self.t_stack_ms * 1e-3
        self.phases.append({"phase": phase, "wall_s": time.time(), "stack_s": t,
                            "cpu_s": time.process_time()})

    def _heartbeat(self) -> None:
        """The GCS heartbeat, every second of wall time or of the stack's time."""
        now = time.monotonic()
        t_ms = self.t_stack_ms or 0
        if now >= self._hb_next or t_ms >= self._hb_next_stack_ms:
            self._hb_next = now + 1.0
            self._hb_next_stack_ms = t_ms + 1000
            self.link.send_message(self.link.mav.heartbeat_encode(
                M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0))

    def _quiet_streams(self) -> None:
        """Ask the stack to stop each stream we skip (once a wall second, per id at most
        ``QUIET_ATTEMPTS`` times; only ids that came again since the last look)."""
        now = time.monotonic()
        if now < self._quiet_next or self.mode is None:
            return
        self._quiet_next = now + 1.0
        for mid, n in self.link.reader.skipped_ids.items():
            if n != self._quiet_seen.get(mid) and self._quiet[mid] < QUIET_ATTEMPTS:
                self._quiet[mid] += 1
                self._command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, -1.0)
            self._quiet_seen[mid] = n

    def poll(self, timeout_s: float) -> Any:
        """Everything that arrives within ``timeout_s`` and all that is waiting (acks, texts,
        mode and the attitude noted); the newest LOCAL_POSITION_NED of it, or None. Older ones
        of the same batch are skipped and counted: the companion flies the newest sample."""
        self.gate.done(self._taken_ms)  # whatever came of it, the companion is done with it
        self._heartbeat()
        self._quiet_streams()
        newest: Any = None
        accept = self.systems.accept
        batch: list[Any] = self._receive(timeout_s)  # LeanMessage: fields by name
        for msg in batch:
            if not accept(msg):
                continue
            mid = msg.get_msgId()
            if mid == LPN.msgid:
                if newest is not None:
                    self.estimates_skipped += 1
                    self.estimates_skipped_mission += self._in_mission
                newest = msg
                self.t_stack_ms = msg.time_boot_ms
            elif mid == ATT.msgid:
                self._att = msg
                self.t_stack_ms = msg.time_boot_ms
                if self.attitude_sink is not None:
                    self.attitude_sink.append(msg)
            else:
                self._note(msg)
        if newest is not None:
            self._taken_ms = newest.time_boot_ms
        return newest

    def _receive(self, timeout_s: float) -> list[Any]:
        """The link's next batch within ``timeout_s`` [wall s]; while the gate is on, the
        wait says every ``WAITING_S`` that the companion waits (``GateReport.waiting``)."""
        gate = self.gate
        if not gate.active:
            return self.link.poll(timeout_s)
        limit = time.monotonic() + timeout_s
        while True:
            left = limit - time.monotonic()
            batch = self.link.poll(max(min(WAITING_S, left), 0.0))
            if batch or left <= WAITING_S or self._stop:
                return batch
            gate.waiting()

    def _note(self, msg: Any) -> None:
        """Bookkeeping of a HEARTBEAT, COMMAND_ACK or STATUSTEXT."""
        t = msg.get_type()
        if t == "HEARTBEAT":
            if msg.autopilot == self.profile.autopilot:
                self.mode = msg.custom_mode
                self.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
                self._heard_autopilot = (msg.get_srcSystem(), msg.get_srcComponent())
        elif t == "COMMAND_ACK":
            self.acks[msg.command] = msg.result
        elif t == "GPS_GLOBAL_ORIGIN":
            self.origin_heard = True
        elif t == "STATUSTEXT":
            text = msg.text.split(b"\0", 1)[0].decode(errors="replace")
            self.statustexts.append(text)
            print(f"{self.profile.name}: {text}", flush=True)

    def _command(self, command: int, *params: float) -> None:
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        self.acks.pop(command, None)
        self.link.send_message(self.link.mav.command_long_encode(*self.target, command, 0, *p))

    def _set_mode(self, custom_mode: int) -> None:
        if self.profile.name == "px4":
            main, sub = decode_custom_mode(custom_mode)
            self._command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)
        else:
            self._command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                          custom_mode)

    def _request_streams(self) -> None:
        interval_us = 1e6 / self.opts.rate_hz
        for mid in ESTIMATE_IDS:
            self._command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, interval_us)

    def send_target(self, q_nwu_flu: Quat, u1_n: float, t_ms: int) -> None:
        """SET_ATTITUDE_TARGET of attitude ``q_nwu_flu`` (NWU/FLU) and thrust ``u1_n`` [N]
        (normalised by the stack's hover thrust), stamped ``t_ms`` on the stack's clock."""
        thrust = min(max(u1_n * self.thrust_scale, 0.0), 1.0)
        qw, qx, qy, qz = quat_nwu_flu_to_ned_frd(q_nwu_flu)
        self.link.send(lean.pack(self.link.mav, lean.SET_ATTITUDE_TARGET, t_ms & 0xFFFFFFFF,
                                 qw, qx, qy, qz, 0.0, 0.0, 0.0, thrust, *self.target,
                                 IGNORE_RATES))
        self.gate.done(self._taken_ms)  # the answer to it is out

    def _state(self, lpn: Any) -> tuple[Any, ...] | None:
        """(t [s], pos NWU, vel NWU, euler NWU/FLU, rates FLU) from the stack's estimate."""
        a = self._att
        if a is None:
            return None
        q = quat_ned_frd_to_nwu_flu((a.q1, a.q2, a.q3, a.q4))
        return (lpn.time_boot_ms * 1e-3, pos_ned_to_nwu((lpn.x, lpn.y, lpn.z)),
                vel_ned_to_nwu((lpn.vx, lpn.vy, lpn.vz)), quat_to_euler(q),
                rates_frd_to_flu((a.rollspeed, a.pitchspeed, a.yawspeed)))

    # --- phases --------------------------------------------------------------------------

    def _connect(self) -> bool:
        limit = time.monotonic() + self.opts.ready_timeout_s
        self._heard_autopilot = None
        while not self._stop and time.monotonic() < limit:
            self.poll(0.5)
            if self._heard_autopilot is not None:  # of system ``sysid`` (_poll)
                self.target = self._heard_autopilot
                return True
        return False

    def _prepare(self) -> str | None:
        """Parameters, streams, the estimate flowing and (``needs_origin``) the EKF origin
        set; why not, or None when ready.

        ArduCopter's estimate flows before its EKF origin is set when EKF3 navigates on
        external fixes (the ``paper`` profile): the origin comes from SITL's GPS once it has
        passed EKF3's checks for 10 s, about 19.5 s after boot, and GUIDED_NOGPS arms
        without it. Set in flight, the origin is the GPS height less the height estimate
        (``NavEKF3_core::readGpsData``), and each EKF core takes its own; the estimate
        reported (``getPosD``: plus public origin − own origin) was then 5 cm off the
        vehicle for the rest of a flight whose origin came in the climb. So ArduCopter is
        armed only once it has sent GPS_GLOBAL_ORIGIN: to every link when its origin is set
        (``AP_AHRS::update``), and on MAV_CMD_REQUEST_MESSAGE only with an origin
        (``GCS_MAVLINK::send_gps_global_origin``), asked for in case it came before."""
        prof = self.profile
        for name, value in prof.params:
            self.link.send_message(self.link.mav.param_set_encode(
                *self.target, name.encode(), value, M.MAV_PARAM_TYPE_REAL32))
        limit = time.monotonic() + self.opts.ready_timeout_s
        next_request = 0.0
        estimate = False
        while not self._stop and time.monotonic() < limit:
            if time.monotonic() >= next_request:
                self._request_streams()
                if prof.needs_origin and not self.origin_heard:
                    self._command(M.MAV_CMD_REQUEST_MESSAGE, ORIGIN.msgid)
                next_request = time.monotonic() + REQUEST_S
            msg = self.poll(0.5)
            if self.t_stack_ms is not None and len(self.phases) == 1:  # after "start"
                self._mark("boot")
            estimate = estimate or (msg is not None and self._att is not None)
            if estimate and (self.origin_heard or not prof.needs_origin):
                self._mark("ekf_ready")
                return None
        return ("no EKF origin from the stack (GPS_GLOBAL_ORIGIN)" if estimate
                else "no local position estimate from the stack")

    def arm_and_settle(self) -> Any:
        """Once the estimate is at rest (``rest_rule``): mode, arm, take off to the start
        pose and settle (``start_rule``); the
        LOCAL_POSITION_NED that is the mission's t = 0, or None. That estimate is returned
        unanswered: its answer is the caller's (the mission's first period, an attitude
        step). Answered here with the approach's target, the caller's would be a second
        answer to it, which the stack, let run half a period past it by the companion gate,
        read a period later whenever it had taken the first already: the attitude step read
        3.40 instead of 3.81 Hz through ArduCopter in some flights, the same value each time."""
        side, prof = self.side, self.profile
        pos0, vel0, acc0, psi0 = side.rows[0]
        start = time.monotonic()
        limit = start + self.opts.ready_timeout_s
        stream_t0: float | None = None
        next_try = 0.0
        settle, rest = start_rule(), rest_rule()
        t_first_armed: float | None = None
        reached = False
        self.approach.reset()
        self.gate.start()  # reported once the estimates come at the control rate
        while not self._stop and time.monotonic() < limit:
            msg = self.poll(0.5)
            if msg is None:
                continue
            st = self._state(msg)
            if st is None:
                continue
            t, pos, vel, euler, _ = st
            flying = self.armed and self.mode == prof.fly_mode
            if flying and settle.update(t, pos, vel, pos0):
                if not reached:
                    self._mark("takeoff")
                self._mark("settle")
                return msg  # unanswered: the caller's to answer (see the docstring)
            tgt = self.approach.attitude_target(pos0, vel0, acc0, psi0, pos, vel, euler[2])
            u1 = tgt.position.u1_n if flying else 0.0
            if not self.armed:
                self.approach.reset()
            self.send_target(tgt.q_ref_wxyz, u1, msg.time_boot_ms)
            stream_t0 = t if stream_t0 is None else stream_t0
            now = time.monotonic()
            if flying:
                t_first_armed = t if t_first_armed is None else t_first_armed
                if not reached and settle.error_m < settle.pos_m:
                    reached = True
                    self._mark("takeoff")
                if t - t_first_armed > self.opts.settle_timeout_s:
                    off = ", ".join(f"{a - b:+.3f}" for a, b in zip(pos, pos0, strict=True))
                    print(f"error: did not settle at the start pose within "
                          f"{self.opts.settle_timeout_s:g} s (position - start: {off} m, "
                          f"speed {settle.speed_m_s:.2f} m/s)")
                    return None
            elif (rest.update(t, pos, vel, pos)  # the estimate at rest before arming
                  and now >= next_try and t - stream_t0 >= prof.stream_before_mode_s):
                # a wall second between the switch and the arming: armed at the switch's ack
                # instead, PX4 was armed 2.7 s after EKF2 started and its first attitude
                # step identified 0.55 Hz (docs/flight-stacks.md)
                next_try = now + 1.0
                if self.mode != prof.fly_mode:
                    self._set_mode(prof.fly_mode)
                else:
                    self._command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        if stream_t0 is not None and not self.armed and not rest.settled and not self._stop:
            print(f"error: {prof.name}'s estimate never came to rest on the ground, so it "
                  f"was not armed (below {rest.vel_m_s:g} m/s for {rest.hold_s:g} s; last "
                  f"speed {rest.speed_m_s:.3f} m/s)")
        return None

    def _fly(self, first: Any) -> int:
        side, prof = self.side, self.profile
        n, dt = side.n_steps, side.dt_s
        bar = Progress(self.mission.duration_s, f"offboard {self.mission.name} on "
                       f"{prof.name}", enabled=self.opts.progress)
        publish = self.telemetry.publish
        t0_ms = first.time_boot_ms
        self.telemetry.event(t0_ms * 1e-3, "mission_start", self.mission.name)
        side.controller.reset()
        k_done = -1
        flown = 0
        last_rx = time.monotonic()
        status = EXIT_OK
        msg: Any = first
        nan4 = setup.NAN4
        self._in_mission = True
        while not self._stop:
            if msg is None:
                msg = self.poll(0.25)
                if msg is None:
                    if time.monotonic() - last_rx > self.opts.lost_timeout_s:
                        status = EXIT_VEHICLE_LOST
                        break
                    continue
            last_rx = time.monotonic()
            if self.mode != prof.fly_mode or not self.armed:
                status = EXIT_MODE_LOST  # not one more target: the stack is someone else's
                break
            st = self._state(msg)
            k = round((msg.time_boot_ms - t0_ms) * 1e-3 / dt)
            msg = None
            if st is None or k <= k_done:
                continue
            if k >= n:
                break
            _, pos, vel, euler, rates = st
            out, ref, ideal = setup.attitude_step(side, k, pos, vel, euler[2])
            tgt = out.target
            self.send_target(tgt.q_ref_wxyz, tgt.position.u1_n, t0_ms + round(k * dt * 1e3))
            k_done = k
            flown += 1
            y = (*pos, *vel, 1.0, 0.0, 0.0, 0.0, *rates, *nan4)
            self.log.append_row(setup.log_row(k * dt, y, euler, ref, ideal, out))
            side.publish(publish, t0_ms * 1e-3 + k * dt, k, ideal, out)
            if k % side.periods_per_s == 0:  # once a simulated second
                bar.update(k * dt)
        bar.close()
        self.gate.release()  # no more answers: the clock runs free again
        self._in_mission = False
        self.periods_flown = flown
        self._mark("mission")
        t_end = t0_ms * 1e-3 + max(k_done, 0) * dt
        if status == EXIT_MODE_LOST:
            text = (f"offboard control lost at t = {max(k_done, 0) * dt:.2f} s: {prof.name} "
                    f"is in {mode_text(prof, self.mode, self.armed)}, not armed in "
                    f"{prof.name_mode(prof.fly_mode)}; not commanding it any more")
            print(f"warning: {text}", flush=True)
            self.telemetry.event(t_end, "warning", text)
        done = "complete" if status == EXIT_OK and not self._stop else "aborted"
        self.telemetry.event(t_end, "mission_end", done)
        return EXIT_INTERRUPTED if self._stop else status

    def _leave(self, land: bool) -> None:
        mode = self.profile.land_mode if land else self.profile.hold_mode
        for _ in range(3):
            self._set_mode(mode)
            limit = time.monotonic() + 0.5
            while time.monotonic() < limit:
                self.poll(0.1)
                if M.MAV_CMD_DO_SET_MODE in self.acks:
                    self._mark("handover")
                    return

    # --- main ----------------------------------------------------------------------------

    def run(self) -> int:
        """Connect, fly, write results; the exit status."""
        prof = self.profile
        url = self.link.url
        self.phases.append({"phase": "start", "wall_s": time.time(), "stack_s": 0.0,
                            "cpu_s": time.process_time()})
        self.link.open()
        if not self._connect():
            heard = sorted(self.systems.foreign)
            print(f"error: no {prof.name} heartbeat of system {self.systems.sysid} on {url} "
                  f"within {self.opts.ready_timeout_s:g} s"
                  + (f" (heard systems {heard}: --sysid)" if heard else ""))
            return EXIT_INTERRUPTED if self._stop else EXIT_VEHICLE_LOST
        why = self._prepare()
        hold_collector()  # before the steps and the flight, whose periods it must not stall
        steps = self._attitude_steps(self) if self._attitude_steps and not why else None
        first = None if why else self.arm_and_settle()
        if first is None:
            last = f" (last status: {self.statustexts[-1]})" if self.statustexts else ""
            print(f"error: {prof.name} never got ready to fly the mission: "
                  f"{why or 'not armed and settled in time'}{last}")
            self._leave(land=True)
            return EXIT_INTERRUPTED if self._stop else EXIT_VEHICLE_LOST
        hold_collector()  # what the settle made, too
        status = self._fly(first)
        phases.mark("offboard", "flight")
        if status != EXIT_MODE_LOST:  # else whoever took the vehicle over keeps it
            self._leave(land=status != EXIT_OK)
        phases.mark("offboard", "handover")
        failures = report_log(self.mission, self.log, self.opts.out_dir, extra={
            "mission": self.mission.name, "seed": self.mission.seed,
            "mode": f"companion-{prof.name}", "complete": status == EXIT_OK,
            "rate_hz": self.opts.rate_hz, "sysid": self.systems.sysid,
            "foreign_messages": {str(k): v for k, v in sorted(self.systems.foreign.items())},
            "undecoded_messages": self.link.reader.counters["bad_crc"]
            + self.link.reader.counters["mavlink1"],
            "estimates_skipped": self.estimates_skipped,
            "estimates_skipped_mission": self.estimates_skipped_mission,
            "periods_flown": self.periods_flown,
            "streams_stopped": sorted(self._quiet),
            "link": dict(self.link.reader.counters, socket_errors=self.link.errors),
            "gate": self.gate.counters(),
            "phases": self.phases,
            "stack_mode_at_end": mode_text(prof, self.mode, self.armed),
            **({"attitude_steps": steps} if steps is not None else {})},
            workers=self.plot_workers, plots=self.opts.plots)
        phases.mark("offboard", "files")
        if failures is None:
            print("error: no state received in flight")
            return status if status != EXIT_OK else EXIT_VEHICLE_LOST
        if status == EXIT_OK and self.opts.check and failures:
            return EXIT_CHECK_FAILED
        return status

    def close(self) -> None:
        """Release the connection (and plot workers never handed the plots: they exit)."""
        if self.plot_workers is not None:
            self.plot_workers.close()
        self.gate.close()
        self.link.close()
