"""The vehicle <-> offboard hot path: one datagram of state out, one command back, per period.

State (vehicle -> offboard), two datagrams per period, all stamped ``time_usec`` =
simulated time:

1. ``ODOMETRY`` with ``estimator_type = MAV_ESTIMATOR_TYPE_AUTOPILOT``: the vehicle's
   estimate, i.e. what the controller sees (sensor model output), float precision. The
   offboard answers this one; it alone is on the lockstep's critical path.
2. ``HIL_STATE_QUATERNION``, the true state as PX4's simulators send it (quantized by its
   integer fields: degE7, mm, cm/s), and ``ODOMETRY`` with ``estimator_type =
   MAV_ESTIMATOR_TYPE_MOCAP``: the true state at float precision (a lab's motion-capture
   ground truth), for logs and metrics. Sent right after the first; both sides handle it
   while the other one works.

ODOMETRY frames: position and velocity in ``MAV_FRAME_LOCAL_NED`` (both ``frame_id`` and
``child_frame_id``), quaternion NED <- FRD, rates FRD. Covariances unknown (NaN).

Commands (offboard -> vehicle):

- ``HIL_ACTUATOR_CONTROLS``: ``controls[i] = Ω_i / Ω_max`` for rotor i+1 (0..1), others 0;
  ``mode`` carries ``MAV_MODE_FLAG_SAFETY_ARMED`` when the sender wants the motors armed;
  ``time_usec`` echoes the state it answers;
- ``SET_ATTITUDE_TARGET``: quaternion NED <- FRD, body rates FRD, ``thrust = U1 / U1_max``
  with U1_max = 4 b Ω_max² (0..1); ``time_boot_ms`` echoes the state; ``type_mask`` honoured.

Messages are preconstructed and refilled in place: nothing is allocated per period that
can be hoisted.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from pymavlink.dialects.v20 import common as mavlink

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
from qfsitl.mavlink.gcs_messages import empty_hil_state_quaternion, fill_hil_state_quaternion

_UNKNOWN_COV = [math.nan] + [0.0] * 20  # MAVLink: NaN first element = unknown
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


def _odometry(estimator_type: int) -> mavlink.MAVLink_odometry_message:
    ned = mavlink.MAV_FRAME_LOCAL_NED
    return mavlink.MAVLink_odometry_message(
        0, ned, ned, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        _UNKNOWN_COV, _UNKNOWN_COV, 0, estimator_type, 100)


class StateEncoder:
    """Packs the state datagram (three frames) with preconstructed messages."""

    def __init__(self, mav: mavlink.MAVLink, home: Home = DEFAULT_HOME) -> None:
        self.mav = mav
        self.home = home
        self._hil = empty_hil_state_quaternion()
        self._est = _odometry(AUTOPILOT)
        self._true = _odometry(MOCAP)

    @staticmethod
    def _fill_odometry(msg: mavlink.MAVLink_odometry_message, t_us: int, s: StateSample
                       ) -> None:
        msg.time_usec = t_us
        msg.x, msg.y, msg.z = pos_nwu_to_ned(s.pos_m)
        msg.q = list(quat_nwu_flu_to_ned_frd(s.quat_wxyz))
        msg.vx, msg.vy, msg.vz = vel_nwu_to_ned(s.vel_m_s)
        msg.rollspeed, msg.pitchspeed, msg.yawspeed = rates_flu_to_frd(s.omega_body_rad_s)

    def encode_estimate(self, t_s: float, estimate: StateSample) -> bytes:
        """Datagram 1: what the controller sees at simulated time ``t_s``."""
        self._fill_odometry(self._est, round(t_s * 1e6), estimate)
        return _pack(self.mav, self._est)

    def encode_truth(self, t_s: float, truth: StateSample,
                     specific_force_flu_m_s2: tuple[float, float, float]) -> bytes:
        """Datagram 2: the true state at simulated time ``t_s``."""
        t_us = round(t_s * 1e6)
        mav = self.mav
        h = self._hil
        fill_hil_state_quaternion(h, t_us, truth.pos_m, truth.vel_m_s, truth.quat_wxyz,
                                  truth.omega_body_rad_s, specific_force_flu_m_s2, self.home)
        self._fill_odometry(self._true, t_us, truth)
        return _pack(mav, h) + _pack(mav, self._true)


def _pack(mav: mavlink.MAVLink, msg: mavlink.MAVLink_message) -> bytes:
    """One frame with the link's running sequence number."""
    buf = msg.pack(mav)
    mav.seq = (mav.seq + 1) & 0xFF
    return buf


def odometry_usable(msg: mavlink.MAVLink_odometry_message) -> bool:
    """True if an ODOMETRY can be flown on: every field finite, a unit quaternion (±10 %)."""
    q = msg.q
    n2 = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]
    total = (msg.x + msg.y + msg.z + msg.vx + msg.vy + msg.vz + msg.rollspeed
             + msg.pitchspeed + msg.yawspeed + n2)  # NaN or inf anywhere: not finite
    return math.isfinite(total) and 0.81 <= n2 <= 1.21


def state_from_odometry(msg: mavlink.MAVLink_odometry_message) -> StateSample:
    """The paper-frame state of an ODOMETRY message (NED/FRD -> NWU/FLU)."""
    q = msg.q
    return StateSample(
        pos_ned_to_nwu((msg.x, msg.y, msg.z)), vel_ned_to_nwu((msg.vx, msg.vy, msg.vz)),
        quat_ned_frd_to_nwu_flu((q[0], q[1], q[2], q[3])),
        rates_frd_to_flu((msg.rollspeed, msg.pitchspeed, msg.yawspeed)),
    )


class ActuatorEncoder:
    """Packs HIL_ACTUATOR_CONTROLS for rotor speed commands."""

    def __init__(self, mav: mavlink.MAVLink, omega_max_rad_s: float) -> None:
        self.mav = mav
        self.scale = 1.0 / omega_max_rad_s
        self._msg = mavlink.MAVLink_hil_actuator_controls_message(0, [0.0] * 16, 0, 0)

    def encode(self, t_us: int, omega_cmd_rad_s: tuple[float, ...], armed: bool) -> bytes:
        """The command answering the state stamped ``t_us``."""
        m = self._msg
        m.time_usec = t_us
        k = self.scale
        c = m.controls
        c[0], c[1], c[2], c[3] = (omega_cmd_rad_s[0] * k, omega_cmd_rad_s[1] * k,
                                  omega_cmd_rad_s[2] * k, omega_cmd_rad_s[3] * k)
        m.mode = ARMED_FLAG if armed else 0
        return _pack(self.mav, m)


class AttitudeTargetEncoder:
    """Packs SET_ATTITUDE_TARGET from the position loop's output (paper frames in)."""

    def __init__(self, mav: mavlink.MAVLink, u1_max_n: float, target_system: int = 1,
                 target_component: int = 1) -> None:
        self.mav = mav
        self.scale = 1.0 / u1_max_n
        self._msg = mavlink.MAVLink_set_attitude_target_message(
            0, target_system, target_component,
            IGNORE_ROLL_RATE | IGNORE_PITCH_RATE | IGNORE_YAW_RATE, [1.0, 0.0, 0.0, 0.0],
            0.0, 0.0, 0.0, 0.0)

    def encode(self, t_us: int, q_nwu_flu: tuple[float, float, float, float], u1_n: float
               ) -> bytes:
        """Attitude (body FLU -> NWU) and thrust U1 (N) for the state stamped ``t_us``."""
        m = self._msg
        m.time_boot_ms = t_us // 1000
        m.q = list(quat_nwu_flu_to_ned_frd(q_nwu_flu))
        m.thrust = u1_n * self.scale
        return _pack(self.mav, m)
