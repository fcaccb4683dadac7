"""PX4's external simulator (``simulator_mavlink``): the paper's quadrotor as PX4's physics.

PX4 connects as a TCP client to 127.0.0.1:4560+N (we listen); MAVLink 2 both ways.
Checked against PX4 main ``0d4ae424`` ``src/modules/simulation/simulator_mavlink/
SimulatorMavlink.cpp``:

- **out** (per IMU period of simulated time, 250 Hz: ``time_usec`` += 4000):
  ``HIL_SENSOR`` id 0 (drives PX4's lockstep clock: ``px4_clock_settime(time_usec)``),
  ``fields_updated`` 7167 = ACCEL 0b111 | GYRO 0b111000 | MAG 0b111000000 | BARO
  0b1101000000000 (``SensorSource`` in SimulatorMavlink.hpp; no diff-pressure bit: no
  airspeed sensor); accel = specific force m/s² FRD, gyro rad/s FRD, mag gauss FRD,
  ``abs_pressure`` hPa, ``pressure_alt`` m, ``temperature`` °C. ``HIL_GPS`` at 10 Hz (fix 3,
  eph/epv cm, vn/ve/vd cm/s, cog cdeg, alt mm MSL). ``HIL_STATE_QUATERNION`` (ground truth)
  only at the interval PX4 asks for with ``MAV_CMD_SET_MESSAGE_INTERVAL`` (it asks 5000 µs on
  connect). ``ODOMETRY`` (the paper's position sensor, for EKF2's external vision) at
  ``Px4HilConfig.position_rate_hz`` if given (``odometry_ned``). ``HEARTBEAT`` at 1 Hz.
- **in**: ``HIL_ACTUATOR_CONTROLS``: ``controls[i]`` = ``actuator_outputs_sim.output[i]``
  (motors 0..1, PWMSim.cpp), all zero and no ``mode`` bit 128 while disarmed;
  ``time_usec`` = PX4's clock = the newest HIL_SENSOR time it has processed.

Clock: **freewheel** until the first HIL_ACTUATOR_CONTROLS (one step per wall-clock period
of the vehicle process's loop, never faster than real time: PX4 boots meanwhile and a flood
of sensor data spoils its estimator; rotors stopped), then **lockstep**: exactly one physics
advance of one IMU period per HIL_ACTUATOR_CONTROLS that answers the newest HIL_SENSOR, so
no sensor message is ever sent ahead of its answer. Answers to older sensor messages (the
freewheel backlog at the hand-over) update the command without stepping (counted
``stale_answers``). If PX4 does not answer within ``lockstep_timeout_s`` of wall time the
process steps once anyway (its ``lockstep_timeouts``, the step counted ``timeout_steps``),
so a lost answer never deadlocks both sides: the vehicle process's lockstep rule
(``sim_vehicle.lockstep.Lockstep``), with stepping as its fallback.

Commands: ``controls[i]`` of stack output i drives the vehicle rotor ``rotor_map(geometry)[i]``
at Ω = c Ω_max; not armed ⇒ all rotors commanded 0. Non-finite or out-of-range ([-1, 1])
controls are refused (the last command holds) and counted; nothing raises on bad input.

Three parts, calls one way: ``Px4HilBridge`` (the TCP transport and the vehicle process's
``Partner``: ``VehicleProcess.run`` is the loop) calls ``Px4HilClock`` (the process's side,
no sockets: the step to take, the sensor synthesis, the lockstep and freewheel), which calls
``Px4HilLink`` (the wire only: it decodes PX4's answers into typed ``RotorCommand``s and
encodes the sensor data).
"""

from __future__ import annotations

import math
import select
import socket
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.codec import MavCodec
from qfsitl.mavlink.frames import DEFAULT_HOME, Home
from qfsitl.mavlink.gcs_messages import (
    VehicleSnapshot,
    command_ack,
    heartbeat,
    hil_sensor_frd,
    hil_state_quaternion,
)
from qfsitl.mavlink.ports import LOOPBACK, px4_sim_port
from qfsitl.mavlink.routing import sender_of
from sim_vehicle.bridge._common import (
    NullTelemetry,
    TelemetryLike,
    state_fields,
)
from sim_vehicle.bridge.environment import Environment, GpsFix, ImuFrd, PositionFix
from sim_vehicle.bridge.geometry import (
    PAPER_PLUS,
    PX4_PLUS_QFSITL,
    RotorGeometry,
    outputs_to_rotor_commands,
    rotor_map,
)
from sim_vehicle.bridge.rates import PX4_IMU_RATE_HZ as PX4_IMU_RATE_HZ  # re-exported
from sim_vehicle.flightstack.commander import HeartbeatFields
from sim_vehicle.links.contract import RotorCommand, Step, wants_of
from sim_vehicle.lockstep import PX4_TIMEOUT_S, Lockstep
from sim_vehicle.pace import Pace
from sim_vehicle.vehicle import Vehicle

#: The simulator's 1 Hz HEARTBEAT (PX4's simulator_mavlink does not need one; sent for tools).
_SIMULATOR_HEARTBEAT = HeartbeatFields(mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID,
                                       0, 0, mavlink.MAV_STATE_ACTIVE)

#: The freewheel (before PX4's first answer) never runs faster than real time (see
#: ``Px4HilBridge.freewheel_speed``); lockstep then runs as fast as PX4 answers.
MAX_FREEWHEEL_SPEED = 1.0
_MAX_POLL_S = 0.1  # the longest wait for PX4's bytes: ``stop`` is seen within it
#: HIL_SENSOR.fields_updated: accel | gyro | mag | baro (SensorSource of SimulatorMavlink.hpp).
HIL_SENSOR_FIELDS = 0b111 | 0b111000 | 0b111000000 | 0b1101000000000  # = 7167
#: HIL_ACTUATOR_CONTROLS.mode bit: armed (MAV_MODE_FLAG_SAFETY_ARMED; PX4's mode_flag_armed).
ARMED_FLAG = mavlink.MAV_MODE_FLAG_SAFETY_ARMED

#: the clock's counters (``Px4HilClock``): steps and how each came about (a timeout step is
#: also the process's ``lockstep_timeouts``), answers, connections
CLOCK_COUNTER_NAMES: tuple[str, ...] = (
    "steps", "freewheel_steps", "lockstep_steps", "timeout_steps", "stale_answers",
    "connections",
)
#: the link's counters (``Px4HilLink``): what was decoded, refused and sent
LINK_COUNTER_NAMES: tuple[str, ...] = (
    "actuator_msgs", "refused_controls", "disarmed_msgs", "hil_sensor_sent", "hil_gps_sent",
    "hil_state_quaternion_sent", "odometry_sent", "heartbeat_sent", "commands", "messages_in",
    "bad_frames",
)
COUNTER_NAMES: tuple[str, ...] = CLOCK_COUNTER_NAMES + LINK_COUNTER_NAMES



@dataclass(frozen=True)
class Px4HilConfig:
    """Rates, timeouts and geometry of the PX4 link (rates in simulated time)."""

    instance: int = 0
    imu_rate_hz: float = PX4_IMU_RATE_HZ
    gps_rate_hz: float = 10.0
    #: ODOMETRY (the paper's position sensor as an external-vision source of EKF2,
    #: ``odometry_ned``) at this rate [Hz of simulated time]; None: not sent (GPS only)
    position_rate_hz: float | None = None
    heartbeat_rate_hz: float = 1.0
    lockstep_timeout_s: float = PX4_TIMEOUT_S  # wall s without an answer: step anyway
    geometry: RotorGeometry = PX4_PLUS_QFSITL
    home: Home = DEFAULT_HOME
    start_time_usec: int = 0  # first HIL_SENSOR carries start + one period
    sysid: int = 1  # sender ids of our frames (PX4's simulator_mavlink does not check them)
    compid: int = 1
    telemetry_every: int = 1  # publish the state topic every N steps
    physics_steps_per_period: int | None = None  # None: round(period / vehicle.dt_s)

    @property
    def port(self) -> int:
        """TCP port we listen on (4560 + instance)."""
        return px4_sim_port(self.instance)


@dataclass
class _Schedule:
    next_gps_usec: int = 0
    next_hb_usec: int = 0
    next_hsq_usec: int = 0
    hsq_interval_usec: int | None = None  # None: not requested (not sent)
    gps_interval_usec: int = 100_000
    next_pos_usec: int = 0
    pos_interval_usec: int | None = None  # None: no ODOMETRY


@dataclass(frozen=True, slots=True)
class RefusedControls:
    """A HIL_ACTUATOR_CONTROLS whose controls are non-finite or outside [-1, 1]: refused
    (the command in force holds), but still PX4's answer to the sensor data ``stamp`` [µs]."""

    stamp: int
    armed: bool
    why: str


Answer = RotorCommand | RefusedControls


class Px4HilLink:
    """PX4's ``simulator_mavlink`` wire, both ways: no physics, no sockets.

    ``decode(data)`` takes whatever the TCP stream delivered (frames may be split anywhere)
    and returns PX4's answers as typed commands — ``RotorCommand`` (stamp = PX4's
    ``time_usec``, unit 1 µs; controls mapped to the paper's rotors, Ω_i/Ω_max; the armed
    bit) or ``RefusedControls`` — and the bytes to send back (COMMAND_ACKs; it keeps
    the stream schedule SET_MESSAGE_INTERVAL asks for). ``encode_state`` packs HIL_SENSOR
    and whatever else is due at a time stamp from the samples the clock synthesized.
    """

    def __init__(self, config: Px4HilConfig) -> None:
        self.config = config
        self.mapping = rotor_map(config.geometry, PAPER_PLUS)
        self.period_usec = round(1e6 / config.imu_rate_hz)
        self.codec = MavCodec(config.sysid, config.compid)
        self._rx = self._parser()
        self.counters: dict[str, int] = dict.fromkeys(LINK_COUNTER_NAMES, 0)
        self._sched = _Schedule(gps_interval_usec=round(1e6 / config.gps_rate_hz),
                                pos_interval_usec=None if config.position_rate_hz is None
                                else round(1e6 / config.position_rate_hz))
        self._hb_interval_usec = round(1e6 / config.heartbeat_rate_hz)

    @staticmethod
    def _parser() -> mavlink.MAVLink:
        rx = mavlink.MAVLink(None)
        rx.robust_parsing = True
        return rx

    def restart(self) -> None:
        """A new connection: the stream's parser starts afresh."""
        self._rx = self._parser()

    def decode(self, data: bytes) -> tuple[list[Answer], bytes]:
        """PX4's answers in a chunk of the stream, and what to send back (maybe b"")."""
        try:
            msgs = self._rx.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some garbage even in robust mode
            self.counters["bad_frames"] += 1
            self._rx = self._parser()
            return [], b""
        answers: list[Answer] = []
        out: list[bytes] = []
        for m in msgs:
            if isinstance(m, (mavlink.MAVLink_bad_data, mavlink.MAVLink_unknown)):
                self.counters["bad_frames"] += 1
                continue
            self.counters["messages_in"] += 1
            mid = m.get_msgId()
            if mid == mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
                answers.append(self._actuators(m))
            elif mid == mavlink.MAVLINK_MSG_ID_COMMAND_LONG:
                out.append(self._on_command(m))
        return answers, b"".join(out)

    def _actuators(self, m: Any) -> Answer:
        c = self.counters
        c["actuator_msgs"] += 1
        armed = bool(m.mode & ARMED_FLAG)
        stamp = int(m.time_usec)
        if not armed:
            c["disarmed_msgs"] += 1
            return RotorCommand(stamp, 1, (0.0, 0.0, 0.0, 0.0), False)
        controls = list(m.controls[:len(self.mapping)])
        if all(math.isfinite(x) and -1.0 <= x <= 1.0 for x in controls):
            return RotorCommand(stamp, 1, outputs_to_rotor_commands(controls, self.mapping, 1.0),
                                True)
        c["refused_controls"] += 1
        return RefusedControls(
            stamp, True, f"PX4 controls refused (non-finite or outside [-1, 1]): {controls}")

    def _on_command(self, m: Any) -> bytes:
        self.counters["commands"] += 1
        result = mavlink.MAV_RESULT_UNSUPPORTED
        if m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval = m.param1, m.param2
            if not (math.isfinite(msg_id) and math.isfinite(interval)):  # NaN/inf: refused
                msg_id = -1.0
            s = self._sched
            if msg_id == mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
                if interval < 0:
                    s.hsq_interval_usec = None
                else:
                    s.hsq_interval_usec = max(self.period_usec, round(interval)) if interval > 0 \
                        else self.period_usec
                    s.next_hsq_usec = -1  # from the next sensor sample on
                result = mavlink.MAV_RESULT_ACCEPTED
            elif msg_id == mavlink.MAVLINK_MSG_ID_HIL_GPS and interval > 0:
                s.gps_interval_usec = max(self.period_usec, round(interval))
                result = mavlink.MAV_RESULT_ACCEPTED
        return self.codec.pack(command_ack(m.command, result, *sender_of(m)))

    def gps_due(self, t_usec: int) -> bool:
        """HIL_GPS goes out with the sensor data at ``t_usec``."""
        return t_usec >= self._sched.next_gps_usec

    def position_due(self, t_usec: int) -> bool:
        """ODOMETRY (``Px4HilConfig.position_rate_hz``) goes out with the sensor data at
        ``t_usec``."""
        s = self._sched
        return s.pos_interval_usec is not None and t_usec >= s.next_pos_usec

    def truth_due(self, t_usec: int) -> bool:
        """HIL_STATE_QUATERNION (asked for by PX4) goes out with the sensor data at ``t_usec``."""
        s = self._sched
        return s.hsq_interval_usec is not None and t_usec >= s.next_hsq_usec

    def encode_state(self, t_usec: int, imu: ImuFrd, gps: GpsFix | None,
                     truth: VehicleSnapshot | None, position: PositionFix | None = None) -> bytes:
        """HIL_SENSOR at ``t_usec`` [µs], with HIL_GPS, HIL_STATE_QUATERNION and ODOMETRY
        when given (``gps_due``, ``truth_due``, ``position_due``) and the HEARTBEAT when due.
        ODOMETRY goes after HIL_SENSOR: simulator_mavlink stamps it with the clock that
        HIL_SENSOR has just set (``handle_message_odometry``: ``hrt_absolute_time()``)."""
        c, s = self.counters, self._sched
        pack = self.codec.pack
        frames = [pack(hil_sensor_frd(t_usec, imu.accel_frd_m_s2, imu.gyro_frd_rad_s,
                                      imu.mag_frd_gauss, imu.pressure_hpa, imu.pressure_alt_m,
                                      imu.temperature_c, HIL_SENSOR_FIELDS))]
        c["hil_sensor_sent"] += 1
        if gps is not None:
            s.next_gps_usec = t_usec + s.gps_interval_usec
            frames.append(pack(hil_gps(t_usec, gps)))
            c["hil_gps_sent"] += 1
        if position is not None and s.pos_interval_usec is not None:
            s.next_pos_usec = t_usec + s.pos_interval_usec
            frames.append(pack(odometry_ned(t_usec, position)))
            c["odometry_sent"] += 1
        if truth is not None and s.hsq_interval_usec is not None:
            s.next_hsq_usec = t_usec + s.hsq_interval_usec
            frames.append(pack(hil_state_quaternion(truth, self.config.home)))
            c["hil_state_quaternion_sent"] += 1
        if t_usec >= s.next_hb_usec:
            s.next_hb_usec = t_usec + self._hb_interval_usec
            frames.append(pack(heartbeat(_SIMULATOR_HEARTBEAT)))
            c["heartbeat_sent"] += 1
        return b"".join(frames)


@dataclass
class Px4HilClock:
    """PX4 as the vehicle's clock partner (the process's side of the PX4 link): the step to
    take, the sensor synthesis and the lockstep. No sockets, and it never advances the
    physics itself (the vehicle process does, with the ``Step`` it gives).

    ``feed(data)`` hands the link a chunk of PX4's stream, takes its answers (``released``:
    one released the next step) and returns the bytes to send back (acks); ``step(kind)``
    is the step the process takes now, ``state()`` the sensor data after it.
    """

    vehicle: Vehicle
    config: Px4HilConfig = field(default_factory=Px4HilConfig)
    environment: Environment | None = None
    telemetry: TelemetryLike | None = None

    def __post_init__(self) -> None:
        cfg = self.config
        if self.environment is None:
            self.environment = Environment(cfg.home, noise=None,  # the truth: no mission given
                                           gravity_m_s2=self.vehicle.params.gravity_m_s2)
        self.link = Px4HilLink(cfg)
        self.period_usec = self.link.period_usec
        n = cfg.physics_steps_per_period
        self.physics_steps = n if n is not None else max(
            1, round(self.period_usec * 1e-6 / self.vehicle.dt_s))
        self._step_usec = round(self.physics_steps * self.vehicle.dt_s * 1e6)
        self.clock_counters: dict[str, int] = dict.fromkeys(CLOCK_COUNTER_NAMES, 0)
        self.time_usec = cfg.start_time_usec
        self.omega_cmd_rad_s: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self.armed = False
        self.lockstep = False
        self.first_sensor_usec: int | None = None
        self.last_sensor_usec: int | None = None
        self.released = False  # an answer released the next step
        self._tm: TelemetryLike = self.telemetry or NullTelemetry()
        self._wants = wants_of(self._tm)
        self._last_refusal_event_usec = -(10**12)

    @property
    def counters(self) -> dict[str, int]:
        """The clock's and the link's counters, one dict (a new one each call)."""
        return {**self.clock_counters, **self.link.counters}

    # --- the connection -----------------------------------------------------------------

    def connected(self) -> None:
        """A (new) PX4 connection: back to freewheel with the rotors stopped."""
        self.clock_counters["connections"] += 1
        self.lockstep = False
        self.armed = False
        self.omega_cmd_rad_s = (0.0, 0.0, 0.0, 0.0)
        self.link.restart()
        self.released = False
        self.first_sensor_usec = self.last_sensor_usec = None
        self._tm.event(self.t_s, "info", "PX4 connected: freewheel until its first actuators")

    def disconnected(self) -> None:
        """PX4 went away: no commands any more."""
        self.lockstep = False
        self.armed = False
        self.omega_cmd_rad_s = (0.0, 0.0, 0.0, 0.0)
        self._tm.event(self.t_s, "warning", "PX4 disconnected")

    # --- PX4's answers ------------------------------------------------------------------

    def feed(self, data: bytes) -> bytes:
        """A chunk of the stream from PX4: its answers taken (an answer to the newest sensor
        data sets ``released``); returns what to send back (acks, maybe b"")."""
        answers, reply = self.link.decode(data)
        for a in answers:
            if self.accept(a):
                self.released = True
        return reply

    def accept(self, answer: Answer) -> bool:
        """PX4's answer: the command in force (a refused one holds the last); True if it
        releases a step (the first answer of a connection, or one to the newest sensor
        data); an answer to older sensor data only updates the command (``stale_answers``)."""
        c = self.clock_counters
        armed = answer.armed
        if armed != self.armed:
            self.armed = armed
            self._tm.event(self.t_s, "arm" if armed else "disarm",
                           "PX4 armed" if armed else "PX4 disarmed: rotors stop")
        if isinstance(answer, RotorCommand):
            k = self.vehicle.params.omega_max_rad_s
            u = answer.controls
            self.omega_cmd_rad_s = (u[0] * k, u[1] * k, u[2] * k, u[3] * k)
        else:
            self._refused(answer.why)
        if not self.lockstep:
            self.lockstep = True
            self._tm.event(self.t_s, "info",
                           f"lockstep with PX4 from t = {self.t_s:.3f} s "
                           f"({c['freewheel_steps']} freewheel steps)")
            return True
        if self._is_stale(answer.stamp):
            c["stale_answers"] += 1
            return False
        return True

    def _refused(self, why: str) -> None:
        """Refused controls: reported at most once a simulated second."""
        if self.time_usec - self._last_refusal_event_usec >= 1_000_000:
            self._last_refusal_event_usec = self.time_usec
            self._tm.event(self.t_s, "refused_input", why)

    def _is_stale(self, t_usec: int) -> bool:
        """An answer stamped with one of our older sensor times (not the newest)."""
        first, last = self.first_sensor_usec, self.last_sensor_usec
        return first is not None and last is not None and first <= t_usec < last

    # --- clock --------------------------------------------------------------------------

    @property
    def t_s(self) -> float:
        """Simulated time of the newest sensor sample [s]."""
        return self.time_usec * 1e-6

    def step(self, kind: str) -> Step:
        """The step of one IMU period with the command in force, counted as ``kind``
        (``freewheel_steps``: before lockstep, wall-clock paced; ``lockstep_steps``: an
        answer released it; ``timeout_steps``: PX4 did not answer in time, the fallback);
        the sensor data at its end is ``state()``, once the process has taken it."""
        c = self.clock_counters
        c[kind] += 1
        c["steps"] += 1
        self.released = False
        self.time_usec += self._step_usec
        return self.omega_cmd_rad_s, self.physics_steps

    def state(self) -> bytes:
        """The sensors at ``time_usec`` (synthesized here, encoded by the link), telemetry."""
        v, env, link, t = self.vehicle, self.environment, self.link, self.time_usec
        assert env is not None
        y = v.y
        accel = v.accel_m_s2
        imu = env.imu(y, accel)  # before the GPS: the noise is drawn in this order
        gps = env.gps(y) if link.gps_due(t) else None
        position = env.position(y) if link.position_due(t) else None
        truth = VehicleSnapshot(
            t_s=t * 1e-6, pos_nwu_m=(y[0], y[1], y[2]), vel_nwu_m_s=(y[3], y[4], y[5]),
            quat_nwu_flu_wxyz=(y[6], y[7], y[8], y[9]), omega_flu_rad_s=(y[10], y[11], y[12]),
            accel_nwu_m_s2=accel, on_ground=v.on_ground, gravity_m_s2=v.params.gravity_m_s2,
        ) if link.truth_due(t) else None
        out = link.encode_state(t, imu, gps, truth, position)
        if self.first_sensor_usec is None:
            self.first_sensor_usec = t
        self.last_sensor_usec = t
        c = self.clock_counters
        if c["steps"] % self.config.telemetry_every == 0 and self._wants("state"):
            self._tm.publish("state", t * 1e-6, **state_fields(y, v.on_ground))
        return out


def hil_gps(time_usec: int, fix: GpsFix) -> mavlink.MAVLink_hil_gps_message:
    """HIL_GPS from a ``GpsFix``: degE7, alt mm MSL, eph/epv cm, NED cm/s, cog cdeg."""
    vn, ve, vd = fix.vel_ned_m_s
    ground = math.hypot(vn, ve)
    cog = round(math.degrees(math.atan2(ve, vn)) * 100.0) % 36000 if ground > 0.1 else 65535

    def i16(x: float) -> int:
        return max(-32768, min(32767, round(x)))

    return mavlink.MAVLink_hil_gps_message(
        time_usec, fix.fix_type, round(fix.lat_deg * 1e7), round(fix.lon_deg * 1e7),
        round(fix.alt_amsl_m * 1000.0), min(65535, round(fix.eph_m * 100.0)),
        min(65535, round(fix.epv_m * 100.0)), min(65535, round(ground * 100.0)),
        i16(vn * 100.0), i16(ve * 100.0), i16(vd * 100.0), cog, fix.satellites, 0, 0)


#: ODOMETRY's upper-triangular 6 x 6 covariance: the indices of the diagonal (x, y, z, then
#: the three angles or angular rates), as simulator_mavlink reads them (``[0]``, ``[6]``,
#: ``[11]``; ``[15]``, ``[18]``, ``[20]``)
_COVARIANCE_DIAGONAL = (0, 6, 11, 15, 18, 20)


def _covariance(var3: float) -> list[float]:
    """x, y, z variance ``var3`` and no angular part (NaN: not measured), others 0."""
    cov = [0.0] * 21
    for k, i in enumerate(_COVARIANCE_DIAGONAL):
        cov[i] = var3 if k < 3 else math.nan
    return cov


def odometry_ned(time_usec: int, fix: PositionFix) -> mavlink.MAVLink_odometry_message:
    """ODOMETRY from a ``PositionFix``: position and velocity in MAV_FRAME_LOCAL_NED (from
    home, m, m/s) with their variances, no orientation or rates (NaN), estimator type
    VISION, which simulator_mavlink publishes as ``vehicle_visual_odometry``
    (``handle_message_odometry``; MOCAP would go to ``vehicle_mocap_odometry``, which EKF2
    does not read)."""
    nan = math.nan
    pn, pe, pd = fix.pos_ned_m
    vn, ve, vd = fix.vel_ned_m_s
    return mavlink.MAVLink_odometry_message(
        time_usec, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_NED, pn, pe, pd,
        [nan, nan, nan, nan], vn, ve, vd, nan, nan, nan, _covariance(fix.pos_std_m**2),
        _covariance(fix.vel_std_m_s**2), 0, mavlink.MAV_ESTIMATOR_TYPE_VISION, 100)


class Px4HilBridge:
    """PX4 as the vehicle process's ``Partner`` (``sim_vehicle.links.contract``), over the
    thin TCP transport: listen on 127.0.0.1:4560+N, one PX4 at a time.

    The process's loop (``VehicleProcess.run``) is the loop: without a connection its
    wall-clock periods wait for PX4 to connect (no step: time stands still); before PX4's
    first answer, one freewheel step per wall-clock period; in lockstep, the one lockstep
    rule (``sim_vehicle.lockstep``): wait for the answer to the sensor data sent last, a
    timeout steps once anyway."""

    def __init__(self, clock: Px4HilClock, host: str = LOOPBACK, port: int | None = None,
                 speed: float = 1.0, lockstep_speed: float | None = None) -> None:
        self.clock = clock
        self.speed = speed
        #: the freewheel's pace: ``speed``, but never faster than real time. PX4 boots while
        #: it freewheels (rcS starts its modules after the first HIL_SENSOR) and answers
        #: nothing until it is up; sensor data sent faster than it can take them piles up
        #: (827 answers to stale sensor messages at 8x) and its estimator comes out of the
        #: flood wrong: "vertical velocity unstable", "High Accelerometer Bias", home 0.4-1 m
        #: off and a take-off to 2.4-3 m instead of 2 (PX4 main 0d4ae424). At 1x: 40
        #: freewheel steps, no stale answer, home within 3 cm.
        self.freewheel_speed = min(speed, MAX_FREEWHEEL_SPEED)
        self.lockstep_speed = lockstep_speed
        self._pace = None if lockstep_speed is None else Pace(lockstep_speed)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((host, clock.config.port if port is None else port))
        self.sock.listen(1)
        self.sock.setblocking(False)  # accept after select: a connection reset meanwhile
        self.address: tuple[str, int] = self.sock.getsockname()
        self.conn: socket.socket | None = None
        self.rule = Lockstep(clock.config.lockstep_timeout_s, max_poll_s=_MAX_POLL_S)
        self.wall_period_s = clock.period_usec * 1e-6 / self.freewheel_speed
        self._fresh = False  # a step was taken: its sensor data goes out next

    # --- the process's partner ----------------------------------------------------------

    @property
    def lockstep(self) -> bool:
        """Connected and PX4 has answered (else the wall clock paces the freewheel)."""
        return self.conn is not None and self.clock.lockstep

    def time_s(self, k: int) -> float:
        """The time of the newest sensor data [s] (PX4's clock; ``k`` unused)."""
        return self.clock.t_s

    def send_state(self) -> None:
        """The sensor data after the step just taken, held to ``lockstep_speed``."""
        if not self._fresh or self.conn is None:
            return
        self._fresh = False
        out = self.clock.state()
        if self.clock.lockstep and self._pace is not None:
            # held to ``lockstep_speed``: a companion that flies PX4 on the wall clock
            # reacts later the faster PX4 runs (seen: 35 % instead of 16 % overshoot on
            # Fig. 2's x step, uncapped)
            self._pace.hold(self.clock.vehicle.t_s)
        self._send(out)

    def wall_duties(self, now: float, wall_s: float) -> float:
        """None, ever (PX4 talks to the ground stations itself)."""
        return math.inf

    def answered(self) -> bool:
        """PX4 answered the newest sensor data, or went away (nothing to wait for)."""
        return self.clock.released or self.conn is None

    def poll(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` (at most ``_MAX_POLL_S``) for PX4 to connect, or for its
        bytes: feed them, send what they ask."""
        conn = self.conn
        if conn is None:
            self._accept(min(timeout_s, _MAX_POLL_S))
            return
        try:
            r, _, _ = select.select([conn], [], [], timeout_s)
            if not r:
                return
            data = conn.recv(65536)
        except (OSError, ValueError):
            self._hang_up()
            return
        if not data:
            self._hang_up()
            return
        out = self.clock.feed(data)
        if out:
            self._send(out)

    def resend(self) -> None:
        """Never asked (no resend: PX4's answer to lost sensor data is the timeout step)."""

    def timed_out(self) -> None:
        """No answer in time: the step is taken anyway (``command``)."""

    def paced(self) -> None:
        """Nothing: the freewheel goes on until PX4's first answer."""

    def command(self) -> Step | None:
        """No step without PX4; a freewheel step before its first answer; in lockstep the
        step its answer released, or the timeout's."""
        clock = self.clock
        if self.conn is None:
            return None
        self._fresh = True
        if not clock.lockstep:
            return clock.step("freewheel_steps")
        return clock.step("lockstep_steps" if clock.released else "timeout_steps")

    def status(self) -> dict[str, object]:
        """Lockstep, armed and the bridge's counters, for the status topic."""
        clock = self.clock
        return {"lockstep": clock.lockstep, "armed": clock.armed, "bridge": clock.counters}

    def counters(self) -> dict[str, int]:
        """The clock's and the link's counters (a copy)."""
        return self.clock.counters

    def close(self) -> None:
        """Drop PX4's connection, stop listening."""
        self._hang_up()
        self.sock.close()

    # --- the transport ------------------------------------------------------------------

    def _accept(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for PX4 to connect: a new connection freewheels."""
        try:
            ready, _, _ = select.select([self.sock], [], [], timeout_s)
            if not ready:
                return
            conn, _ = self.sock.accept()
        except OSError:  # BlockingIOError: it went away between select and accept
            return
        conn.setblocking(True)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.conn = conn
        self._fresh = False
        self.clock.connected()

    def _send(self, data: bytes) -> None:
        conn = self.conn
        assert conn is not None
        try:
            conn.sendall(data)
        except OSError:
            self._hang_up()

    def _hang_up(self) -> None:
        if self.conn is not None:
            self.conn.close()
            self.conn = None
            self.clock.disconnected()


__all__ = [
    "ARMED_FLAG",
    "HIL_SENSOR_FIELDS",
    "MAX_FREEWHEEL_SPEED",
    "Px4HilBridge",
    "Px4HilClock",
    "Px4HilConfig",
    "Px4HilLink",
    "RefusedControls",
    "hil_gps",
    "odometry_ned",
]
