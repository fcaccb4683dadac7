"""ArduPilot's JSON physics backend (``--model JSON``): the paper's quadrotor as SITL's physics.

Checked against ArduPilot master ``46ae78597c`` ``libraries/SITL/SIM_JSON.{h,cpp}`` and
``libraries/AP_HAL_SITL/SITL_cmdline.cpp``:

- **port**: SITL sends servo packets to 127.0.0.1:9002 + 10·instance (``SIM_OUT_PORT`` 9002,
  ``simulator_port_out += _instance * 10``); we bind there and reply to the sender's address.
- **servo packet** (little-endian, ``struct servo_packet_16/32``): ``<HHI16H`` 40 B magic
  18458, or with 32 channels ``<HHI32H`` 72 B magic 29569: magic, ``frame_rate`` (Hz,
  SIM_RATE_HZ, 1200 by default), ``frame_count``, ``pwm[]`` µs. ``pwm[n]`` is SERVO(n+1),
  which defaults to motor n+1 (``AP_Motors::add_motor_num`` → ``set_aux_channel_default``).
  PWM 0 = channel not driven (rotor command 0), PWM_MIN or below = stopped (0); otherwise
  command c = (pwm + ½ − PWM_MIN) / (PWM_MAX − PWM_MIN) clamped to [0, 1]: ArduCopter's
  ``AP_MotorsMulticopter::output_to_pwm`` truncates PWM_MIN + (PWM_MAX − PWM_MIN)·actuator
  to an ``int16_t``, so a PWM p stands for every actuator in [p, p + 1) µs, whose middle is
  p + ½ (read as p, the output is half a step low on average). ``tuning.ARDUPILOT_PWM_MIN_US``/
  ``ARDUPILOT_PWM_MAX_US`` are the ``MOT_PWM_MIN``/``MOT_PWM_MAX`` shipped in
  ``sim_vehicle/data/ardupilot/qfsitl_plus.parm`` (derived in ``sim_vehicle.bridge.tuning``:
  the widest range ``int16_t`` holds; a test keeps the file equal).
- **step**: ``round(1 / (frame_rate · dt))`` ≥ 1 physics steps of the vehicle's ``dt_s`` per
  packet (exactly 1/frame_rate when the physics rate is a multiple of it, e.g. 1200 Hz for
  the default SIM_RATE_HZ); ``timestamp`` reports the time actually simulated, and SITL
  adapts its frame time to it (``adjust_frame_time(1.0 / deltat)``). SITL's clock is whole
  µs: ``recv_fdm`` adds ``deltat * 1.0e6`` to the ``uint64_t`` ``time_now_us``, truncating,
  and the difference of two stamps k·h and (k − 1)·h comes out a hair under h as often as
  over: 7 % of 400 or 800 Hz frames were 1 µs short (2499 of 2500 µs), and a 400 Hz main
  loop that needs 2500 µs then waits a second frame ("Main loop slow"). The stamp is sent
  scaled by ``TIMESTAMP_SCALE`` (``sitl_timestamp``): each difference is then
  h·(1 + 10⁻⁸), above h by more than the rounding (≤ 10⁻⁶ µs within an hour), and
  truncates to h's µs exactly; the stamp runs 36 µs ahead after an hour, which SITL, using
  differences only, never sees.
- **reply**: one compact JSON line per packet (``parse_sensors``): ``timestamp`` s,
  ``imu.gyro`` rad/s body FRD, ``imu.accel_body`` specific force m/s² body FRD (≈ [0, 0,
  −9.81] at rest), ``position`` m NED from the origin, ``velocity`` m/s NED,
  ``quaternion`` [w, x, y, z] FRD → NED. The parser finds each key with ``strstr`` from the
  start of the line (``""`` section) and reads the value 2 characters after the key (``":``),
  so the JSON is compact (no spaces) and no key we send contains another key of its table
  (no ``velocity_wind``, no ``attitude``/``altitude`` substrings). ``recv_fdm`` turns every
  ``\\n`` into NUL and parses the text between the last two NULs, so a reply is framed
  ``"\\n" + json + "\\n"``: with only a trailing newline the very first reply has no NUL
  before it and is skipped until the next one arrives.
- **frame_count**: SITL increments it only after an applied reply. Lower than the last one
  ⇒ SITL restarted: physics reset (the vehicle back to its start pose, time to 0; SITL
  prints "Detected physics reset"). Equal ⇒ SITL resent the packet (no reply reached it):
  the last reply is sent again without stepping. (The lockstep rule of ``sim_vehicle.lockstep``
  from the other side: SITL is the clock and resends what was lost; the bridge never steps
  on its own: the rule's wait has no timeout, only the receive's 0.1 s to see a stop.)
  Wrong size, magic or a zero frame rate ⇒ counted and dropped, never an exception.
- **when the reply is**: ``JSON::update`` sends the servo packet of the loop just run, blocks
  in ``recv_fdm`` for the reply, adds its ``deltat`` to ``time_now_us``, and ``fill_fdm``
  hands the fields to the sensors (``AP_InertialSensor_SITL`` reads ``accel_body`` and
  ``gyro`` as they are: body FRD, m/s² and rad/s) on the advanced clock: the reply is the
  state *after* the step the packet drove, stamped with that time, as here. ``accel_body``
  is what ``SIM_Aircraft::update_dynamics`` makes for SITL's own models: the acceleration
  that moved the velocity over the step, minus gravity (``accel_earth + (0, 0, −g)``), in
  the body frame of the attitude after the step; the bridge sends the vehicle's mean
  acceleration over the step (Δv/Δt) the same way. ``velocity`` (float32, ``strtof``) and
  ``position`` (double) are the end of the step; ``quaternion`` [w, x, y, z] gives SITL's
  ``dcm`` (body → earth, ``Quaternion::rotation_matrix``).
- SITL synthesizes GPS, baro and compass from this state itself, and adds its own sensor
  noise (``SIM_*`` parameters): the reply is the true state. Its accelerometer model is
  set in the shipped ``.parm`` (``sim_vehicle.bridge.tuning``: the accelerometer
  calibration).

Three parts, calls one way: ``ArduPilotJsonBridge`` (the UDP transport and the vehicle
process's ``Partner``: ``VehicleProcess.run`` is the loop) calls ``ArduPilotJsonClock`` (the
process's side, no sockets: frame counts, the step to take, the reply, telemetry), which calls
``ArduPilotJsonLink`` (the wire only: servo packet -> typed ``ServoFrame``, state -> reply
line).
"""

from __future__ import annotations

import math
import socket
import struct
from dataclasses import dataclass, field

import orjson

from qfsitl.math.rotations import quat_to_euler
from qfsitl.mavlink.frames import (
    quat_nwu_flu_to_ned_frd,
    rotate_world_to_body,
    vec_flu_to_frd,
    vec_nwu_to_ned,
)
from qfsitl.mavlink.ports import LOOPBACK, ardupilot_json_port
from sim_vehicle.bridge._common import (
    NullTelemetry,
    TelemetryLike,
    state_fields,
)
from sim_vehicle.bridge.ardupilot_extnav import ExtNavSender
from sim_vehicle.bridge.geometry import (
    AP_PLUSREV,
    PAPER_PLUS,
    RotorGeometry,
    rotor_map,
)
from sim_vehicle.bridge.tuning import ARDUPILOT_PWM_MAX_US, ARDUPILOT_PWM_MIN_US
from sim_vehicle.links.contract import Step, wants_of
from sim_vehicle.lockstep import Lockstep
from sim_vehicle.vehicle import Vehicle

SERVO16 = struct.Struct("<HHI16H")
SERVO32 = struct.Struct("<HHI32H")
_HEADER = struct.Struct("<HHI")  # magic, frame_rate, frame_count
MAGIC16 = 18458
MAGIC32 = 29569

#: PWM range of a motor output [µs]: MOT_PWM_MIN / MOT_PWM_MAX of the shipped .parm file.
#: A PWM stands for the middle of the actuator interval ``output_to_pwm`` truncates to it.
PWM_TRUNCATION_OFFSET_US = 0.5

#: the longest wait for a servo packet: the process sees a stop within it
_RECV_TIMEOUT_S = 0.1
#: the link's counters (``ArduPilotJsonLink``): datagrams decoded and refused
LINK_COUNTER_NAMES: tuple[str, ...] = ("packets", "malformed")
#: the clock's counters (``ArduPilotJsonClock``): steps, replies and SITL's clock events
CLOCK_COUNTER_NAMES: tuple[str, ...] = (
    "steps", "replies", "duplicates", "resets", "frames_skipped",
)
COUNTER_NAMES: tuple[str, ...] = LINK_COUNTER_NAMES + CLOCK_COUNTER_NAMES


@dataclass(frozen=True)
class ServoPacket:
    """A decoded servo packet: frame rate [Hz], frame count, PWM [µs] per channel."""

    magic: int
    frame_rate_hz: int
    frame_count: int
    pwm_us: tuple[int, ...]


def decode_servo_packet(data: bytes) -> ServoPacket | None:
    """The packet, or None if its size or magic is wrong (16 or 32 channels)."""
    if len(data) == SERVO16.size:
        fields_ = SERVO16.unpack(data)
        if fields_[0] != MAGIC16:
            return None
    elif len(data) == SERVO32.size:
        fields_ = SERVO32.unpack(data)
        if fields_[0] != MAGIC32:
            return None
    else:
        return None
    return ServoPacket(fields_[0], fields_[1], fields_[2], tuple(fields_[3:]))


def encode_servo_packet(frame_rate_hz: int, frame_count: int, pwm_us: list[int] | tuple[int, ...]
                        ) -> bytes:
    """A servo packet as SITL sends it (16 channels, or 32 when ``pwm_us`` has more than 16)."""
    if len(pwm_us) <= 16:
        return SERVO16.pack(MAGIC16, frame_rate_hz, frame_count,
                            *(list(pwm_us) + [0] * (16 - len(pwm_us))))
    return SERVO32.pack(MAGIC32, frame_rate_hz, frame_count,
                        *(list(pwm_us) + [0] * (32 - len(pwm_us))))


def pwm_to_command(pwm_us: int, pwm_min_us: int = ARDUPILOT_PWM_MIN_US,
                   pwm_max_us: int = ARDUPILOT_PWM_MAX_US) -> float:
    """Motor command in [0, 1] from a PWM [µs]: 0 (not driven) and ``pwm_min_us`` or below
    (stopped) give 0; above, the middle of the interval ArduCopter truncated to ``pwm_us``
    (see the module docstring), at most 1."""
    if pwm_us <= pwm_min_us:
        return 0.0
    c = (pwm_us + PWM_TRUNCATION_OFFSET_US - pwm_min_us) / (pwm_max_us - pwm_min_us)
    return 1.0 if c > 1.0 else c


@dataclass(frozen=True)
class ArduPilotJsonConfig:
    """Instance, geometry and PWM range of the ArduPilot link."""

    instance: int = 0
    geometry: RotorGeometry = AP_PLUSREV
    pwm_min_us: int = ARDUPILOT_PWM_MIN_US
    pwm_max_us: int = ARDUPILOT_PWM_MAX_US
    # publish the state topic every N packets: 4 at SIM_RATE_HZ 1200 = 300 Hz, so a state
    # sample lies within 1.7 ms of any instant (qfsitl.analysis.recording joins a stack's
    # periods to the nearest state within 3 ms); every packet cost 15 % of the link's time
    telemetry_every: int = 4

    @property
    def port(self) -> int:
        """UDP port we bind (9002 + 10 · instance)."""
        return ardupilot_json_port(self.instance)


def state_json_bytes(t_s: float, y: list[float], accel_nwu_m_s2: tuple[float, float, float],
                     gravity_m_s2: float) -> bytes:
    """The compact JSON line (no newline) SITL's ``parse_sensors`` reads, NED / FRD.

    Encoded with ``orjson`` (compact, shortest round-trip floats, keys in insertion order):
    ``json.dumps`` cost 5x more, and the link runs at SIM_RATE_HZ = 1200 Hz times the
    speed-up. Non-finite values are written as 0 (JSON has no NaN; orjson would write
    ``null``)."""
    q = (y[6], y[7], y[8], y[9])
    ax, ay, az = accel_nwu_m_s2
    gyro: tuple[float, ...] = vec_flu_to_frd((y[10], y[11], y[12]))
    accel: tuple[float, ...] = vec_flu_to_frd(rotate_world_to_body(q, (ax, ay, az + gravity_m_s2)))
    pos: tuple[float, ...] = vec_nwu_to_ned((y[0], y[1], y[2]))
    vel: tuple[float, ...] = vec_nwu_to_ned((y[3], y[4], y[5]))
    quat: tuple[float, ...] = quat_nwu_flu_to_ned_frd(q)
    if not math.isfinite(math.fsum((t_s, *gyro, *accel, *pos, *vel, *quat))):
        t_s = t_s if math.isfinite(t_s) else 0.0
        gyro, accel, pos, vel, quat = (_finite(v) for v in (gyro, accel, pos, vel, quat))
    return orjson.dumps({"timestamp": t_s, "imu": {"gyro": gyro, "accel_body": accel},
                         "position": pos, "velocity": vel, "quaternion": quat})


#: the ``timestamp`` SITL gets is the simulated time times this (see the module docstring)
TIMESTAMP_SCALE = 1.0 + 1e-8


def sitl_timestamp(t_s: float) -> float:
    """The ``timestamp`` [s] that makes SITL's whole-µs clock advance by exactly each frame's
    µs for the simulated time ``t_s`` [s] (``TIMESTAMP_SCALE``)."""
    return t_s * TIMESTAMP_SCALE


def _finite(v: tuple[float, ...]) -> tuple[float, ...]:
    return tuple(x if math.isfinite(x) else 0.0 for x in v)


def state_json(t_s: float, y: list[float], accel_nwu_m_s2: tuple[float, float, float],
               gravity_m_s2: float) -> str:
    """``state_json_bytes`` as text."""
    return state_json_bytes(t_s, y, accel_nwu_m_s2, gravity_m_s2).decode("ascii")


#: A checked servo packet as the clock takes it: (frame rate [Hz] > 0, frame count, the
#: motor commands in the paper's rotor order, Ω_i/Ω_max in [0, 1]). A plain tuple: built
#: SIM_RATE_HZ × speed-up times a second, and a NamedTuple costs 1 µs more each.
ServoFrame = tuple[int, int, tuple[float, float, float, float]]


class ArduPilotJsonLink:
    """ArduPilot's JSON wire, both ways: no physics, no sockets. ``decode`` a servo packet
    into a ``ServoFrame`` (None: malformed, counted); ``encode_state`` the reply line."""

    def __init__(self, config: ArduPilotJsonConfig) -> None:
        self.config = config
        self.mapping = rotor_map(config.geometry, PAPER_PLUS)
        self.counters: dict[str, int] = dict.fromkeys(LINK_COUNTER_NAMES, 0)
        self._motor_pwm = struct.Struct(f"<{len(self.mapping)}H")
        self._pwm_min = config.pwm_min_us
        self._pwm_offset = config.pwm_min_us - PWM_TRUNCATION_OFFSET_US
        self._pwm_scale = 1.0 / (config.pwm_max_us - config.pwm_min_us)

    def decode(self, data: bytes) -> ServoFrame | None:
        """The packet as a ``ServoFrame``, or None if its size, magic or frame rate is wrong.

        The hot path (SIM_RATE_HZ × speed-up calls a second): the header and the motor
        channels are unpacked in place, without building a ``ServoPacket``; the mapping is
        ``outputs_to_rotor_commands(pwm_to_command(...))`` inline."""
        c = self.counters
        c["packets"] += 1
        size = len(data)
        magic, rate_hz, frame_count = _HEADER.unpack_from(data) if size >= 8 else (0, 0, 0)
        if not ((size == SERVO16.size and magic == MAGIC16)
                or (size == SERVO32.size and magic == MAGIC32)) or rate_hz <= 0:
            c["malformed"] += 1
            return None
        pwm = self._motor_pwm.unpack_from(data, _HEADER.size)
        pmin, offset, scale = self._pwm_min, self._pwm_offset, self._pwm_scale
        u = [0.0, 0.0, 0.0, 0.0]
        for i, j in enumerate(self.mapping):
            p = pwm[i]
            x = 0.0 if p <= pmin else (p - offset) * scale
            u[j] = 1.0 if x > 1.0 else x
        return (rate_hz, frame_count, (u[0], u[1], u[2], u[3]))

    @staticmethod
    def encode_state(t_s: float, y: list[float], accel_nwu_m_s2: tuple[float, float, float],
                     gravity_m_s2: float) -> bytes:
        """The reply: ``state_json_bytes`` framed ``"\n" + json + "\n"`` (see the module)."""
        return b"\n" + state_json_bytes(t_s, y, accel_nwu_m_s2, gravity_m_s2) + b"\n"


@dataclass
class ArduPilotJsonClock:
    """ArduPilot as the vehicle's clock partner (the process's side of the JSON link): SITL
    drives; each new servo frame releases one step, and the state goes back after it. No
    sockets, and it never advances the physics itself (the vehicle process does, with the
    ``Step`` it gives): ``take(datagram)`` a packet (``pending``: a new frame to step for;
    its return value: a reply to send again now, for a repeated frame), ``step()`` the step
    the process takes, ``state()`` the reply after it."""

    vehicle: Vehicle
    config: ArduPilotJsonConfig = field(default_factory=ArduPilotJsonConfig)
    telemetry: TelemetryLike | None = None

    def __post_init__(self) -> None:
        self.link = ArduPilotJsonLink(self.config)
        self.mapping = self.link.mapping
        self.clock_counters: dict[str, int] = dict.fromkeys(CLOCK_COUNTER_NAMES, 0)
        y = self.vehicle.y
        self.start_pos_m = (y[0], y[1], y[2])
        self.start_psi_rad = quat_to_euler((y[6], y[7], y[8], y[9]))[2]
        self.last_frame_count: int | None = None
        self.last_reply: bytes | None = None
        self.omega_cmd_rad_s: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self.pending: Step | None = None  # the step a new frame released
        self.stepped = False  # a step was taken: its reply is due
        self._tm: TelemetryLike = self.telemetry or NullTelemetry()
        self._wants = wants_of(self._tm)
        self._steps_per_frame: dict[int, int] = {}

    @property
    def counters(self) -> dict[str, int]:
        """The clock's and the link's counters, one dict (a new one each call)."""
        return {**self.link.counters, **self.clock_counters}

    def take(self, data: bytes) -> bytes | None:
        """One datagram from SITL: a new frame sets ``pending`` (its step); a repeated frame
        count returns the reply sent last, to send again (no step); a lower one is SITL
        restarting (the vehicle back at its start pose). None: nothing to send now."""
        frame = self.link.decode(data)
        if frame is None:
            return None
        c = self.clock_counters
        rate_hz, frame_count, u = frame
        last = self.last_frame_count
        if last is not None:
            if frame_count == last:
                c["duplicates"] += 1
                return self.last_reply
            if frame_count < last:
                c["resets"] += 1
                self.vehicle.reset(self.start_pos_m, self.start_psi_rad)
                self._tm.event(self.vehicle.t_s, "info",
                               f"ArduPilot frame_count {frame_count} < {last}: physics reset")
            elif frame_count > last + 1:
                c["frames_skipped"] += frame_count - last - 1
        self.last_frame_count = frame_count
        k = self.vehicle.params.omega_max_rad_s
        self.omega_cmd_rad_s = cmd = (u[0] * k, u[1] * k, u[2] * k, u[3] * k)
        n = self._steps_per_frame.get(rate_hz)
        if n is None:
            n = self._steps_per_frame[rate_hz] = max(1, round(1.0 / (rate_hz * self.vehicle.dt_s)))
        self.pending = (cmd, n)
        return None

    def step(self) -> Step | None:
        """The step the newest frame released (None: none pending); ``stepped``: its reply
        (``state()``) is due."""
        step, self.pending = self.pending, None
        if step is not None:
            self.clock_counters["steps"] += 1
            self.stepped = True
        return step

    def state(self) -> bytes:
        """The reply after the step: the state line (kept to answer a repeated frame)."""
        v = self.vehicle
        c = self.clock_counters
        self.stepped = False
        y = v.y
        t_s = v.t_s
        self.last_reply = reply = self.link.encode_state(sitl_timestamp(t_s), y, v.accel_m_s2,
                                                         v.params.gravity_m_s2)
        c["replies"] += 1
        if c["steps"] % self.config.telemetry_every == 0 and self._wants("state"):
            self._tm.publish("state", t_s, **state_fields(y, v.on_ground))
        return reply


class ArduPilotJsonBridge:
    """ArduPilot SITL as the vehicle process's ``Partner`` (``sim_vehicle.links.contract``),
    over the thin UDP transport: bind 127.0.0.1:9002+10N, reply to each packet's sender.

    Always in lockstep with SITL, which is the clock: the wait of the one lockstep rule has
    no timeout (SITL resends a lost frame), its poll is one blocking receive that times out
    in the kernel after 0.1 s (a stop is seen within it)."""

    def __init__(self, clock: ArduPilotJsonClock, host: str = LOOPBACK,
                 port: int | None = None, extnav: ExtNavSender | None = None) -> None:
        self.clock = clock
        #: the position sensor as ArduCopter's external navigation (None: SITL's GPS only)
        self.extnav = extnav
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, clock.config.port if port is None else port))
        # a blocking socket whose receive times out in the kernel (SO_RCVTIMEO): a Python
        # socket timeout costs a poll() before every recvfrom and sendto, a select() per
        # packet halves the round trips a second
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO,
                                 struct.pack("ll", 0, round(_RECV_TIMEOUT_S * 1e6)))
        except (OSError, struct.error):
            self.sock.settimeout(_RECV_TIMEOUT_S)
        self.address: tuple[str, int] = self.sock.getsockname()
        self.rule = Lockstep(math.inf, max_poll_s=_RECV_TIMEOUT_S)
        self.wall_period_s = _RECV_TIMEOUT_S  # never used: always in lockstep
        self.lockstep = True
        self._peer: tuple[str, int] = (host, 0)  # the sender of the newest packet
        self.command = clock.step  # the step the new frame released (bound: the hot path)

    def time_s(self, k: int) -> float:
        """The physics' time [s] (SITL's clock; ``k`` unused)."""
        return self.clock.vehicle.t_s

    def answered(self) -> bool:
        """A new servo frame has come."""
        return self.clock.pending is not None

    def send_state(self) -> None:
        """The reply to the frame just stepped for."""
        if self.clock.stepped:
            if self.extnav is not None:  # before the reply: SITL reads it in that loop
                v = self.clock.vehicle
                self.extnav.after_step(v.t_s, v.y)
            try:
                self.sock.sendto(self.clock.state(), self._peer)
            except OSError:
                pass

    def wall_duties(self, now: float, wall_s: float) -> float:
        """None, ever (ArduPilot talks to the ground stations itself)."""
        return math.inf

    def poll(self, timeout_s: float) -> None:
        """Handle one datagram if one arrives within 0.1 s (the kernel's timeout, whatever
        ``timeout_s``)."""
        try:
            data, self._peer = self.sock.recvfrom(2048)
        except OSError:  # BlockingIOError (SO_RCVTIMEO), TimeoutError, closed
            return
        again = self.clock.take(data)
        if again is not None:
            self._send(again)

    def _send(self, reply: bytes) -> None:
        try:
            self.sock.sendto(reply, self._peer)
        except OSError:
            pass

    def resend(self) -> None:
        """Never asked: SITL resends a lost frame."""

    def timed_out(self) -> None:
        """Never: the wait has no timeout."""

    def paced(self) -> None:
        """Never: always in lockstep."""

    def status(self) -> dict[str, object]:
        """Always in lockstep with SITL; the bridge's counters."""
        return {"lockstep": True, "bridge": self.counters()}

    def counters(self) -> dict[str, int]:
        """The link's and the clock's counters, and the external navigation's (a copy)."""
        extra = {} if self.extnav is None else self.extnav.counters
        return {**self.clock.counters, **extra}

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()
        if self.extnav is not None:
            self.extnav.close()


__all__ = [
    "MAGIC16",
    "MAGIC32",
    "SERVO16",
    "SERVO32",
    "ArduPilotJsonBridge",
    "ArduPilotJsonClock",
    "ArduPilotJsonConfig",
    "ArduPilotJsonLink",
    "ServoFrame",
    "ServoPacket",
    "decode_servo_packet",
    "encode_servo_packet",
    "pwm_to_command",
    "state_json",
    "state_json_bytes",
]
