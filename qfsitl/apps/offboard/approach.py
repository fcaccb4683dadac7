"""Before the mission's t = 0: bring the vehicle to the mission's start pose and settle there.

A vehicle started without the mission (``qfsitl vehicle``) sits on the ground at home, or a
ground station may have flown it anywhere; the mission's reference starts at its start pose
(e.g. hovering at z = 1 m). Flown from t = 0 with the vehicle elsewhere, the mission would
judge the take-off as tracking error. So the companion first flies the vehicle there:

- ``SettleRule``: the one rule for "settled at a pose" (within ``SETTLE_POS_M`` of it and
  slower than ``SETTLE_VEL_M_S``, for ``SETTLE_S`` without a break), used by the offboard
  against its own vehicle and by the companion of the real stacks;
- ``Approach``: the reference from where the vehicle is to the start pose: a straight leg
  with the trapezoidal speed profile of the vehicle's own navigator
  (``sim_vehicle.flightstack.trajectory.Segment``) at the navigator's takeoff limits (PX4's
  MPC_TKO_SPEED up, MPC_Z_V_AUTO_DN down, MPC_XY_CRUISE across, MPC_ACC_*), yaw turned at
  MPC_YAWRAUTO_MAX; settled counts only once the reference has arrived (yaw included);
- ``approach_config``: the loop that flies it: the mission's own design (poles, rate,
  estimates) with integral action on every axis (the extended PID of eqs. 5-7) and the yaw
  compensator (eqs. 12-13), so that the start pose is reached whatever the mission tests:
  with a PD loop and a mass estimate 20 % low (Fig. 5) the vehicle would hang 0.85 m below
  it and never settle.

Pure: time, estimates and the start pose in; references and decisions out.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from qfsitl.control.controller import ControllerConfig
from qfsitl.math.rotations import Vec3, wrap_pi
from sim_vehicle.flightstack.navigator import Navigator
from sim_vehicle.flightstack.trajectory import Limits, Segment

#: The settle rule: within 0.1 m of the pose, below 0.1 m/s, for 2 s.
SETTLE_POS_M, SETTLE_VEL_M_S, SETTLE_S = 0.1, 0.1, 2.0
#: The stack companion's start rule (``START_RULE``): within 1 cm and below 2 cm/s, for 2 s.
#: The mission's t = 0 is its start pose: a residual r there is a free response of the loop
#: on top of the flight, r / A of a step A at first (the missions' finest bound is 2 % RMS,
#: 8 % max of the 0.5 m steps of Fig. 3: 10 mm and 40 mm), and a speed v gives a transient of
#: about v / ωn (0.27 Hz: 12 mm at 2 cm/s). The offboard's own vehicle settles on its
#: reference to the millimetre anyway; a flight stack, through its estimate, 10-50 mm
#: inside the 0.1 m rule.
START_POS_M, START_VEL_M_S = 0.01, 0.02
#: A vehicle settled at the start position is at the start pose when its yaw is this close
#: (the settle rule's 0.1 in radians, 5.7 deg: the attitude loop, 4.24 Hz, removes it in a
#: fraction of a second); farther, the approach turns it.
START_YAW_RAD = 0.1
#: Simulated seconds after the approach's reference arrived within which it must settle.
SETTLE_TIMEOUT_S = 30.0


@dataclass
class SettleRule:
    """Settled at a pose: within ``pos_m`` of it and below ``vel_m_s``, for ``hold_s`` on
    end (a sample outside starts the clock again). Fed one estimate at a time."""

    pos_m: float = SETTLE_POS_M
    vel_m_s: float = SETTLE_VEL_M_S
    hold_s: float = SETTLE_S
    since_s: float | None = None  # when the current run of samples within began
    error_m: float = math.inf  # of the last sample: distance to the pose
    speed_m_s: float = math.inf  # of the last sample
    settled: bool = False  # what the last ``update`` said

    def update(self, t_s: float, pos_m: Vec3, vel_m_s: Vec3, target_m: Vec3) -> bool:
        """Take the estimate at ``t_s``; True once settled at ``target_m``."""
        self.error_m = math.dist(pos_m, target_m)
        self.speed_m_s = math.sqrt(sum(v * v for v in vel_m_s))
        if self.error_m < self.pos_m and self.speed_m_s < self.vel_m_s:
            if self.since_s is None:
                self.since_s = t_s
            self.settled = t_s - self.since_s >= self.hold_s
        else:
            self.since_s = None
            self.settled = False
        return self.settled

    @property
    def within(self) -> bool:
        """The last sample was within the rule's bounds (the clock is running)."""
        return self.since_s is not None

    def reset(self) -> None:
        """Forget the run of samples within (the clock starts again at the next one)."""
        self.since_s = None
        self.settled = False

    def describe(self) -> str:
        """The rule in words, for messages."""
        return (f"within {self.pos_m:g} m and below {self.vel_m_s:g} m/s for "
                f"{self.hold_s:g} s")


def rest_rule() -> SettleRule:
    """The rule a stack's estimate is at rest by before the companion arms it: below
    ``START_VEL_M_S`` for ``SETTLE_S``, wherever it is. EKF2 has been seen to swing by up to
    0.3 m and 0.36 m/s on the ground after boot, the vehicle at rest (a loaded machine): armed
    inside that, the hold carries the error and the start pose is never reached."""
    return SettleRule(pos_m=math.inf, vel_m_s=START_VEL_M_S)


def start_rule() -> SettleRule:
    """The rule a stack companion settles at the mission's start pose by (``START_POS_M``,
    ``START_VEL_M_S``, ``SETTLE_S``)."""
    return SettleRule(pos_m=START_POS_M, vel_m_s=START_VEL_M_S)


def approach_limits() -> Limits:
    """The vehicle navigator's takeoff limits (its defaults, PX4's)."""
    nav = Navigator()
    return nav.limits(speed_up_m_s=nav.config.takeoff_speed_m_s)


def approach_config(mission_config: ControllerConfig) -> ControllerConfig:
    """The approach's loop: the mission's design with integral action on every axis and the
    yaw compensator on (see the module docstring)."""
    return dataclasses.replace(mission_config, integral=(True, True, True),
                               yaw_compensation=True)


def at_start(rule: SettleRule, psi_rad: float, start_psi_rad: float) -> bool:
    """The vehicle needs no approach: settled at the start position by ``rule`` (fed the
    estimates so far), its yaw within ``START_YAW_RAD`` of the start's."""
    return rule.settled and abs(wrap_pi(psi_rad - start_psi_rad)) < START_YAW_RAD


@dataclass(frozen=True)
class Approach:
    """The leg from where the vehicle was at ``t0_s`` to the start pose."""

    segment: Segment

    @classmethod
    def plan(cls, t0_s: float, pos_m: Vec3, psi_rad: float, start_m: Vec3,
             start_psi_rad: float, limits: Limits | None = None) -> Approach:
        """From ``pos_m``/``psi_rad`` (at rest) at ``t0_s`` to the start pose."""
        return cls(Segment(pos_m, start_m, t0_s, approach_limits() if limits is None else limits,
                           psi_rad, start_psi_rad))

    @property
    def t0_s(self) -> float:
        """When the approach began (the vehicle's clock)."""
        return self.segment.t0_s

    @property
    def duration_s(self) -> float:
        """How long the reference takes to arrive."""
        return self.segment.duration_s

    def reference(self, t_s: float) -> tuple[Vec3, Vec3, Vec3, float]:
        """(position, velocity, acceleration, yaw) of the reference at ``t_s``."""
        p, v, a = self.segment.sample(t_s)
        return p, v, a, self.segment.psi_at(t_s)

    def arrived(self, t_s: float) -> bool:
        """The reference is at the start pose (position and yaw)."""
        return self.segment.done(t_s)

    def settled(self, rule: SettleRule, t_s: float, pos_m: Vec3, vel_m_s: Vec3) -> bool:
        """The estimate at ``t_s`` settles the approach: ``rule`` holds at the start pose,
        its clock started no earlier than the reference's arrival."""
        if not self.arrived(t_s):
            rule.reset()
            return False
        return rule.update(t_s, pos_m, vel_m_s, self.segment.end_m)

    def timed_out(self, t_s: float) -> bool:
        """Not settled ``SETTLE_TIMEOUT_S`` after the reference arrived."""
        return t_s - self.t0_s > self.duration_s + SETTLE_TIMEOUT_S

    def describe(self) -> str:
        """One line: from where to where, how far, how long."""
        s = self.segment
        return (f"from {_pose(s.start_m, s.psi_start_rad)} to the start pose "
                f"{_pose(s.end_m, s.psi_end_rad)}: {s.length_m:.2f} m, reference "
                f"{s.duration_s:.1f} s")


def _pose(pos_m: Vec3, psi_rad: float) -> str:
    return f"({pos_m[0]:.2f}, {pos_m[1]:.2f}, {pos_m[2]:.2f}) m yaw {math.degrees(psi_rad):.1f} deg"


def approach_metrics(approach: Approach | None, from_pos_m: Vec3, from_psi_rad: float,
                     duration_s: float, t0_pos_m: Vec3, t0_vel_m_s: Vec3, start_m: Vec3,
                     rule: SettleRule) -> dict[str, Any]:
    """``metrics.json``'s ``approach``: flown or not, where it started (the first armed
    estimate), how long it took (simulated s, to the mission's t = 0), and how far from the
    start pose and how fast the estimate at the mission's t = 0 (``t0_*``) was."""
    return {
        "flown": approach is not None,
        "from_pos_m": list(from_pos_m),
        "from_psi_deg": math.degrees(from_psi_rad),
        "distance_m": 0.0 if approach is None else approach.segment.length_m,
        "reference_s": 0.0 if approach is None else approach.duration_s,
        "duration_s": duration_s,
        "settle_rule": {"pos_m": rule.pos_m, "vel_m_s": rule.vel_m_s, "hold_s": rule.hold_s},
        "start_error_m": math.dist(t0_pos_m, start_m),
        "start_speed_m_s": math.sqrt(sum(v * v for v in t0_vel_m_s)),
    }
