"""The vehicle <-> offboard hot path: one datagram of state out, one command back, per period.

State (vehicle -> offboard), one datagram per period (``StateEncoder.encode_period``), its
frames all stamped ``time_usec`` = simulated time, in this order:

1. ``ODOMETRY`` with ``estimator_type = MAV_ESTIMATOR_TYPE_AUTOPILOT``: the vehicle's
   estimate, i.e. what the controller sees (sensor model output), float precision. The
   offboard answers this one; it alone is on the lockstep's critical path.
2. ``HIL_STATE_QUATERNION``, the true state as PX4's simulators send it (quantized by its
   integer fields: degE7, mm, cm/s), and ``ODOMETRY`` with ``estimator_type =
   MAV_ESTIMATOR_TYPE_MOCAP``: the true state at float precision (a lab's motion-capture
   ground truth), for logs and metrics. Behind the first in the same datagram (one system
   call a period each side, not two); the offboard answers the first before it reads
   these, and handles them while the vehicle works.

ODOMETRY frames: position and velocity in ``MAV_FRAME_LOCAL_NED`` (both ``frame_id`` and
``child_frame_id``), quaternion NED <- FRD, rates FRD. Covariances unknown (NaN).

Commands (offboard -> vehicle):

- ``HIL_ACTUATOR_CONTROLS``: ``controls[i] = Ω_i / Ω_max`` for rotor i+1 (0..1), others 0;
  ``mode`` carries ``MAV_MODE_FLAG_SAFETY_ARMED`` when the sender wants the motors armed;
  ``time_usec`` echoes the state it answers;
- ``SET_ATTITUDE_TARGET``: quaternion NED <- FRD, body rates FRD, ``thrust = U1 / U1_max``
  with U1_max = 4 b Ω_max² (0..1); ``time_boot_ms`` echoes the state; ``type_mask`` honoured.

Every per-period frame is packed by :mod:`qfsitl.mavlink.lean` (byte-identical to
pymavlink's, tested against it), values given in the wire order pymavlink defines.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink import lean
from qfsitl.mavlink.frames import (
    DEFAULT_HOME,
    Home,
    pos_ned_to_nwu,
    pos_nwu_to_ned,
    quat_ned_frd_to_nwu_flu,
    quat_nwu_flu_to_ned_frd,
    rates_flu_to_frd,
    rates_frd_to_flu,
    vel_ned_to_nwu,
    vel_nwu_to_ned,
)
from qfsitl.mavlink.gcs_messages import hil_state_quaternion_values

_UNKNOWN_COV = [math.nan] + [0.0] * 20  # MAVLink: NaN first element = unknown
_UNUSED_CONTROLS = (0.0,) * 12  # HIL_ACTUATOR_CONTROLS.controls[4:16]
MOCAP = mavlink.MAV_ESTIMATOR_TYPE_MOCAP
AUTOPILOT = mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT
ARMED_FLAG = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
MSG_HIL_STATE = mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
MSG_ODOMETRY = mavlink.MAVLINK_MSG_ID_ODOMETRY
MSG_ACTUATORS = mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
MSG_ATTITUDE_TARGET = mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET

# SET_ATTITUDE_TARGET type_mask bits
IGNORE_ROLL_RATE = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
IGNORE_PITCH_RATE = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
IGNORE_YAW_RATE = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
IGNORE_THRUST = mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
IGNORE_ATTITUDE = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE


class StateSample(NamedTuple):
    """One state of the vehicle in the paper's frames (NWU, FLU)."""

    pos_m: tuple[float, float, float]
    vel_m_s: tuple[float, float, float]
    quat_wxyz: tuple[float, float, float, float]
    omega_body_rad_s: tuple[float, float, float]


_NED = mavlink.MAV_FRAME_LOCAL_NED
_QUALITY = 100  # ODOMETRY.quality: 0 = invalid, 100 = best


#: ODOMETRY's fixed tail per estimator type: covariances unknown, frames NED, reset counter
#: 0, the estimator type and the quality
_ODOMETRY_TAILS = {kind: lean.FixedTail(lean.ODOMETRY, (*_UNKNOWN_COV, *_UNKNOWN_COV, _NED,
                                                        _NED, 0, kind, _QUALITY))
                   for kind in (AUTOPILOT, MOCAP)}
#: the estimate's ODOMETRY tail (a compiled packer fills its head: ``sim_vehicle.lockstep_period``)
ESTIMATE_TAIL = _ODOMETRY_TAILS[AUTOPILOT]
#: the truth's ODOMETRY tail (MOCAP; likewise)
TRUTH_TAIL = _ODOMETRY_TAILS[MOCAP]


class StateEncoder:
    """Packs the state datagrams (estimate; truth as two frames) for one link."""

    def __init__(self, mav: mavlink.MAVLink, home: Home = DEFAULT_HOME) -> None:
        self.mav = mav
        self.home = home

    def _odometry_frame(self, t_us: int, s: StateSample, estimator_type: int) -> bytes:
        """ODOMETRY in wire order: time, x y z, q, vx vy vz, rates, then the fixed tail
        (``_ODOMETRY_TAILS``)."""
        x, y, z = pos_nwu_to_ned(s.pos_m)
        q = quat_nwu_flu_to_ned_frd(s.quat_wxyz)
        vx, vy, vz = vel_nwu_to_ned(s.vel_m_s)
        p, qr, r = rates_flu_to_frd(s.omega_body_rad_s)
        return _ODOMETRY_TAILS[estimator_type].pack(self.mav, t_us, x, y, z, q[0], q[1], q[2],
                                                    q[3], vx, vy, vz, p, qr, r)

    def encode_estimate(self, t_s: float, estimate: StateSample) -> bytes:
        """The estimate's frame: what the controller sees at simulated time ``t_s``."""
        return self._odometry_frame(round(t_s * 1e6), estimate, AUTOPILOT)

    def encode_truth(self, t_s: float, truth: StateSample,
                     specific_force_flu_m_s2: tuple[float, float, float]) -> bytes:
        """The truth's frames: the true state at simulated time ``t_s``."""
        t_us = round(t_s * 1e6)
        return (lean.pack(self.mav, lean.HIL_STATE_QUATERNION, *hil_state_quaternion_values(
                    t_us, truth.pos_m, truth.vel_m_s, truth.quat_wxyz, truth.omega_body_rad_s,
                    specific_force_flu_m_s2, self.home))
                + self._odometry_frame(t_us, truth, MOCAP))

    def encode_period(self, t_s: float, estimate: StateSample, truth: StateSample,
                      specific_force_flu_m_s2: tuple[float, float, float]) -> bytes:
        """The period's datagram at simulated time ``t_s``: the estimate's frame first (the
        controller answers it as soon as it is read), then the truth's."""
        return (self.encode_estimate(t_s, estimate)
                + self.encode_truth(t_s, truth, specific_force_flu_m_s2))


#: The period's datagram as ``StateEncoder.encode_period`` packs it (and the vehicle's
#: compiled period): the estimate's ODOMETRY (AUTOPILOT), then the truth's
#: HIL_STATE_QUATERNION and ODOMETRY (MOCAP), each whole, from one sender; frames
#: ``PERIOD_ESTIMATE`` and ``PERIOD_TRUTH`` are the ODOMETRYs
PERIOD_FRAMES = lean.WholeFrames(lean.ODOMETRY, lean.HIL_STATE_QUATERNION, lean.ODOMETRY)
PERIOD_ESTIMATE, PERIOD_TRUTH = 0, 2


#: An estimate's quaternion counts as a unit one when |q|² is within these (|q| ± 10 %).
QUAT_NORM2_MIN, QUAT_NORM2_MAX = 0.81, 1.21


def _usable(pos: Sequence[float], q: Sequence[float], vel: Sequence[float],
            rates: Sequence[float]) -> bool:
    """Every value finite and a unit quaternion (±10 %): what can be flown on."""
    n2 = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]
    total = (pos[0] + pos[1] + pos[2] + vel[0] + vel[1] + vel[2] + rates[0] + rates[1]
             + rates[2] + n2)  # NaN or inf anywhere: not finite
    return math.isfinite(total) and QUAT_NORM2_MIN <= n2 <= QUAT_NORM2_MAX


def odometry_usable(msg: mavlink.MAVLink_odometry_message) -> bool:
    """True if an ODOMETRY can be flown on: every field finite, a unit quaternion (±10 %)."""
    return _usable((msg.x, msg.y, msg.z), msg.q, (msg.vx, msg.vy, msg.vz),
                   (msg.rollspeed, msg.pitchspeed, msg.yawspeed))


def _state(pos_ned: Sequence[float], q_ned_frd: Sequence[float], vel_ned: Sequence[float],
           rates_frd: Sequence[float]) -> StateSample:
    """The paper-frame state (NWU/FLU) of ODOMETRY's NED/FRD values."""
    return StateSample(pos_ned_to_nwu((pos_ned[0], pos_ned[1], pos_ned[2])),
                       vel_ned_to_nwu((vel_ned[0], vel_ned[1], vel_ned[2])),
                       quat_ned_frd_to_nwu_flu((q_ned_frd[0], q_ned_frd[1], q_ned_frd[2],
                                                q_ned_frd[3])),
                       rates_frd_to_flu((rates_frd[0], rates_frd[1], rates_frd[2])))


def state_from_odometry(msg: mavlink.MAVLink_odometry_message) -> StateSample:
    """The paper-frame state of an ODOMETRY message (NED/FRD -> NWU/FLU)."""
    return _state((msg.x, msg.y, msg.z), msg.q, (msg.vx, msg.vy, msg.vz),
                  (msg.rollspeed, msg.pitchspeed, msg.yawspeed))


class Odometry(NamedTuple):
    """What the offboard reads of an ODOMETRY: its stamp, whose it is (``estimator_type``:
    the estimate, or MOCAP for the truth), whether it can be flown on (``odometry_usable``)
    and the state in the paper's frames."""

    time_usec: int
    estimator_type: int
    usable: bool
    state: StateSample
    src_system: int  # the sender's system id

    def get_srcSystem(self) -> int:  # the name of a message object's accessor
        """The sender's system id, as a decoded message says it."""
        return self.src_system


def odometry_of(msg: mavlink.MAVLink_odometry_message) -> Odometry:
    """A decoded ODOMETRY message as the offboard reads it."""
    return Odometry(msg.time_usec, msg.estimator_type, odometry_usable(msg),
                    state_from_odometry(msg), msg.get_srcSystem())


_ODO = lean.ODOMETRY.index
_T, _X, _Q, _VX, _RATES, _TYPE = (_ODO["time_usec"], _ODO["x"], _ODO["q"], _ODO["vx"],
                                  _ODO["rollspeed"], _ODO["estimator_type"])


def odometry_of_values(v: Sequence[Any], src_system: int) -> Odometry:
    """``odometry_of`` of an ODOMETRY's wire values (``lean.whole_frame_values``: the
    lockstep's datagram read without a message object) from system ``src_system``; the same
    fields, the same checks."""
    pos, q, vel, rates = v[_X:_X + 3], v[_Q:_Q + 4], v[_VX:_VX + 3], v[_RATES:_RATES + 3]
    return Odometry(v[_T], v[_TYPE], _usable(pos, q, vel, rates), _state(pos, q, vel, rates),
                    src_system)


#: HIL_ACTUATOR_CONTROLS after the four rotors' controls, armed: unused controls, the mode
ARMED_ACTUATOR_TAIL = lean.FixedTail(lean.HIL_ACTUATOR_CONTROLS, (*_UNUSED_CONTROLS, ARMED_FLAG))


class ActuatorEncoder:
    """Packs HIL_ACTUATOR_CONTROLS for rotor speed commands."""

    def __init__(self, mav: mavlink.MAVLink, omega_max_rad_s: float) -> None:
        self.mav = mav
        self.scale = 1.0 / omega_max_rad_s

    def encode(self, t_us: int, omega_cmd_rad_s: Sequence[float], armed: bool) -> bytes:
        """The command answering the state stamped ``t_us``."""
        k = self.scale
        # wire order: time_usec, flags, controls[16], mode
        c = (omega_cmd_rad_s[0] * k, omega_cmd_rad_s[1] * k, omega_cmd_rad_s[2] * k,
             omega_cmd_rad_s[3] * k)
        if armed:  # the flight's every period: the fixed tail's frame
            return ARMED_ACTUATOR_TAIL.pack(self.mav, t_us, 0, *c)
        return lean.pack(self.mav, lean.HIL_ACTUATOR_CONTROLS, t_us, 0, *c, *_UNUSED_CONTROLS, 0)


class AttitudeTargetEncoder:
    """Packs SET_ATTITUDE_TARGET from the position loop's output (paper frames in)."""

    def __init__(self, mav: mavlink.MAVLink, u1_max_n: float, target_system: int = 1,
                 target_component: int = 1) -> None:
        self.mav = mav
        self.scale = 1.0 / u1_max_n
        self.target_system = target_system
        self.target_component = target_component
        self.type_mask = IGNORE_ROLL_RATE | IGNORE_PITCH_RATE | IGNORE_YAW_RATE

    def set_target(self, target_system: int) -> None:
        """Address the setpoints to system ``target_system`` from now on."""
        self.target_system = target_system

    def encode(self, t_us: int, q_nwu_flu: tuple[float, float, float, float], u1_n: float
               ) -> bytes:
        """Attitude (body FLU -> NWU) and thrust U1 (N) for the state stamped ``t_us``."""
        q = quat_nwu_flu_to_ned_frd(q_nwu_flu)
        # wire order: time_boot_ms, q, body rates, thrust, target system/component, type_mask
        return lean.pack(self.mav, lean.SET_ATTITUDE_TARGET, t_us // 1000, q[0], q[1], q[2],
                         q[3], 0.0, 0.0, 0.0, u1_n * self.scale, self.target_system,
                         self.target_component, self.type_mask)
