"""The vehicle process: the vehicle block + its partner + its links, and the clock.

``qfsitl vehicle`` builds one (``qfsitl.compose``) and runs it. One loop, whoever the partner
(``sim_vehicle.links.contract.Partner``) is: the onboard flight stack with its links
(``OnboardPartner``), or with ``--bridge`` a real flight stack through its bridge
(``sim_vehicle.bridge``: PX4's simulator_mavlink, ArduPilot's JSON backend), which then has
no MAVLink link of the process's own (the stack speaks to the ground stations, on the ports
ours would take). Either way the process waits by the one lockstep rule
(``sim_vehicle.lockstep``), advances the physics, counts, publishes the status and ends on
a signal or ``duration_s``, printing its counters and the partner's.

Links of the onboard partner (one module each in
``sim_vehicle.links``): the offboard link (listens on ``vehicle_offboard_port(N)``, sends to
``offboard_port(N)``) and the ground-station link (listens on ``vehicle_gcs_port(N)``, sends
to ``GCS_PORT`` whatever the instance, as PX4 SITL does:
one ground station hears every vehicle, told apart by their system ids).

A reboot command (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, disarmed) reboots the flight stack after
its ack has gone out; a new MAV_SYS_ID then takes effect on every link.

Clocks: ``lockstep`` (the default of ``qfsitl run``): while an offboard answers, simulated
time advances one control period per answer; when answers stop for ``lockstep_timeout_s``
of wall time the vehicle runs on in real time (and fails safe), until answers resume. An
answer that has not come within ``lockstep_resend_s`` (wall time) is asked for again: one
datagram holding the previous period's truth, the estimate and the truth, each frame packed
anew (a new sequence number: with signing a byte-identical copy would be a replay), every
``lockstep_resend_s`` until answered, so a lost period's datagram or answer costs a resend,
not the lockstep (``lockstep_resends``). ``lockstep_speed`` F holds the lockstep to at most
F × real time (``sim_vehicle.pace``: each period's state waits until its time; a person
watching in a ground station, a test that must act mid-flight); None: as fast as the
offboard answers. The lockstep's answer is flown by one compiled call
from its datagram to the next estimate's (``sim_vehicle.lockstep_period``: the same flight,
the rest done after the period's datagram is out, the truth's frames packed behind the
estimate's in the same call; whatever is not plainly the answer to fly goes the Python
way).
Real time (no lockstep): wall-clock paced at ``speed`` × real time, the last command held.

Before the first arming an airborne start pose is held (the vehicle waits "on the rail" at
its start state, rotors at hover speed), so the offboard's first armed period is the
mission's t = 0, as in ``qfsitl simulate``.

Bad input never stops it: undecodable datagrams are counted by the links' codecs; NaN,
infinite or out-of-range commands are refused (the last good command holds), counted, and
reported by STATUSTEXT (at most once a second) and in SYS_STATUS (errors_comm = undecodable,
errors_count1 = refused commands). If the physics ever produces a non-finite state the
flight stack disarms, puts the vehicle back at its start pose and reports EMERGENCY (system
status) until a forced arm clears it. On exit it prints every counter as one JSON line:
``qfsitl vehicle N counters: {...}``.

Impaired links (``link_impairment``, ``qfsitl.mavlink.impairment``): what every link sends
is dropped, delayed, duplicated or reordered as configured; the waits wake when a delayed
datagram is due and send it; what was done is counted (``impairment`` in the counters).
"""

from __future__ import annotations

import gc
import json
import math
import select
import signal
import sys
import time
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.math.rotations import euler_to_quat, quat_to_euler, specific_force_body
from qfsitl.mavlink import signing
from qfsitl.mavlink.frames import DEFAULT_HOME, Home
from qfsitl.mavlink.gcs_messages import GcsMessageBuilder, VehicleSnapshot, statustext
from qfsitl.mavlink.impairment import ImpairmentConfig
from qfsitl.mavlink.ports import (
    GCS_PORT,
    LOOPBACK,
    OFFBOARD_PORT_BASE,
    VEHICLE_GCS_PORT_BASE,
    VEHICLE_OFFBOARD_PORT_BASE,
    with_instance,
)
from qfsitl.mavlink.state_link import StateSample
from sim_vehicle.flightstack.commander import FlightEvent
from sim_vehicle.flightstack.stack import OnboardFlightStack
from sim_vehicle.intake import Verdict, take_answer, take_setpoint
from sim_vehicle.links import offboard
from sim_vehicle.links.contract import (
    Command,
    Link,
    MAVLinkMessage,
    Partner,
    Reply,
    SigningCommand,
    wants_of,
)
from sim_vehicle.links.gcs import GcsLink
from sim_vehicle.links.offboard import OffboardLink
from sim_vehicle.lockstep import SPIN_S, VEHICLE_RESEND_S, VEHICLE_TIMEOUT_S, Lockstep
from sim_vehicle.lockstep_period import Ahead, CompiledAnswer
from sim_vehicle.pace import Pace
from sim_vehicle.period_trace import tracer
from sim_vehicle.vehicle import Vehicle

_stamp = tracer("vehicle")  # the lockstep's period, for bench/sitl_lockstep.py (opt-in)

#: flight-stack event kinds -> telemetry event kinds (qfsitl.telemetry.topics.EVENT_KINDS)
EVENT_KIND = {"armed": "arm", "disarmed": "disarm", "mode": "mode", "rejected": "warning",
              "failsafe": "failsafe", "failsafe_phase": "failsafe",
              "failsafe_cleared": "info", "emergency": "error"}
_SYS_STATUS = mavlink.MAVLINK_MSG_ID_SYS_STATUS
_FENCE = mavlink.MAV_SYS_STATUS_GEOFENCE


@dataclass
class VehicleOptions:
    """How the process runs (listen and offboard ports before adding the instance; the
    ground station's peer port as it is, the same for every instance)."""

    instance: int = 0
    offboard_listen_port: int = VEHICLE_OFFBOARD_PORT_BASE
    offboard_peer_port: int = OFFBOARD_PORT_BASE
    gcs_listen_port: int = VEHICLE_GCS_PORT_BASE
    gcs_peer_port: int = GCS_PORT
    home: Home = DEFAULT_HOME
    lockstep: bool = False
    lockstep_timeout_s: float = VEHICLE_TIMEOUT_S  # wall s without an answer: run on
    lockstep_resend_s: float = VEHICLE_RESEND_S  # wall s without an answer: ask again (0: never)
    speed: float = 1.0  # real-time factor when not in lockstep
    #: lockstep: at most this × real time (None: as fast as the offboard answers)
    lockstep_speed: float | None = None
    duration_s: float | None = None  # stop after this much simulated time (None: run on)
    hil_sensor: bool = False  # also send HIL_SENSOR every period on the offboard link
    gcs_addrs: tuple[tuple[str, int], ...] = ()  # ground stations (none: 127.0.0.1:peer+N)
    signing_key: bytes | None = None  # MAVLink 2 signing on every link (None: off)
    link_impairment: ImpairmentConfig = field(default_factory=ImpairmentConfig)  # egress
    #: the lockstep's answer -> next estimate in one compiled call
    #: (``sim_vehicle.lockstep_period``; False: the Python path, the same flight)
    compiled_period: bool = True

    def port(self, base: int) -> int:
        """A port with the instance offset."""
        return with_instance(base, self.instance)

    def ground_stations(self) -> list[tuple[str, int]]:
        """The configured ground stations: ``gcs_addrs``, or 127.0.0.1:``gcs_peer_port``
        (``GCS_PORT`` for every instance, as in PX4 SITL: one GCS sees every vehicle)."""
        return list(self.gcs_addrs) or [(LOOPBACK, self.gcs_peer_port)]


class VehicleProcess:
    """The vehicle process. ``run()`` loops; it is the links' ``VehiclePort``
    (``sim_vehicle.links.contract``): they hand it checked commands, and only it touches the
    pilot, the commander and the counters."""

    #: the onboard flight stack (a bridged process has none: the real stack is its partner)
    flight: OnboardFlightStack

    def __init__(self, opts: VehicleOptions, vehicle: Vehicle, flight: OnboardFlightStack | None,
                 control_rate_hz: float, telemetry: Any, bridge: Partner | None = None) -> None:
        """The onboard flight stack ``flight`` with its offboard and ground-station links as
        the partner; or, with ``flight`` None, the ``bridge`` (a real flight stack's link,
        ``sim_vehicle.bridge``) as the partner, and no MAVLink link of its own (the stack
        has its own, on the ports ours would take)."""
        self.opts = opts
        self.vehicle = vehicle
        self.telemetry = telemetry
        self.home = opts.home
        self.dt_s = 1.0 / control_rate_hz
        self.n_sub = round(1.0 / (control_rate_hz * vehicle.dt_s))
        self._start = (vehicle.state().pos_m, vehicle.state().euler_rad[2])
        self.counters = {"periods": 0, "refused_commands": 0, "lockstep_timeouts": 0,
                         "emergencies": 0, "lockstep_resends": 0, "stale_commands": 0}
        self.links: list[Link] = []
        self._egress: list[Any] = []
        self._stop = False
        self.t_s = 0.0
        self._k = 0
        self.partner: Partner
        if flight is None:
            if bridge is None:
                raise ValueError("a vehicle process needs a flight stack or a bridge")
            self.partner = bridge
            self.sysid = 0  # no MAVLink of its own
            return
        self.flight = flight
        self.sysid = flight.sysid
        self.builder = GcsMessageBuilder(opts.home, self.sysid)
        self.offboard = OffboardLink(self, opts.port(opts.offboard_listen_port),
                                     opts.port(opts.offboard_peer_port), opts.home,
                                     opts.link_impairment)
        self.gcs = GcsLink(self, opts.port(opts.gcs_listen_port), opts.ground_stations(),
                           opts.link_impairment)
        self.links = [self.offboard, self.gcs]
        self.signing_streams = signing.SigningStreams()  # shared by the links (replays)
        if opts.signing_key is not None:
            self.set_signing(opts.signing_key)
        # built once: the lockstep's busy-poll selects on them thousands of times a second
        self._socks = [link.sock for link in self.links]
        self._offboard_one = self.offboard.receive_one
        self.compiled: CompiledAnswer | None = None
        #: the lockstep held to ``opts.lockstep_speed``: each period's state waits until it
        #: is due, on either path (``_send_state``, ``CompiledAnswer.poll_one``)
        self._pace = (None if opts.lockstep_speed is None
                      else Pace(opts.lockstep_speed, stopped=self._stopped))
        if opts.lockstep and opts.compiled_period and self.offboard.egress is None:
            self.compiled = CompiledAnswer(self, self.offboard, vehicle)
            self._offboard_one = self.compiled.poll_one
        #: what a wait that blocks calls for each socket with input: every waiting datagram
        self._receive_of = {link.sock: link.receive for link in self.links}
        self._egress = [link.egress for link in self.links if link.egress is not None]
        if self._egress:  # impaired: every wait also sends what is due (else as always)
            self._poll = self._poll_impaired  # type: ignore[method-assign]  # chosen once per run
        self._peer_alive = False
        self._held = self._start[0][2] > 0.0  # waiting "on the rail" until first armed
        self._last_refusal_note = -math.inf
        self.sent_us = -1  # time stamp of the last state sent: what an answer must echo
        #: the previous period's and this period's state, for a resend
        self._periods: tuple[offboard.PeriodState | None, offboard.PeriodState | None] = (
            None, None)
        self._meas: Any = None  # what the controller saw this period
        #: the compiled period (``CompiledAnswer``) flew this period's answer already
        self._advanced = False
        #: ... and sent the next period's datagram: (its measurement, estimate, force)
        self._ahead: Ahead | None = None
        if self.compiled is not None:  # the answer read in a wait that blocks, compiled too
            self._receive_of[self.offboard.sock] = self.compiled.drain
        self._hb_next = 0.0
        self._gcs_next = 0.0
        self.partner = OnboardPartner(self)

    # --- the links' port (sim_vehicle.links.contract.VehiclePort) ---------------------------

    def accept(self, command: Command) -> bool:
        """A link's checked command: a signing change, or a setpoint under the lockstep's
        stamp rules (``sim_vehicle.intake``); True if it is in force now."""
        if isinstance(command, SigningCommand):
            self.set_signing(command.key, command.timestamp)
            self.notify("MAVLink signing off" if command.key is None else "MAVLink signing on")
            return True
        verdict = take_setpoint(self.flight.pilot.external, command, self.sent_us,
                                self.vehicle.params)
        if verdict is Verdict.TAKEN:
            self.flight.commander.note_setpoint(self.t_s)
            return True
        if verdict is Verdict.FUTURE:
            self.refuse("future time stamp")
        else:
            self.counters["stale_commands"] += 1
        return False

    def accept_answer(self, omega_rad_s: tuple[float, float, float, float]) -> None:
        """``accept`` of the lockstep's answer to the state sent last, checked by the
        compiled period (``sim_vehicle.lockstep_period``), its rotor speeds ``omega_rad_s``
        [rad/s] (``intake.take_answer``)."""
        take_answer(self.flight.pilot.external, omega_rad_s, self.sent_us)
        self.flight.commander.note_setpoint(self.t_s)

    def service(self, msg: MAVLinkMessage, reply: Reply, origin: Link) -> bool:
        """A service message for the flight stack: its replies (and the messages it asks
        for, built now) to ``reply``, then its events to every link but ``origin``."""
        answer = self.flight.handle(msg, self.t_s)
        if answer is None:
            return False
        msgs = answer.messages
        if answer.send_now:
            msgs += self.build(answer.send_now)
        reply(msgs)
        if answer.events:
            self.announce(answer.events, skip=origin)
        return True

    # --- services for the links -----------------------------------------------------------

    def snapshot(self) -> VehicleSnapshot:
        """The true state for the ground-station messages."""
        s = self.vehicle.state()
        c = self.flight.commander
        return VehicleSnapshot(
            self.t_s, s.pos_m, s.vel_m_s, s.quat_wxyz, s.omega_body_rad_s, s.accel_m_s2,
            s.on_ground, gravity_m_s2=self.vehicle.params.gravity_m_s2,
            prearm_ok=c.arm_denial(self.t_s) is None, estimate_ok=not c.in_emergency,
        )

    def build(self, msg_ids: list[int]) -> list[Any]:
        """Build these messages for the vehicle as it is now."""
        c = self.flight.commander
        return self.builder.build_many(msg_ids, self.snapshot(), c.heartbeat_fields(),
                                       self.flight.landed_state(), self.vehicle.imu())

    def announce(self, events: list[FlightEvent], skip: Link | None = None) -> None:
        """Flight events: telemetry, a STATUSTEXT on every link (but ``skip``, which sent
        them already with its reply), then a HEARTBEAT with the new state on every link."""
        for ev in events:
            self.telemetry.event(self.t_s, EVENT_KIND.get(ev.kind, "info"), ev.text)
        msgs = [ev.statustext() for ev in events]
        for link in self.links:
            if link is not skip:
                link.send(msgs)
        if events:  # the new state at once: an offboard notices a mode change within a period
            hb = self.build([mavlink.MAVLINK_MSG_ID_HEARTBEAT])
            for link in self.links:
                link.send(hb)

    def refuse(self, why: str) -> None:
        """Count a refused command; report it (``why`` <= 26 characters: the STATUSTEXT
        field holds 50, and the count must fit up to 999999)."""
        self.counters["refused_commands"] += 1
        now = time.monotonic()
        if now - self._last_refusal_note >= 1.0:
            self._last_refusal_note = now
            n = self.counters["refused_commands"]
            self.notify(f"Refused {why} ({n} so far)", mavlink.MAV_SEVERITY_WARNING,
                        "refused_input")

    def set_signing(self, key: bytes | None, timestamp: int | None = None) -> None:
        """MAVLink 2 signing with ``key`` on every link (link ids 0, 1, … in ``links``'
        order), or off (None); ``timestamp``: the signing time stamp to start from."""
        for link_id, link in enumerate(self.links):
            if key is None:
                link.codec.disable_signing()
            else:
                link.codec.enable_signing(key, link_id, self.signing_streams, timestamp)

    def notify(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO,
               kind: str = "info") -> None:
        """A STATUSTEXT on every link and an event of ``kind`` in telemetry."""
        self.telemetry.event(self.t_s, kind, text)
        msg = [statustext(text, severity)]
        for link in self.links:
            link.send(msg)

    def undecodable(self) -> int:
        """Datagrams no link could decode, all links together."""
        return sum(link.codec.error_count() for link in self.links)

    def gcs_streams(self, wall_s: float) -> None:
        """The ground-station streams due at wall time ``wall_s`` (s since start) and the
        mission protocol's messages, to the ground-station link. SYS_STATUS carries the
        error counters (errors_comm: undecodable, errors_count1: refused commands) and the
        geofence bit (present and enabled with a fence set, unhealthy while breached)."""
        flight = self.flight
        plan = flight.plan_messages()
        due = flight.streams.due(wall_s)
        if not due:
            self.gcs.send(plan)
            return
        msgs = self.build(due) + plan
        for m in msgs:
            if m.get_msgId() == _SYS_STATUS:
                m.errors_comm = min(self.undecodable(), 65535)
                m.errors_count1 = min(self.counters["refused_commands"], 65535)
                fence_set, inside = flight.fence_status()
                if fence_set:
                    m.onboard_control_sensors_present |= _FENCE
                    m.onboard_control_sensors_enabled |= _FENCE
                if not inside:
                    m.onboard_control_sensors_health &= ~_FENCE
        self.gcs.send_streams(msgs)

    def set_stop(self, *_args: Any) -> None:
        """Ask the loop to end (signal handler)."""
        self._stop = True

    # --- waiting -------------------------------------------------------------------------

    def _poll(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for input on any link and handle all of it; with no
        time to wait (the lockstep's busy-poll), read the next datagram of the offboard
        link, if one is waiting: one system call a try, where a ``select`` and the reads
        after it are three (the ground-station link is read by every wait that blocks and
        by the wall-clock duties, 100 times a second)."""
        if timeout_s <= 0.0:
            self._offboard_one()
            return
        try:
            ready, _, _ = select.select(self._socks, [], [], timeout_s)
        except (InterruptedError, ValueError, OSError):
            return
        for sock in ready:
            self._receive_of[sock]()

    def _poll_impaired(self, timeout_s: float) -> None:
        """``_poll``, waking when a delayed datagram is due; sends what is due."""
        next_due = min(sender.flush() for sender in self._egress)
        VehicleProcess._poll(self, max(min(timeout_s, next_due - time.monotonic()), 0.0))
        for sender in self._egress:
            sender.flush()

    def _answered(self, t_us: int) -> bool:
        return self.flight.pilot.external.answered_us >= t_us

    def _answered_last(self) -> bool:
        """The answer to the state sent last has come."""
        return self.flight.pilot.external.answered_us >= self.sent_us

    def _stopped(self) -> bool:
        return self._stop

    def _resend(self) -> None:
        """Estimate, truth or answer lost: ask again (``offboard.OffboardLink.resend``)."""
        previous, current = self._periods
        if current is not None:
            self.offboard.resend(previous, current)
            self.counters["lockstep_resends"] += 1

    def _reboot(self) -> None:
        """The flight stack reboots (its ack is out): every link speaks as the system id in
        force after it."""
        event = self.flight.reboot(self.t_s)
        self.sysid = self.flight.sysid
        self.builder.sysid = self.sysid
        for link in self.links:
            link.codec.set_sysid(self.sysid)
        self.announce([event])

    def _emergency(self) -> None:
        """The physics diverged: disarm, back to the start pose, EMERGENCY until a forced
        arm (PX4's 21196) clears it."""
        self.counters["emergencies"] += 1
        c = self.flight.commander
        events = c.disarm(self.t_s, force=True, reason="Disarmed: emergency")[1]
        events += c.trigger_emergency(self.t_s, "physics diverged, vehicle reset")
        pos, psi = self._start
        self.vehicle.reset(pos, psi)
        self.announce(events)

    @property
    def telemetry(self) -> Any:
        """publish(topic, t_s, **fields), event(), publish_status(); optionally wants(topic):
        False when a sample of topic would not go out (then its fields are not built).
        Settable (an app opens its session while the process is built): the per-period
        path keeps ``publish`` and ``wants`` bound, looked up once here."""
        return self._telemetry

    @telemetry.setter
    def telemetry(self, tm: Any) -> None:
        self._telemetry = tm
        self._publish = tm.publish
        self._wants = wants_of(tm)

    # --- the onboard partner (the flight stack and its offboard link) ------------------

    def _send_state(self) -> None:
        """(1) The period's datagram out, the estimate first (the offboard's critical path),
        then the truth, (2) everything that can wait (flight-stack update, telemetry) while
        the offboard computes."""
        veh, flight, link, t = self.vehicle, self.flight, self.offboard, self.t_s
        ahead = self._ahead
        if ahead is None:
            _stamp("A")
            if self._held and flight.commander.armed:
                self._held = False  # first armed period: the mission's t = 0
            y = veh.y
            if not math.isfinite(sum(y[0:13])):  # every value the period's frames carry
                self._emergency()
                y = veh.y
            meas = self._meas = veh.measure_truth(y) if self._held else veh.measure(y)
            est = StateSample(meas.pos_m, meas.vel_m_s, euler_to_quat(*meas.euler_rad),
                              meas.omega_body_rad_s)
            force = specific_force_body((y[6], y[7], y[8], y[9]), veh.accel_m_s2,
                                        veh.params.gravity_m_s2)
            pace = self._pace
            if pace is not None:  # held to lockstep_speed; after a timeout, anew on resuming
                if self.partner.lockstep:
                    pace.hold(t)
                else:
                    pace.restart()
            link.send_period(t, est, offboard.truth_sample(y), force)
            _stamp("S")
        else:  # the compiled period measured and sent it (``CompiledAnswer``)
            self._ahead = None
            meas, est, force = ahead
            self._meas = meas
            y = veh.y
        self.sent_us = round(t * 1e6)  # what the answer must echo
        self._periods = (self._periods[1], (t, est, y, force))  # for a resend
        if self.opts.hil_sensor:
            link.send(self.build([mavlink.MAVLINK_MSG_ID_HIL_SENSOR]))
        events = flight.update(t, veh.on_ground)
        if events:
            self.announce(events)
        if flight.reboot_requested:
            self._reboot()
        publish, wants = self._publish, self._wants
        if wants("state"):  # built only for a subscriber (telemetry off: never)
            q = (y[6], y[7], y[8], y[9])
            publish("state", t, pos_m=(y[0], y[1], y[2]), vel_m_s=(y[3], y[4], y[5]),
                    quat_wxyz=q, euler_rad=quat_to_euler(q),
                    omega_body_rad_s=(y[10], y[11], y[12]),
                    rotor_rad_s=(y[13], y[14], y[15], y[16]), on_ground=veh.on_ground)
        if wants("sensors"):
            publish("sensors", t, pos_m=meas.pos_m, vel_m_s=meas.vel_m_s,
                    euler_rad=meas.euler_rad, omega_body_rad_s=meas.omega_body_rad_s)

    def _wall_duties(self, now: float, wall_s: float) -> float:
        """The offboard's 1 Hz heartbeat, the ground-station link's input and streams
        (100 Hz), on the wall clock; returns when the next is due."""
        if now >= self._hb_next:
            self._hb_next = now + 1.0
            self.offboard.send(self.build([mavlink.MAVLINK_MSG_ID_HEARTBEAT]))
        if now >= self._gcs_next:
            self._gcs_next = now + 0.01
            self.gcs.receive()  # what came meanwhile (the busy-poll reads the offboard only)
            self.gcs_streams(wall_s)
        return min(self._hb_next, self._gcs_next)

    def _paced(self) -> None:
        """After a wall-clock period: an offboard answers again: back to lockstep."""
        if self.opts.lockstep and self._answered_last():
            self._peer_alive = True

    def _command(self) -> tuple[tuple[float, float, float, float], int] | None:
        """(4) The command in force drives the physics to t_{k+1} (none on the rail, nor
        when the compiled period flew it already)."""
        if self._held or self._advanced:
            self._advanced = False
            return None
        return self.flight.command(self._meas, self.t_s), self.n_sub

    def _answer_flown(self, ahead: Ahead | None) -> None:
        """The compiled period (``CompiledAnswer``) flew the answer to t_{k+1}; ``ahead``:
        the next period's measurement, estimate and specific force, sent already with its
        truth (None: not built)."""
        self._advanced = True
        self._ahead = ahead

    # --- the loop ------------------------------------------------------------------------

    def run(self) -> int:
        """Loop until stopped (signal, ``duration_s``); returns the exit status.

        One iteration is one control period k, whoever the partner is
        (``sim_vehicle.links.contract.Partner``: the onboard flight stack and its offboard,
        or a flight-stack bridge): (1) the state goes out (the partner's critical path) and
        what can wait is done while the other side computes, (2) the status and the
        partner's wall-clock duties, (3) the answer is awaited by the one lockstep rule
        (its timeout counted here, ``lockstep_timeouts``, and answered by the partner's
        fallback) or the wall clock is (one ``wall_period_s``), (4) the command in force
        drives the physics to t_{k+1}.
        """
        veh = self.vehicle
        partner = self.partner
        counters = self.counters
        duration_s = self.opts.duration_s
        # bound once: a bridge's loop turns SIM_RATE_HZ × speed-up times a second
        wait = partner.rule.wait
        time_s, send_state, wall_duties = partner.time_s, partner.send_state, partner.wall_duties
        answered, poll, resend, command = (partner.answered, partner.poll, partner.resend,
                                           partner.command)
        stopped = self._stopped
        advance = veh.advance
        stamp = _stamp
        monotonic = time.monotonic
        status_next = duties_next = 0.0
        wall0 = time.monotonic()
        deadline = wall0
        gc.freeze()  # what exists now (numba, scipy, zenoh…) leaves the collector's scans
        k = self._k
        while not self._stop:
            t = self.t_s = time_s(k)
            if duration_s is not None and t >= duration_s:
                break
            self._k = k
            send_state()  # (1)
            now = monotonic()  # (2)
            if now >= status_next:  # the status on the wall clock
                status_next = now + 1.0
                self.telemetry.publish_status(t, counters=dict(counters),
                                              link=partner.status())
            if now >= duties_next:
                duties_next = wall_duties(now, now - wall0)
            if partner.lockstep:  # (3) the answer, by the one lockstep rule
                answered_in_time = wait(answered, poll, stopped, resend)
                stamp("B")
                if not answered_in_time:
                    counters["lockstep_timeouts"] += 1
                    partner.timed_out()
                elif self._stop:
                    break  # stopped while it waited: no step after the stop (without an
                    # answer PX4's bridge counted it a timeout step: ci72)
                deadline = now  # a wall-clock period from now on counts from here
            else:  # or the next wall-clock period
                deadline += partner.wall_period_s
                now = monotonic()
                if deadline < now - 0.1:  # far behind: do not try to catch up
                    deadline = now
                poll(max(deadline - now, 0.0))
                while not self._stop and not partner.lockstep:  # input came early: keep
                    left = deadline - monotonic()  # handling it until the deadline
                    if left <= 0.0:
                        break
                    poll(left)
                partner.paced()
            step = command()  # (4)
            if step is not None:
                advance(*step)
            k += 1
            counters["periods"] += 1
        self._k = k
        self.close()
        return 0

    def counters_report(self) -> dict[str, Any]:
        """The process's counters and its partner's (``close`` prints them)."""
        report: dict[str, Any] = dict(self.counters)
        report.update(self.partner.counters())
        return report

    def close(self) -> None:
        """Print the counters as one JSON line, release the partner and the telemetry."""
        print(f"qfsitl vehicle {self.opts.instance} counters: "
              f"{json.dumps(self.counters_report())}", file=sys.stderr, flush=True)
        self.partner.close()
        self.telemetry.close()


class OnboardPartner:
    """The onboard flight stack and its links as the process's partner
    (``sim_vehicle.links.contract.Partner``): the offboard answers each state (lockstep)
    or the wall clock paces the periods; a lockstep timeout runs on in real time (and fails
    safe) until answers resume."""

    def __init__(self, proc: VehicleProcess) -> None:
        opts = proc.opts
        self.proc = proc
        resend_s = opts.lockstep_resend_s if opts.lockstep_resend_s > 0.0 else math.inf
        self.rule = Lockstep(opts.lockstep_timeout_s, resend_s, SPIN_S)
        self.wall_period_s = proc.dt_s / max(opts.speed, 1e-6)
        self.time_s = proc.dt_s.__mul__  # period k starts at k·dt
        self.send_state = proc._send_state
        self.wall_duties = proc._wall_duties
        self.answered = proc._answered_last
        self.poll = proc._poll
        self.resend = proc._resend
        self.paced = proc._paced
        self.command = proc._command

    @property
    def lockstep(self) -> bool:
        """In lockstep while the offboard answers (``--lockstep``)."""
        return self.proc.opts.lockstep and self.proc._peer_alive

    def timed_out(self) -> None:
        """The offboard stopped answering: run on in real time until answers resume."""
        self.proc._peer_alive = False

    def status(self) -> dict[str, object]:
        """Each link's codec counters and whether the lockstep holds."""
        proc = self.proc
        return {"offboard": dict(proc.offboard.codec.counters),
                "gcs": dict(proc.gcs.codec.counters), "lockstep": proc._peer_alive}

    def counters(self) -> dict[str, object]:
        """The links' counters (and the impairment's, when impaired)."""
        proc = self.proc
        off, gcs = proc.offboard, proc.gcs
        report: dict[str, object] = {
            "commands": off.commands + gcs.commands,
            "ignored_messages": off.ignored + gcs.ignored,
            "handler_errors": off.handler_errors + gcs.handler_errors,
            "offboard_link": off.counters(),
            "compiled_answers": 0 if proc.compiled is None else proc.compiled.taken,
            "lockstep_paced_ms": 0 if proc._pace is None else round(proc._pace.slept_s * 1e3),
            "gcs_link": {**gcs.counters(), **proc.flight.missions.counters}}
        if proc._egress:
            report["impairment"] = {link.name: link.egress.counters()
                                    for link in proc.links if link.egress is not None}
        return report

    def close(self) -> None:
        """Release the links."""
        for link in self.proc.links:
            link.close()


def install_signal_handlers(proc: VehicleProcess) -> None:
    """SIGINT and SIGTERM end the loop cleanly."""
    signal.signal(signal.SIGINT, proc.set_stop)
    signal.signal(signal.SIGTERM, proc.set_stop)
