"""Tolerances of the vehicle's own flights (AUTO.TAKEOFF, AUTO.LOITER, go to, AUTO.RTL), derived
once for the in-process tests (tests/test_navigator.py) and the ground-station clients
(tests/test_sitl_mavsdk.py, tests/test_sitl_mavproxy.py).

The onboard loops use the vehicle's nominal parameters, so the feedforward linearization is
exact and the trajectory (trapezoidal speed, with its acceleration fed forward) is tracked
without a steady error: what is left at rest is the sensor noise through the position loop.
The loop's complementary sensitivity passes less than the measurement's own deviation
(position σ_p = 2 mm, ``schema.Sensors``), so a hold point is held within 3σ_p. A go-to
target travels as lat/lon in degE7 (int32): half a unit is 5.6 mm north (3.8 mm east at
Zurich), added to the tolerance of a go-to; GLOBAL_POSITION_INT reports the same degE7 and
millimetres, added once more where a client reads the position from it. "Settled" is 3 s
after the reference arrived: the position loop (0.27 Hz, ζ 0.86) leaves e^(-ζ ω_n 3 s) < 1 %
of a transient.

Under way, the acceleration steps of the trapezoid reach the vehicle late by the attitude
loop's lag 2ζ_a/ω_a (75 ms at 4.24 Hz, ζ_a 1): a velocity deficit a·2ζ_a/ω_a that the position
loop takes back, the position error staying below a·2ζ_a/(ω_a·ω_p) (13 cm at 3 m/s²,
ω_p = 1.70 rad/s) on any axis. Speeds: the reference never exceeds its limits; the vehicle
follows it within 5 %.
"""

from __future__ import annotations

import math

from qfsitl.mission.schema import AttitudeLoop, PositionLoop, Sensors

SIGMA_P_M = Sensors().position_std_m
HOLD_TOL_M = 3.0 * SIGMA_P_M
DEG_E7_M = 0.5e-7 * math.pi / 180.0 * 6_371_000.0  # half a degE7 of latitude, m
GOTO_TOL_M = HOLD_TOL_M + DEG_E7_M
REPORTED_TOL_M = DEG_E7_M + 0.0005  # GLOBAL_POSITION_INT: degE7 and mm
SETTLE_S = 3.0
SPEED_TOL = 0.05
_ATT, _POS = AttitudeLoop(), PositionLoop()
ATTITUDE_LAG_S = 2.0 * _ATT.damping / _ATT.natural_frequency_rad_s


def transient_tol_m(acc_m_s2: float) -> float:
    """Bound of the position error while the reference accelerates at ``acc_m_s2``."""
    return acc_m_s2 * ATTITUDE_LAG_S / _POS.natural_frequency_rad_s


def stop_overshoot_m(v0_m_s: float) -> float:
    """How far past a point the position loop (the design's ω_n, ζ) carries a vehicle that
    is under way at ``v0_m_s`` when the reference stops there at once (a Hold, a fence's
    action): the peak of v0/ω_d·e^(-ζω_n t)·sin(ω_d t)."""
    wn, z = _POS.natural_frequency_rad_s, _POS.damping
    wd = wn * math.sqrt(1.0 - z * z)
    t = math.atan2(wd, z * wn) / wd
    return v0_m_s / wd * math.exp(-z * wn * t) * math.sin(wd * t)


def stop_residual_m(v0_m_s: float, t_s: float) -> float:
    """Bound of what is left, ``t_s`` after such a stop, of the motion ``stop_overshoot_m``
    describes: its envelope v0/ω_d·e^(-ζω_n t)."""
    wn, z = _POS.natural_frequency_rad_s, _POS.damping
    return v0_m_s / (wn * math.sqrt(1.0 - z * z)) * math.exp(-z * wn * t_s)
