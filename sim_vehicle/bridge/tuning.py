"""The numbers in the shipped stack parameter files, derived from the vehicle parameters.

``sim_vehicle/data/px4/qfsitl_plus.params`` and ``sim_vehicle/data/ardupilot/
qfsitl_plus.parm`` are data; this module is how their values follow from
``sim_vehicle/data/quadrotor.yaml`` (via ``sim_vehicle.params.load_params``), and the tests
check that the files agree with it (one source of truth: change the vehicle, re-derive).

- **Thrust model**: Ω = c Ω_max (linear in the command), thrust b Ω² (quadratic), so
  thrust ∝ c²: PX4 ``THR_MDL_FAC`` 1 (rel_thrust = f·u² + (1−f)·u, ``motor_params.yaml``),
  ArduPilot ``MOT_THST_EXPO`` 1 with ``MOT_SPIN_MIN`` 0, ``MOT_SPIN_MAX`` 1 and voltage
  scaling off (``thrust_to_actuator = spin_min + (spin_max − spin_min)·curve⁻¹(thrust)``,
  ``AP_Motors_Thrust_Linearization.cpp``): the stacks' thrust-to-output maps are then
  exactly the inverse of the physics.
- **Hover thrust** in thrust space (both stacks' hover parameters are normalized thrust,
  not output): m g / (4 b Ω_max²). Table I: 0.5·9.81 / (4·7.2e-5·300²) = 0.189; the hover
  command is its square root, Ω_hover / Ω_max = 130.5 / 300 = 0.435.
- **Yaw moment ratio** (PX4 ``CA_ROTORn_KM``, torque = KM × thrust): d / b = 0.153 m.
- **Rate gains**: the stacks' rate loops output a normalized torque; the angular
  acceleration that one unit of it produces (``*_authority_rad_s2``) follows from the
  geometry, the maximum rotor thrust b Ω_max², the allocation's normalization (PX4:
  ``ControlAllocationPseudoInverse::updateControlAllocationMatrixScale``; ArduPilot:
  ``AP_MotorsMatrix::normalise_rpy_factors``, factors ±0.5) and Table I's inertias. The P gain
  is chosen for a rate-loop crossover ω_c = P × authority (``RATE_CROSSOVER_RAD_S``); I and
  D keep the ratio to P of each stack's defaults (PX4 ``mc_rate_control_params.yaml``:
  P 0.15 / I 0.2 / D 0.003 roll-pitch, 0.2 / 0.1 yaw; ArduPilot
  ``AC_AttitudeControl_Multi.h``: 0.135 / 0.135 / 0.0036, yaw 0.18 / 0.018).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim_vehicle.bridge.geometry import AP_PLUSREV, PX4_PLUS_QFSITL, RotorGeometry
from sim_vehicle.params import VehicleParams

#: Rate-loop crossover targets [rad/s]: roll/pitch, yaw. Well inside the motor lag
#: (1/τ = 200 rad/s) and the stacks' loop rates; about 4× the attitude loops' P (6.5, 4.5).
RATE_CROSSOVER_RAD_S: tuple[float, float] = (25.0, 5.0)

# the stacks' default rate gains (P, I, D), sources in the module docstring
PX4_DEFAULT_RP = (0.15, 0.2, 0.003)
PX4_DEFAULT_YAW = (0.2, 0.1, 0.0)
AP_DEFAULT_RP = (0.135, 0.135, 0.0036)
AP_DEFAULT_YAW = (0.18, 0.018, 0.0)


def max_rotor_thrust_n(p: VehicleParams) -> float:
    """Thrust of one rotor at Ω_max [N]: b Ω_max²."""
    return p.thrust_factor_n_s2 * p.omega_max_rad_s**2


def hover_thrust(p: VehicleParams) -> float:
    """Normalized collective thrust that hovers: m g / (4 b Ω_max²).

    PX4 ``MPC_THR_HOVER`` and ArduPilot ``MOT_THST_HOVER``."""
    return p.mass_kg * p.gravity_m_s2 / (4.0 * max_rotor_thrust_n(p))


def hover_command(p: VehicleParams) -> float:
    """Rotor command (output 0..1) that hovers: Ω_hover / Ω_max = sqrt(hover_thrust)."""
    return p.hover_omega_rad_s / p.omega_max_rad_s


def moment_ratio_m(p: VehicleParams) -> float:
    """Rotor drag torque per thrust [m]: d / b (PX4 CA_ROTORn_KM magnitude)."""
    return p.drag_factor_n_m_s2 / p.thrust_factor_n_s2


def _inertia(p: VehicleParams) -> np.ndarray:
    return np.array([p.ixx_kg_m2, p.iyy_kg_m2, p.izz_kg_m2])


def _torque_rows(geom: RotorGeometry, km_m: float) -> np.ndarray:
    """3 x n: body FRD torque per unit rotor thrust [N m / N]."""
    rows = np.zeros((3, len(geom)))
    for i, r in enumerate(geom.rotors):
        x, y = r.pos_frd_m
        rows[:, i] = (-y, x, r.spin * km_m)
    return rows


def px4_authority_rad_s2(p: VehicleParams, geom: RotorGeometry = PX4_PLUS_QFSITL
                         ) -> tuple[float, float, float]:
    """Angular acceleration [rad/s²] per unit of PX4's normalized roll, pitch, yaw torque.

    Effectiveness as ActuatorEffectivenessRotors (thrust coefficient 1, axis −z), its
    pseudo-inverse normalized as ControlAllocationPseudoInverse: roll and pitch columns by
    sqrt(|col|² / (nonzero/2)) (the larger of the two), yaw by its largest entry.
    """
    g = geom.scaled(p.arm_length_m)
    km = moment_ratio_m(p)
    eff = np.vstack([_torque_rows(g, km), np.zeros((2, len(g))), -np.ones((1, len(g)))])
    mix = np.linalg.pinv(eff)  # n x 6
    def rp_scale(col: np.ndarray) -> float:
        nz = int(np.sum(np.abs(col) > 1e-3))
        return math.sqrt(float(col @ col) / (nz / 2.0)) if nz else 1.0
    s_rp = max(rp_scale(mix[:, 0]), rp_scale(mix[:, 1]))
    scale = (s_rp, s_rp, float(np.max(mix[:, 2])))
    t_max = max_rotor_thrust_n(p)
    out = []
    for axis in range(3):
        thrust = mix[:, axis] / scale[axis] * t_max  # N per rotor for one unit of command
        out.append(float(_torque_rows(g, km)[axis] @ thrust) / float(_inertia(p)[axis]))
    return (out[0], out[1], out[2])


def ardupilot_authority_rad_s2(p: VehicleParams, geom: RotorGeometry = AP_PLUSREV
                               ) -> tuple[float, float, float]:
    """Angular acceleration [rad/s²] per unit of ArduPilot's roll, pitch, yaw thrust.

    Factors as AP_MotorsMatrix: roll cos(angle + 90°), pitch cos(angle), yaw ±1, each axis
    normalized to a largest magnitude of 0.5; thrust per motor = factor × b Ω_max².
    """
    g = geom.scaled(p.arm_length_m)
    km = moment_ratio_m(p)
    roll = np.array([-math.sin(r.bearing_rad) for r in g.rotors])  # cos(a + 90°)
    pitch = np.array([math.cos(r.bearing_rad) for r in g.rotors])
    yaw = np.array([float(r.spin) for r in g.rotors])
    t_max = max_rotor_thrust_n(p)
    rows = _torque_rows(g, km)
    out = []
    for axis, fac in enumerate((roll, pitch, yaw)):
        fac = 0.5 * fac / float(np.max(np.abs(fac)))
        out.append(float(rows[axis] @ (fac * t_max)) / float(_inertia(p)[axis]))
    return (out[0], out[1], out[2])


@dataclass(frozen=True)
class RateGains:
    """P, I, D of one rate axis (the stack's normalized units)."""

    p: float
    i: float
    d: float


def _gains(authority: float, crossover: float, defaults: tuple[float, float, float]
           ) -> RateGains:
    kp = crossover / authority
    return RateGains(kp, kp * defaults[1] / defaults[0], kp * defaults[2] / defaults[0])


def px4_rate_gains(p: VehicleParams) -> dict[str, RateGains]:
    """MC_{ROLL,PITCH,YAW}RATE_{P,I,D} for the vehicle (see the module docstring)."""
    a = px4_authority_rad_s2(p)
    rp, yw = RATE_CROSSOVER_RAD_S
    return {"ROLL": _gains(a[0], rp, PX4_DEFAULT_RP), "PITCH": _gains(a[1], rp, PX4_DEFAULT_RP),
            "YAW": _gains(a[2], yw, PX4_DEFAULT_YAW)}


def ardupilot_rate_gains(p: VehicleParams) -> dict[str, RateGains]:
    """ATC_RAT_{RLL,PIT,YAW}_{P,I,D} for the vehicle (see the module docstring)."""
    a = ardupilot_authority_rad_s2(p)
    rp, yw = RATE_CROSSOVER_RAD_S
    return {"RLL": _gains(a[0], rp, AP_DEFAULT_RP), "PIT": _gains(a[1], rp, AP_DEFAULT_RP),
            "YAW": _gains(a[2], yw, AP_DEFAULT_YAW)}


def px4_expected_params(p: VehicleParams) -> dict[str, float]:
    """The values ``qfsitl_plus.params`` must hold for the vehicle ``p``."""
    g = PX4_PLUS_QFSITL.scaled(p.arm_length_m)
    km = moment_ratio_m(p)
    out: dict[str, float] = {"CA_ROTOR_COUNT": 4, "THR_MDL_FAC": 1.0,
                             "MPC_THR_HOVER": hover_thrust(p)}
    for i, r in enumerate(g.rotors):
        out[f"CA_ROTOR{i}_PX"] = r.pos_frd_m[0]
        out[f"CA_ROTOR{i}_PY"] = r.pos_frd_m[1]
        out[f"CA_ROTOR{i}_KM"] = r.spin * km
        out[f"PWM_MAIN_FUNC{i + 1}"] = 101 + i
    short = {"ROLL": "ROLLRATE", "PITCH": "PITCHRATE", "YAW": "YAWRATE"}
    for axis, gains in px4_rate_gains(p).items():
        out[f"MC_{short[axis]}_P"] = gains.p
        out[f"MC_{short[axis]}_I"] = gains.i
        out[f"MC_{short[axis]}_D"] = gains.d
    return out


def ardupilot_expected_params(p: VehicleParams) -> dict[str, float]:
    """The values ``qfsitl_plus.parm`` must hold for the vehicle ``p``."""
    out: dict[str, float] = {"FRAME_CLASS": 1, "FRAME_TYPE": 6, "MOT_THST_EXPO": 1.0,
                             "MOT_THST_HOVER": hover_thrust(p), "MOT_SPIN_MIN": 0.0,
                             "MOT_SPIN_ARM": 0.0, "MOT_SPIN_MAX": 1.0}
    for axis, gains in ardupilot_rate_gains(p).items():
        out[f"ATC_RAT_{axis}_P"] = gains.p
        out[f"ATC_RAT_{axis}_I"] = gains.i
        out[f"ATC_RAT_{axis}_D"] = gains.d
    return out
