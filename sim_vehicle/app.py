"""``qfsitl vehicle``: the simulated quadrotor as a MAVLink 2 vehicle on UDP (loopback).

Links, like PX4 SITL (instance N adds N to every port):

- offboard link: listens on 127.0.0.1:14580, sends to 127.0.0.1:14540. Out: HEARTBEAT
  (1 Hz), the state datagram every control period (``qfsitl.mavlink.state_link``), acks
  and STATUSTEXT. In: HIL_ACTUATOR_CONTROLS or SET_ATTITUDE_TARGET, commands.
- ground-station link: listens on 127.0.0.1:18570, sends to 127.0.0.1:14550 (or to the
  address a ground station last sent a valid frame from). Out: the telemetry streams of
  ``qfsitl.mavlink.streams`` at their rates (wall clock), parameters, missions, acks.

Clocks: ``lockstep`` (the default of ``qfsitl run``): while an offboard answers, simulated
time advances one control period per answer; when answers stop for ``lockstep_timeout_s``
of wall time the vehicle runs on in real time (and fails safe), until answers resume.
Real time (no lockstep): wall-clock paced at ``speed`` × real time, the last command held.

Before the first arming an airborne start pose is held (the vehicle waits "on the rail" at
its start state, rotors at hover speed), so the offboard's first armed period is the
mission's t = 0, as in ``qfsitl simulate``.

Bad input never stops it: undecodable datagrams are counted by the codec; NaN, infinite or
out-of-range commands are refused (the last good command holds), counted, and reported by
STATUSTEXT (at most once a second) and in SYS_STATUS (errors_comm = undecodable,
errors_count1 = refused commands). On exit it prints every counter, the vehicle's and both
links' codec counters, as one JSON line: ``qfsitl vehicle N counters: {...}``.
"""

from __future__ import annotations

import dataclasses
import gc
import json
import math
import select
import signal
import socket
import sys
import time
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.math.rotations import euler_to_quat, quat_conj, quat_rotate, quat_to_euler
from qfsitl.mavlink.codec import MavCodec
from qfsitl.mavlink.flightstack import FlightStack, FlightStackConfig, Motion
from qfsitl.mavlink.frames import DEFAULT_HOME, Home
from qfsitl.mavlink.gcs_messages import GcsMessageBuilder, VehicleSnapshot, statustext
from qfsitl.mavlink.missions import EmptyMissionServer
from qfsitl.mavlink.params import SIM_PARAM_FIELDS, ParameterServer, default_param_specs
from qfsitl.mavlink.state_link import (
    ARMED_FLAG,
    IGNORE_ATTITUDE,
    IGNORE_PITCH_RATE,
    IGNORE_ROLL_RATE,
    IGNORE_THRUST,
    IGNORE_YAW_RATE,
    StateEncoder,
    StateSample,
)
from qfsitl.mavlink.streams import StreamScheduler
from qfsitl.sim import telemetry as app_telemetry
from qfsitl.sim.setup import nominal_estimates
from sim_vehicle.autopilot import OnboardAutopilot
from sim_vehicle.params import VehicleParams
from sim_vehicle.sensors import SensorConfig
from sim_vehicle.vehicle import Vehicle
from sim_vehicle.wind import WindConfig

LOOPBACK = "127.0.0.1"
SPIN_S = 300e-6  # busy-poll this long for the lockstep answer before sleeping
OFFBOARD_LISTEN_PORT = 14580
OFFBOARD_PEER_PORT = 14540
GCS_LISTEN_PORT = 18570
GCS_PEER_PORT = 14550
#: flight-stack event kinds -> telemetry event kinds (qfsitl.telemetry.topics.EVENT_KINDS)
EVENT_KIND = {"armed": "arm", "disarmed": "disarm", "mode": "mode", "rejected": "warning",
              "failsafe": "failsafe", "failsafe_phase": "failsafe",
              "failsafe_cleared": "info", "emergency": "error"}
STALE_ACTUATORS_S = 0.05  # rotor commands older than this are not flown (simulated s)
ACTUATOR_RANGE = (-1e-3, 1.0 + 1e-3)  # accepted normalized command range


@dataclass
class VehicleOptions:
    """Everything ``qfsitl vehicle`` can be told. Ports before adding the instance."""

    instance: int = 0
    offboard_listen_port: int = OFFBOARD_LISTEN_PORT
    offboard_peer_port: int = OFFBOARD_PEER_PORT
    gcs_listen_port: int = GCS_LISTEN_PORT
    gcs_peer_port: int = GCS_PEER_PORT
    home: Home = DEFAULT_HOME
    lockstep: bool = False
    lockstep_timeout_s: float = 0.5  # wall time without an answer before running on
    speed: float = 1.0  # real-time factor when not in lockstep
    control_rate_hz: float = 250.0
    physics_rate_hz: float = 1000.0
    params: VehicleParams = field(default_factory=VehicleParams)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    wind: WindConfig | None = None
    seed: int = 0
    start_pos_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_psi_rad: float = 0.0
    failsafe_timeout_s: float = 0.5
    sysid: int = 1
    duration_s: float | None = None  # stop after this much simulated time (None: run on)
    hil_sensor: bool = False  # also send HIL_SENSOR every period on the offboard link

    def port(self, base: int) -> int:
        """A port with the instance offset."""
        return base + self.instance


def _udp(port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    s.bind((LOOPBACK, port))
    return s


class VehicleApp:
    """The vehicle process: physics + flight stack + MAVLink links. ``run()`` loops."""

    def __init__(self, opts: VehicleOptions, telemetry: Any = None) -> None:
        self.opts = opts
        self.telemetry = telemetry if telemetry is not None else app_telemetry.disabled("vehicle")
        p = opts.params
        self.vehicle = Vehicle(p, physics_rate_hz=opts.physics_rate_hz, sensors=opts.sensors,
                               wind=opts.wind, seed=opts.seed)
        self.vehicle.reset(opts.start_pos_m, opts.start_psi_rad)
        self.dt_s = 1.0 / opts.control_rate_hz
        self.n_sub = round(opts.physics_rate_hz / opts.control_rate_hz)
        self.autopilot = OnboardAutopilot(nominal_estimates(p), opts.control_rate_hz)
        self.omega_max = p.omega_max_rad_s
        self.u1_max_n = 4.0 * p.thrust_factor_n_s2 * p.omega_max_rad_s**2
        self.streams = StreamScheduler()
        self.flight = FlightStack(FlightStackConfig(sysid=opts.sysid,
                                                    setpoint_timeout_s=opts.failsafe_timeout_s),
                                  streams=self.streams)
        self.params = ParameterServer(self._param_specs(), on_change=self._param_changed,
                                      sysid=opts.sysid)
        self.missions = EmptyMissionServer(sysid=opts.sysid)
        self.builder = GcsMessageBuilder(opts.home, opts.sysid)
        self.offb_codec = MavCodec(opts.sysid)
        self.gcs_codec = MavCodec(opts.sysid)
        self.state_encoder = StateEncoder(self.offb_codec.mav, opts.home)
        self.offb_sock = _udp(opts.port(opts.offboard_listen_port))
        self.gcs_sock = _udp(opts.port(opts.gcs_listen_port))
        self.offb_peer = (LOOPBACK, opts.port(opts.offboard_peer_port))
        self.gcs_peer = (LOOPBACK, opts.port(opts.gcs_peer_port))
        self.counters = {"periods": 0, "refused_commands": 0, "commands": 0,
                         "lockstep_timeouts": 0, "ignored_messages": 0}
        # command state: the last good command and the time it answers
        self._cmd_omega: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self._cmd_armed = False
        self._att_q: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
        self._att_rates = (0.0, 0.0, 0.0)
        self._att_u1 = p.mass_kg * p.gravity_m_s2
        self._ext_kind = ""  # "actuators" or "attitude": what the offboard last sent
        self._answered_us = -1  # time stamp of the last command received
        self._peer_alive = False
        self._held = opts.start_pos_m[2] > 0.0  # waiting "on the rail" until first armed
        self._last_refusal_note = -math.inf
        self._stop = False
        self.t_s = 0.0
        self._k = 0

    # --- parameters ----------------------------------------------------------------------

    def _param_specs(self) -> list:
        p = self.opts.params
        out = []
        for spec in default_param_specs():
            fld = SIM_PARAM_FIELDS.get(spec.name)
            if fld is not None:
                spec = dataclasses.replace(spec, default=float(getattr(p, fld)))
            elif spec.name == "COM_OF_LOSS_T":
                spec = dataclasses.replace(spec, default=self.opts.failsafe_timeout_s)
            elif spec.name == "MAV_SYS_ID":
                spec = dataclasses.replace(spec, default=self.opts.sysid)
            out.append(spec)
        return out

    def _param_changed(self, name: str, value: float) -> None:
        if self.flight.apply_param(name, value):
            return
        fld = SIM_PARAM_FIELDS.get(name)
        if fld is not None:  # a physical parameter: the simulated vehicle changes
            params = self.vehicle.params.replace(**{fld: float(value)})
            self.vehicle.set_params(params)
            self.omega_max = params.omega_max_rad_s

    # --- sending -------------------------------------------------------------------------

    def _send_offb(self, msgs: list) -> None:
        if msgs:
            self.offb_sock.sendto(self.offb_codec.pack_many(msgs), self.offb_peer)

    def _send_gcs(self, msgs: list) -> None:
        if msgs:
            self.gcs_sock.sendto(self.gcs_codec.pack_many(msgs), self.gcs_peer)

    def _announce(self, events: list) -> None:
        for ev in events:
            self.telemetry.event(self.t_s, EVENT_KIND.get(ev.kind, "info"), ev.text)
        msgs = [ev.statustext() for ev in events]
        self._send_offb(msgs)
        self._send_gcs(msgs)

    def _refuse(self, why: str) -> None:
        """Count a refused command; report it (``why`` <= 26 characters: the STATUSTEXT
        field holds 50, and the count must fit up to 999999)."""
        self.counters["refused_commands"] += 1
        now = time.monotonic()
        if now - self._last_refusal_note >= 1.0:
            self._last_refusal_note = now
            n = self.counters["refused_commands"]
            text = f"Refused {why} ({n} so far)"
            self.telemetry.event(self.t_s, "refused_input", text)
            msg = [statustext(text, mavlink.MAV_SEVERITY_WARNING)]
            self._send_offb(msg)
            self._send_gcs(msg)

    # --- receiving -----------------------------------------------------------------------

    def _take_actuators(self, m: Any) -> None:
        c = m.controls
        lo, hi = ACTUATOR_RANGE
        for i in range(4):
            v = c[i]
            if not (lo <= v <= hi):  # NaN fails both comparisons
                self._refuse("actuators NaN/out of range")
                return
        k = self.omega_max
        self._cmd_omega = (max(c[0], 0.0) * k, max(c[1], 0.0) * k, max(c[2], 0.0) * k,
                           max(c[3], 0.0) * k)
        self._cmd_armed = bool(m.mode & ARMED_FLAG)
        self._ext_kind = "actuators"
        self._answered_us = m.time_usec
        self.counters["commands"] += 1
        self.flight.note_setpoint(self.t_s)

    def _take_attitude(self, m: Any) -> None:
        mask = m.type_mask
        if not mask & IGNORE_ATTITUDE:
            q = m.q
            n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
            if not (0.9 <= n <= 1.1):  # NaN fails too
                self._refuse("attitude: bad quaternion")
                return
            q_nwu = (q[0] / n, q[1] / n, -q[2] / n, -q[3] / n)  # NED/FRD -> NWU/FLU
        else:
            q_nwu = self._att_q
        rates = (m.body_roll_rate, -m.body_pitch_rate, -m.body_yaw_rate)
        if not all(math.isfinite(r) and abs(r) < 50.0 for r in rates):
            self._refuse("attitude: bad body rates")
            return
        if not mask & IGNORE_THRUST:
            if not (0.0 <= m.thrust <= 1.0):
                self._refuse("attitude: bad thrust")
                return
            self._att_u1 = m.thrust * self.u1_max_n
        self._att_q = q_nwu
        self._att_rates = (0.0 if mask & IGNORE_ROLL_RATE else rates[0],
                           0.0 if mask & IGNORE_PITCH_RATE else rates[1],
                           0.0 if mask & IGNORE_YAW_RATE else rates[2])
        self._ext_kind = "attitude"
        self._answered_us = m.time_boot_ms * 1000
        self.counters["commands"] += 1
        self.flight.note_setpoint(self.t_s)

    def _dispatch(self, msgs: list, from_gcs: bool) -> None:
        for m in msgs:
            mid = m.get_msgId()
            if mid == mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
                self._take_actuators(m)
            elif mid == mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET:
                if m.target_system in (0, self.opts.sysid):
                    self._take_attitude(m)
            elif mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
                pass
            else:
                self._handle_service(m, from_gcs)

    def _handle_service(self, m: Any, from_gcs: bool) -> None:
        send = self._send_gcs if from_gcs else self._send_offb
        outcome = self.flight.handle(m, self.t_s)
        if outcome is not None:
            replies = outcome.replies()
            snap = self.snapshot()
            hb = self.flight.heartbeat_fields()
            replies += self.builder.build_many(outcome.send_now, snap, hb,
                                               self.flight.landed_state(), self.vehicle.imu())
            send(replies)
            for ev in outcome.events:
                self.telemetry.event(self.t_s, EVENT_KIND.get(ev.kind, "info"), ev.text)
            if outcome.events:  # the other link hears of arming and mode changes too
                (self._send_offb if from_gcs else self._send_gcs)(
                    [ev.statustext() for ev in outcome.events])
            return
        replies = self.params.handle(m)
        if replies is None:
            replies = self.missions.handle(m)
        if replies is None:
            self.counters["ignored_messages"] += 1
            return
        send(replies)

    def _drain(self, sock: socket.socket, codec: MavCodec, from_gcs: bool) -> None:
        """Read every datagram waiting on ``sock``."""
        while True:
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            msgs = codec.decode(data)
            if from_gcs and msgs:  # a ground station wrote (junk does not redirect the link)
                self.gcs_peer = addr
            self._dispatch(msgs, from_gcs)

    def _poll(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for input on either link and handle all of it."""
        try:
            ready, _, _ = select.select([self.offb_sock, self.gcs_sock], [], [], timeout_s)
        except InterruptedError:
            return
        for s in ready:
            if s is self.offb_sock:
                self._drain(s, self.offb_codec, False)
            else:
                self._drain(s, self.gcs_codec, True)

    def _spin(self, t_us: int) -> None:
        """Poll without sleeping for a moment: the answer usually comes within it, and a
        sleeping (halted) CPU of a virtual machine wakes up slowly."""
        socks = [self.offb_sock, self.gcs_sock]
        end = time.perf_counter() + SPIN_S
        while self._answered_us < t_us and time.perf_counter() < end:
            ready, _, _ = select.select(socks, [], [], 0.0)
            for s in ready:
                if s is self.offb_sock:
                    self._drain(s, self.offb_codec, False)
                else:
                    self._drain(s, self.gcs_codec, True)

    # --- state ---------------------------------------------------------------------------

    def snapshot(self) -> VehicleSnapshot:
        """The true state for the ground-station messages."""
        s = self.vehicle.state()
        return VehicleSnapshot(
            self.t_s, s.pos_m, s.vel_m_s, s.quat_wxyz, s.omega_body_rad_s, s.accel_m_s2,
            s.on_ground, gravity_m_s2=self.vehicle.params.gravity_m_s2,
        )

    def set_stop(self, *_args: Any) -> None:
        """Ask the loop to end (signal handler)."""
        self._stop = True

    # --- the loop ------------------------------------------------------------------------

    def _command(self, motion: Motion, meas: Any) -> tuple[float, float, float, float]:
        ap = self.autopilot
        if motion is Motion.EXTERNAL:
            if self._ext_kind == "attitude":
                return ap.attitude(self._att_q, self._att_rates, self._att_u1,
                                   meas.euler_rad, meas.omega_body_rad_s)
            if self._ext_kind == "actuators" and self._cmd_armed:
                if self.flight.setpoint_age_s(self.t_s) <= STALE_ACTUATORS_S:
                    return self._cmd_omega
                # rotor speeds are open loop: held any longer they would tip the vehicle
                # over before the failsafe acts, so the flight stack levels it meanwhile
                return ap.level(meas.euler_rad, meas.vel_m_s, meas.omega_body_rad_s)
            return ap.hold(meas.pos_m, meas.vel_m_s, meas.euler_rad, meas.omega_body_rad_s)
        if motion is Motion.LEVEL:
            return ap.level(meas.euler_rad, meas.vel_m_s, meas.omega_body_rad_s)
        if motion is Motion.DESCEND:
            return ap.descend(meas.pos_m, meas.euler_rad, meas.vel_m_s, meas.omega_body_rad_s)
        if motion is Motion.HOLD:
            return ap.hold(meas.pos_m, meas.vel_m_s, meas.euler_rad, meas.omega_body_rad_s)
        ap.release_hold()
        return (0.0, 0.0, 0.0, 0.0)  # IDLE (disarmed) and LANDED

    def run(self) -> int:
        """Loop until stopped (signal, ``duration_s``); returns the exit status.

        One iteration is one control period k: (1) the estimate goes out (the offboard's
        critical path), (2) the truth and everything that can wait (flight-stack update,
        telemetry, ground-station streams) is done while the offboard computes, (3) the
        answer is awaited (lockstep) or the wall clock (real time), (4) the command in force
        drives the physics to t_{k+1}.
        """
        opts = self.opts
        veh = self.vehicle
        dt = self.dt_s
        period_wall = dt / max(opts.speed, 1e-6)
        hb_next = 0.0
        gcs_next = 0.0
        wall0 = time.monotonic()
        deadline = wall0
        enc = self.state_encoder
        send = self.offb_sock.sendto
        peer = self.offb_peer
        publish = self.telemetry.publish
        g = veh.params.gravity_m_s2
        gc.freeze()  # what exists now (numba, scipy, zenoh…) leaves the collector's scans
        for s in (self.offb_sock, self.gcs_sock):
            s.setblocking(False)
        while not self._stop:
            t = self.t_s = self._k * dt
            if opts.duration_s is not None and t >= opts.duration_s:
                break
            if self._held and self.flight.armed:
                self._held = False  # first armed period: the mission's t = 0
            # (1) what the controller sees, on the critical path
            y = veh.y
            meas = veh.measure_truth(y) if self._held else veh.measure(y)
            send(enc.encode_estimate(t, StateSample(meas.pos_m, meas.vel_m_s,
                                                    euler_to_quat(*meas.euler_rad),
                                                    meas.omega_body_rad_s)), peer)
            # (2) the truth and the bookkeeping, while the offboard computes
            q = (y[6], y[7], y[8], y[9])
            truth = StateSample((y[0], y[1], y[2]), (y[3], y[4], y[5]), q, (y[10], y[11], y[12]))
            a = veh.accel_m_s2
            send(enc.encode_truth(t, truth, quat_rotate(quat_conj(q), (a[0], a[1], a[2] + g))),
                 peer)
            t_us = round(t * 1e6)
            if opts.hil_sensor:
                self._send_offb([self.builder.build(mavlink.MAVLINK_MSG_ID_HIL_SENSOR,
                                                    self.snapshot(), self.flight.heartbeat_fields(),
                                                    0, veh.imu())])
            events = self.flight.update(t, veh.on_ground)
            if events:
                self._announce(events)
            publish("state", t, pos_m=truth.pos_m, vel_m_s=truth.vel_m_s, quat_wxyz=q,
                    euler_rad=quat_to_euler(q), omega_body_rad_s=truth.omega_body_rad_s,
                    rotor_rad_s=(y[13], y[14], y[15], y[16]), on_ground=veh.on_ground)
            publish("sensors", t, pos_m=meas.pos_m, vel_m_s=meas.vel_m_s,
                    euler_rad=meas.euler_rad, omega_body_rad_s=meas.omega_body_rad_s)
            now = time.monotonic()
            if now >= hb_next:  # heartbeat and status on the wall clock
                hb_next = now + 1.0
                self._send_offb([self.builder.build(mavlink.MAVLINK_MSG_ID_HEARTBEAT,
                                                    self.snapshot(),
                                                    self.flight.heartbeat_fields(), 0)])
                self.telemetry.publish_status(
                    t, counters=dict(self.counters),
                    link={"offboard": dict(self.offb_codec.counters),
                          "gcs": dict(self.gcs_codec.counters), "lockstep": self._peer_alive})
            if now >= gcs_next:  # ground-station streams on the wall clock
                gcs_next = now + 0.01
                due = self.streams.due(now - wall0)
                if due:
                    self._send_gcs_streams(due)
            # (3) the answer (lockstep) or the next wall-clock period
            if opts.lockstep and self._peer_alive:
                limit = time.monotonic() + opts.lockstep_timeout_s
                self._spin(t_us)
                while self._answered_us < t_us and not self._stop:
                    left = limit - time.monotonic()
                    if left <= 0.0:
                        self._peer_alive = False
                        self.counters["lockstep_timeouts"] += 1
                        break
                    self._poll(left)
                deadline = time.monotonic()
            else:
                deadline += period_wall
                now = time.monotonic()
                if deadline < now - 0.1:  # far behind: do not try to catch up
                    deadline = now
                self._poll(max(deadline - now, 0.0))
                while not self._stop:  # input came early: keep handling it until the deadline
                    left = deadline - time.monotonic()
                    if left <= 0.0:
                        break
                    self._poll(left)
                if self._answered_us >= t_us and opts.lockstep:
                    self._peer_alive = True  # an offboard answers again: back to lockstep
            # (4) the command in force drives the physics to t_{k+1}
            if not self._held:
                veh.advance(self._command(self.flight.motion, meas), self.n_sub)
            self._k += 1
            self.counters["periods"] += 1
        self.close()
        return 0

    def _send_gcs_streams(self, due: list[int]) -> None:
        msgs = self.builder.build_many(due, self.snapshot(), self.flight.heartbeat_fields(),
                                       self.flight.landed_state(), self.vehicle.imu())
        for m in msgs:
            if m.get_msgId() == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
                m.errors_comm = min(self.offb_codec.error_count() + self.gcs_codec.error_count(),
                                    65535)
                m.errors_count1 = min(self.counters["refused_commands"], 65535)
        self._send_gcs(msgs)

    def counters_report(self) -> dict[str, Any]:
        """The vehicle's counters and both links' codec counters (``close`` prints them)."""
        return {**self.counters, "offboard_link": dict(self.offb_codec.counters),
                "gcs_link": dict(self.gcs_codec.counters)}

    def close(self) -> None:
        """Print the counters as one JSON line, release the sockets and the telemetry."""
        print(f"qfsitl vehicle {self.opts.instance} counters: "
              f"{json.dumps(self.counters_report())}", file=sys.stderr, flush=True)
        for s in (self.offb_sock, self.gcs_sock):
            try:
                s.close()
            except OSError:
                pass
        self.telemetry.close()


def install_signal_handlers(app: VehicleApp) -> None:
    """SIGINT and SIGTERM end the loop cleanly."""
    signal.signal(signal.SIGINT, app.set_stop)
    signal.signal(signal.SIGTERM, app.set_stop)
