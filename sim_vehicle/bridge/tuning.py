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
- **ArduCopter's output resolution** (``ardupilot_pwm_step_thrust_fraction``): its motor
  output is an integer µs, ``AP_MotorsMulticopter::output_to_pwm`` = ``MOT_PWM_MIN +
  (MOT_PWM_MAX − MOT_PWM_MIN)·actuator`` converted to ``int16_t`` (truncated). With thrust
  ∝ c² one step of one motor at hover changes the collective thrust by 2 / (4 c_h N)
  (N = MOT_PWM_MAX − MOT_PWM_MIN steps, c_h = 0.435 the hover output); under the paper's PD
  on z (kp = ωn² of the position design) that moves the equilibrium by g·2/(4 c_h N)/kp.
  With the stock 1000–2000 µs (N = 1000): 1.15e-3 of the thrust, 3.9 mm per motor step and
  a 15.7 mm band when all four sit on one step; the truncation alone (half a step low on
  average) is −0.23 % of the thrust, 7.8 mm of sag under the PD. Fig. 3 judges 0.5 m steps
  to 3 % (15 mm) and Fig. 5 the PID's offset to 1 mm, so ``MOT_PWM_MAX`` is the largest the
  ``int16_t`` holds (32767: N = 31767, 0.12 mm per motor step, a 0.5 mm band), and the
  bridge reads a PWM as the middle of the actuator interval that truncates to it
  (``ardupilot_json.pwm_to_command``), which removes the half-step bias.
- **PX4's GPS delay**: ``VehicleGPSPosition`` dates every GPS sample without its own
  ``timestamp_sample`` ``SENS_GPS0_DELAY`` (110 ms by default) before its arrival, and EKF2
  fuses it against its state of that time. The bridge's HIL_GPS is the state at the
  HIL_SENSOR it goes out with (lockstep: arrival = sample time), so the delay is 0; at
  110 ms EKF2 fused every fix against its state 110 ms before the fix (0.03 m off at
  0.3 m/s).
- **PX4's estimator period**: EKF2 publishes ``vehicle_local_position`` (the companion's
  LOCAL_POSITION_NED) only when its filter updates (``EKF2.cpp``: ``PublishLocalPosition``
  inside ``if (_ekf.update())``; the attitude, from the output predictor, goes out every IMU
  sample), every ``EKF2_PREDICT_US`` (10 ms by default) taken as a whole number of IMU
  samples: 8 ms with the bridge's 4 ms HIL_SENSOR (measured in PX4's log), so the companion
  answered at 125 Hz of the paper's 250. ``EKF2_PREDICT_US`` = one HIL_SENSOR period
  (``px4_hil.PX4_IMU_RATE_HZ``): an estimate, and an answer, every PX4 tick; with it
  ``IMU_INTEG_RATE`` and ``IMU_GYRO_RATEMAX`` = the HIL_SENSOR rate, so that PX4 answers
  every HIL_SENSOR at all (``sim_vehicle.bridge.rates.px4_rate_params`` says why).
- **Hover thrust** in thrust space (both stacks' hover parameters are normalized thrust,
  not output): m g / (4 b Ω_max²). Table I: 0.5·9.81 / (4·7.2e-5·300²) = 0.189; the hover
  command is its square root, Ω_hover / Ω_max = 130.5 / 300 = 0.435.
- **Yaw moment ratio** (PX4 ``CA_ROTORn_KM``, torque = KM × thrust): d / b = 0.153 m.
- **The paper's attitude loop in each stack** (``AttitudeDesign``, §V: ωn = 4.24 Hz, ζ = 1).
  The paper's law, linearized (σ = θ/4, σ̇ = ω/4, J ω̇ = u, u = −Kp σ − Kd σ̇), is
  θ̈ = −ωn² θ − 2ζωn θ̇ per axis. Both stacks close attitude as a cascade: an angle P loop
  (rate setpoint ω° = K_att·θ_err, rad/s per rad) around a rate loop whose output is a
  normalized torque (one unit gives ``*_authority_rad_s2`` of angular acceleration). With a
  P-only rate loop of gain K_rate: θ̈ = A K_rate (K_att θ_err − θ̇), i.e. exactly the paper's
  loop for A K_rate = 2ζωn and K_att = ωn / (2ζ) (= Kp / Kd of the paper's gains: the 1/4 of
  the MRPs cancels in the ratio). No integral, no derivative, no feedforward: the paper's PD
  has none (PX4 ``MC_*RATE_I/D/FF`` 0; ArduCopter ``ATC_RAT_*_D/FF`` 0 and an I whose zero
  sits at ωn/100, because ArduCopter does not arm with I = 0: ``ardupilot_integral_zero_rad_s``).
- **Shaping and limits that are not the paper's, off**, each named in the stack's source:
  PX4 (``mc_att_control``: ``AttitudeControl::propagateReferenceModel`` smooths the setpoint
  by a critically damped model at ``MC_REF_W_N`` (50 rad/s) — set far above every setpoint
  rate so the reference equals the setpoint after one step; ``MC_YAW_WEIGHT`` 1 (no
  tilt-before-yaw priority); ``MC_*RATE_MAX`` at their maximum; ``mc_rate_control``:
  ``MC_YAW_TQ_CUTOFF`` 0 (the 2 Hz yaw torque low-pass off); ``sensors``:
  ``IMU_GYRO_CUTOFF`` 0 (the 40 Hz gyro low-pass on the controllers' rates off).
  ArduCopter (``AC_AttitudeControl::input_quaternion``: ``ATC_RATE_FF_ENAB`` 0 puts the
  setpoint straight into the target, no command model; ``ATC_ACCEL_{R,P,Y}_MAX`` 0: no
  acceleration limit and a linear angle P instead of the square-root controller
  (``update_ang_vel_target_from_att_error``); ``ATC_RATE_{R,P,Y}_MAX`` 0: no rate limit;
  ``AC_PID`` filters ``ATC_RAT_*_FLTT/FLTE/FLTD`` 0 (0 Hz = pass-through,
  ``calc_lowpass_alpha_dt``; yaw's error filter is 2.5 Hz by default);
  ``INS_GYRO_FILTER`` 0 (20 Hz gyro low-pass off, ``DigitalBiquadFilter``: 0 = pass-thru);
  SITL's gyro drift ``SIM_DRIFT_SPEED`` 0 (``AP_InertialSensor_SITL::gyro_drift``: 0.05°/s
  per minute on every axis by default; the paper's sensors have white noise only)).
- **ArduCopter's sensor delays** (as PX4's GPS delay above): EKF3 fuses each measurement
  against its state of the time the measurement is *assumed* to be from, and SITL's sensors
  (fed by the bridge's state) have their own lags, which ArduCopter's defaults do not
  assume. The barometer: ``EK3_HGT_DELAY`` is 60 ms by default (``AP_NavEKF3.cpp``), but
  SITL's baro has ``SIM_BARO_DELAY`` 0 and samples every 10 ms (``AP_Baro_SITL::_timer``,
  "100Hz"), a mean age of half that: ``EK3_HGT_DELAY`` 5 ms. Fused 60 ms late, a climb
  left the height estimate above the vehicle (61–63 mm after Fig. 3's 5 m z step; 15–21 mm
  with the delays matched). The GPS: SITL delays every
  fix by ``SIM_GPS1_LAG_MS`` (100 ms, ``SIM_GPS.cpp``), while ``AP_GPS::get_lag`` takes the
  driver's figure when ``GPS1_DELAY_MS`` is 0: SITL's u-blox reports an M8
  (``SIM_GPS_UBLOX.cpp``, ``globalFlags`` 4), 120 ms (``AP_GPS_UBLOX::get_lag``). So
  ``GPS1_DELAY_MS`` is SITL's 100 ms.
- **ArduCopter's accelerometer calibration**: SITL's parameter defaults (``SIM_JSON.cpp``
  ``sim_defaults``, ``copter.parm``) state a calibration of offset 0.001 m/s² and scale 1.001
  on every axis (``INS_ACCOFFS_*``, ``INS_ACCSCAL_*``, "so INS is recognised as being
  calibrated"), which ``AP_InertialSensor_Backend::_rotate_and_correct_accel`` applies as
  (raw − offset)·scale to a simulated accelerometer that has neither: the specific force it
  sees is 0.1 % + 1 mm/s² high. EKF3 learns the hover value of that as a body-z bias
  (``XKF2.AZ`` −0.01), which is wrong at another thrust: at 55° of tilt it leaves 4 mm/s² of
  vertical acceleration. SITL's own accelerometer model takes ``SIM_ACC1_SCAL`` (divides)
  and ``SIM_ACC1_BIAS`` (adds, ``AP_InertialSensor_SITL::generate_accel``): set to the
  calibration's scale and offset, the calibrated reading is the bridge's specific force
  exactly (``ardupilot_calibrated_accel``; ``XKF2.AZ`` 0). The GPS is left at SITL's 5 Hz,
  although its lagged fix is the mean of two fixes 200 ms apart (``SIM_GPS::
  interpolate_data``; 0.07 m/s RMS off in Fig. 3's 5 m steps): at ``SIM_GPS1_HZ`` 10 (the
  lag one period, the fix exact) Fig. 2's flight without the yaw compensator ended in an
  EKF3 emergency yaw reset (docs/flight-stacks.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim_vehicle.bridge.geometry import AP_PLUSREV, PX4_PLUS_QFSITL, RotorGeometry
from sim_vehicle.bridge.rates import (  # re-exported: the rates' one place is rates.py
    ARDUPILOT_LOOP_RATE_HZ as ARDUPILOT_LOOP_RATE_HZ,
)
from sim_vehicle.bridge.rates import px4_rate_params
from sim_vehicle.params import VehicleParams

#: PX4 ``MC_REF_W_N`` [rad/s]: the reference model's ω_n·T ≥ 20 for every setpoint period
#: T ≥ 2 ms (≤ 500 Hz): after one setpoint period (1 + ω_n T) e^(−ω_n T) < 1e-7 of a step is
#: left, so the reference is the setpoint (exact ZOH discretisation, stable for any ω_n T).
PX4_REF_MODEL_PASS_THROUGH_RAD_S = 1.0e4
#: ArduCopter's rate PI zero as a fraction of ωn (``ardupilot_integral_zero_rad_s``).
ARDUPILOT_RATE_I_ZERO_FRACTION = 0.01
#: PX4 ``MC_*RATE_MAX`` [deg/s]: the largest the parameters allow (mc_att_control_params.yaml).
PX4_RATE_MAX_DEG_S = 1800.0
#: ArduCopter ``MOT_PWM_MIN`` [µs]: SITL's servo range starts at 1000 (0 = not driven).
ARDUPILOT_PWM_MIN_US = 1000
#: ArduCopter ``MOT_PWM_MAX`` [µs]: the largest ``output_to_pwm``'s ``int16_t`` holds
#: (see the module docstring, ArduCopter's output resolution).
ARDUPILOT_PWM_MAX_US = 32767
#: ArduCopter ``SERIALn_PROTOCOL`` of SITL's serial ports nobody connects to: SERIAL2 (TCP
#: 5763 + 10·N), None (-1), so its GCS channel does not poll an idle listener every loop.
#: SERIAL0 (the companion) and SERIAL1 (a ground station) keep MAVLink.
ARDUPILOT_UNUSED_SERIAL_PROTOCOLS: dict[str, float] = {"SERIAL2_PROTOCOL": -1}
#: PX4 ``SENS_GPS0_DELAY`` [ms]: the bridge's HIL_GPS is the state of its own time.
PX4_GPS_DELAY_MS = 0
#: ArduCopter ``EK3_HGT_DELAY`` [ms]: SITL's baro (``SIM_BARO_DELAY`` 0) sampled every
#: ``ARDUPILOT_SITL_BARO_PERIOD_MS``, half a period old on average (module docstring).
ARDUPILOT_SITL_BARO_PERIOD_MS = 10
ARDUPILOT_HGT_DELAY_MS = ARDUPILOT_SITL_BARO_PERIOD_MS / 2
#: ArduCopter ``GPS1_DELAY_MS`` [ms]: SITL's GPS lag, ``SIM_GPS1_LAG_MS`` (its default; the
#: u-blox driver would assume 120 ms, module docstring).
ARDUPILOT_SITL_GPS_LAG_MS = 100
#: ArduCopter's accelerometer calibration in SITL (``INS_ACCOFFS_*`` [m/s²], ``INS_ACCSCAL_*``
#: on every axis: ``SIM_JSON.cpp`` ``sim_defaults`` and ``copter.parm``), which the shipped
#: file states again and SITL's accelerometer model inverts (``SIM_ACC1_BIAS_*``,
#: ``SIM_ACC1_SCAL_*``; module docstring).
ARDUPILOT_INS_ACC_OFFSET_M_S2 = 0.001
ARDUPILOT_INS_ACC_SCALE = 1.001




@dataclass(frozen=True)
class AttitudeDesign:
    """The attitude loop to realise in a stack: natural frequency [Hz] and damping ratio
    (the mission's ``controller.attitude``; the paper's §V: 4.24 Hz, 1)."""

    natural_frequency_hz: float
    damping: float

    @property
    def omega_n_rad_s(self) -> float:
        """ωn [rad/s]."""
        return 2.0 * math.pi * self.natural_frequency_hz

    @property
    def angle_p(self) -> float:
        """The cascade's angle gain K_att = ωn / (2ζ) [rad/s per rad] (every axis)."""
        return self.omega_n_rad_s / (2.0 * self.damping)

    @property
    def rate_bandwidth_rad_s(self) -> float:
        """The rate loop's A·K_rate = 2ζωn [1/s]: its crossover, the inverse time constant of
        the rate response."""
        return 2.0 * self.damping * self.omega_n_rad_s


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


def ardupilot_pwm_step_thrust_fraction(p: VehicleParams,
                                       pwm_min_us: int = ARDUPILOT_PWM_MIN_US,
                                       pwm_max_us: int = ARDUPILOT_PWM_MAX_US) -> float:
    """Relative change of the collective thrust at hover when one motor's PWM moves by one
    µs: 2 / (4 c_h N), c_h = ``hover_command``, N = ``pwm_max_us − pwm_min_us``.

    Thrust b (c Ω_max)² per rotor: one step Δc = 1/N changes that rotor's thrust by 2 Δc / c_h
    (relative), the collective (four rotors at hover) by a quarter of it."""
    return 2.0 / (4.0 * hover_command(p) * (pwm_max_us - pwm_min_us))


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


def _rate_gains(authority: tuple[float, float, float], design: AttitudeDesign,
                integral_zero_rad_s: float = 0.0) -> tuple[RateGains, RateGains, RateGains]:
    """Rate gains K_rate = 2ζωn / authority per axis (roll, pitch, yaw); I = K_rate ×
    ``integral_zero_rad_s`` (the PI's zero), none by default."""
    k = design.rate_bandwidth_rad_s
    return tuple(RateGains(k / a, k / a * integral_zero_rad_s, 0.0)  # type: ignore[return-value]
                 for a in authority)


def ardupilot_integral_zero_rad_s(design: AttitudeDesign) -> float:
    """The zero of ArduCopter's rate PI [rad/s]: ``ARDUPILOT_RATE_I_ZERO_FRACTION`` × ωn.

    ArduCopter refuses to arm with a rate I of 0 and no FF (``AC_AttitudeControl::
    pre_arm_checks``: "ATC_RAT_RLL_I must be > 0"). A PI zero at ω_i adds at most
    atan(ω_i/ω) of phase lag above it: 0.6° at the loop's ωn for ω_i = ωn/100, and its slow
    pole-zero pair leaves a step response within ω_i/(2ζωn) of the PD's."""
    return ARDUPILOT_RATE_I_ZERO_FRACTION * design.omega_n_rad_s


def px4_rate_gains(p: VehicleParams, design: AttitudeDesign) -> dict[str, RateGains]:
    """MC_{ROLL,PITCH,YAW}RATE_{P,I,D} for the vehicle (see the module docstring)."""
    r, q, y = _rate_gains(px4_authority_rad_s2(p), design)
    return {"ROLL": r, "PITCH": q, "YAW": y}


def ardupilot_rate_gains(p: VehicleParams, design: AttitudeDesign) -> dict[str, RateGains]:
    """ATC_RAT_{RLL,PIT,YAW}_{P,I,D} for the vehicle (see the module docstring)."""
    r, q, y = _rate_gains(ardupilot_authority_rad_s2(p), design,
                          ardupilot_integral_zero_rad_s(design))
    return {"RLL": r, "PIT": q, "YAW": y}


def px4_expected_params(p: VehicleParams, design: AttitudeDesign) -> dict[str, float]:
    """The values ``qfsitl_plus.params`` must hold for the vehicle ``p`` flying ``design``."""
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
    for axis, gains in px4_rate_gains(p, design).items():
        out[f"MC_{axis}_P"] = design.angle_p
        out[f"MC_{short[axis]}_P"] = gains.p
        out[f"MC_{short[axis]}_I"] = gains.i
        out[f"MC_{short[axis]}_D"] = gains.d
        out[f"MC_{short[axis]}_FF"] = 0.0
        out[f"MC_{short[axis]}_K"] = 1.0
        out[f"MC_{short[axis]}_MAX"] = PX4_RATE_MAX_DEG_S
    out.update({"MC_YAW_WEIGHT": 1.0, "MC_REF_W_N": PX4_REF_MODEL_PASS_THROUGH_RAD_S,
                "MC_REF_FF": 0.0, "MC_YAW_TQ_CUTOFF": 0.0, "IMU_GYRO_CUTOFF": 0.0,
                "SENS_GPS0_DELAY": PX4_GPS_DELAY_MS})
    out.update(px4_rate_params())
    return out


def ardupilot_expected_params(p: VehicleParams, design: AttitudeDesign) -> dict[str, float]:
    """The values ``qfsitl_plus.parm`` must hold for the vehicle ``p`` flying ``design``."""
    out: dict[str, float] = {"FRAME_CLASS": 1, "FRAME_TYPE": 6, "MOT_THST_EXPO": 1.0,
                             "MOT_THST_HOVER": hover_thrust(p), "MOT_SPIN_MIN": 0.0,
                             "MOT_SPIN_ARM": 0.0, "MOT_SPIN_MAX": 1.0,
                             "MOT_PWM_MIN": ARDUPILOT_PWM_MIN_US,
                             "MOT_PWM_MAX": ARDUPILOT_PWM_MAX_US}
    for axis, gains in ardupilot_rate_gains(p, design).items():
        out[f"ATC_ANG_{axis}_P"] = design.angle_p
        out[f"ATC_RAT_{axis}_P"] = gains.p
        out[f"ATC_RAT_{axis}_I"] = gains.i
        out[f"ATC_RAT_{axis}_D"] = gains.d
        out[f"ATC_RAT_{axis}_FF"] = 0.0
        for f in ("FLTT", "FLTE", "FLTD"):
            out[f"ATC_RAT_{axis}_{f}"] = 0.0
    for a in ("R", "P", "Y"):
        out[f"ATC_ACCEL_{a}_MAX"] = 0.0
        out[f"ATC_RATE_{a}_MAX"] = 0.0
    out.update({"ATC_RATE_FF_ENAB": 0.0, "INS_GYRO_FILTER": 0.0, "SIM_DRIFT_SPEED": 0.0})
    out.update({"EK3_HGT_DELAY": ARDUPILOT_HGT_DELAY_MS, "SIM_BARO_DELAY": 0.0,
                "GPS1_DELAY_MS": ARDUPILOT_SITL_GPS_LAG_MS,
                "SIM_GPS1_LAG_MS": ARDUPILOT_SITL_GPS_LAG_MS})
    for a in ("X", "Y", "Z"):
        out.update({f"INS_ACCOFFS_{a}": ARDUPILOT_INS_ACC_OFFSET_M_S2,
                    f"INS_ACCSCAL_{a}": ARDUPILOT_INS_ACC_SCALE,
                    f"SIM_ACC1_BIAS_{a}": ARDUPILOT_INS_ACC_OFFSET_M_S2,
                    f"SIM_ACC1_SCAL_{a}": ARDUPILOT_INS_ACC_SCALE})
    out.update(ARDUPILOT_UNUSED_SERIAL_PROTOCOLS)
    return out


def ardupilot_calibrated_accel(specific_force_m_s2: float, sim_bias_m_s2: float,
                               sim_scale: float,
                               ins_offset_m_s2: float = ARDUPILOT_INS_ACC_OFFSET_M_S2,
                               ins_scale: float = ARDUPILOT_INS_ACC_SCALE) -> float:
    """The accelerometer reading [m/s²] ArduCopter's EKF gets for one axis's specific force:
    SITL's model ``f / SIM_ACC1_SCAL + SIM_ACC1_BIAS`` (a scale of 0 is none,
    ``AP_InertialSensor_SITL::generate_accel``), then the calibration ``(raw − INS_ACCOFFS)
    · INS_ACCSCAL`` (``AP_InertialSensor_Backend::_rotate_and_correct_accel``); noise aside."""
    f = specific_force_m_s2
    raw = (f / sim_scale if sim_scale != 0 else f) + sim_bias_m_s2
    return (raw - ins_offset_m_s2) * ins_scale
