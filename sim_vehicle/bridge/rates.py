"""The loop rates of the flight stacks and of the bridge (Hz of simulated time), and what
follows from them; no imports beyond the standard library, so a launcher can read them
(``sim_vehicle.bridge.tuning``'s module docstring, PX4's estimator period, says why
``EKF2_PREDICT_US`` is one HIL_SENSOR period)."""

from __future__ import annotations

import math
from dataclasses import dataclass

#: HIL_SENSOR rate [Hz of simulated time]: PX4's IMU rate and its lockstep tick (one
#: physics advance per answered sensor message); ``px4_ekf_predict_us`` derives PX4's
#: estimator period from it (``sim_vehicle.bridge.px4_hil`` uses it).
PX4_IMU_RATE_HZ = 250.0
#: HIL_SENSOR rate of the ``paper`` profile [Hz of simulated time]: PX4's loop at
#: ArduCopter's ``ARDUPILOT_PAPER_LOOP_RATE_HZ``, each of the cascade's loops of lag half
#: the 250 Hz one's (``qfsitl.compose.paper.STACK_LOOPS``); it needs ``px4_rate_params``.
PX4_PAPER_IMU_RATE_HZ = 500.0
#: The ``paper`` profile's position sensor to PX4 [Hz of simulated time]: the bridge's
#: ODOMETRY (``PX4_VISION_POSITION_PARAMS``) at the paper's control rate, the rate at which
#: its own loop samples the same sensor (the missions' ``controller.rate_hz``, 250 Hz).
PX4_PAPER_POSITION_RATE_HZ = 250.0
#: ArduCopter's main loop [Hz]: ``SCHED_LOOP_RATE``, not set by the shipped file, so the
#: default ``SCHEDULER_DEFAULT_LOOP_RATE`` (AP_Scheduler.cpp: 400 for copters); its angle
#: and rate controllers run once per loop.
ARDUPILOT_LOOP_RATE_HZ = 400.0


def px4_ekf_predict_us(imu_rate_hz: float = PX4_IMU_RATE_HZ) -> int:
    """PX4 ``EKF2_PREDICT_US`` [µs]: one HIL_SENSOR period of the bridge (module docstring,
    PX4's estimator period)."""
    return round(1e6 / imu_rate_hz)


#: PX4's ``IMU_INTEG_RATE`` range [Hz]: ``VehicleIMU::ParametersUpdate`` constrains it to
#: 50..1000 (VehicleIMU.cpp), so PX4 answers every HIL_SENSOR up to 1000 Hz
#: (``px4_rate_params``).
PX4_IMU_INTEG_RATE_RANGE_HZ = (50.0, 1000.0)


#: PX4 parameters that make EKF2 estimate position and velocity from the paper's position
#: sensor, sent by the bridge as ODOMETRY (``px4_hil.odometry_ned``: external vision, the
#: way PX4 flies with a motion-capture system) instead of GPS, whose HIL_GPS velocity
#: simulator_mavlink always states as 0.25 m/s accurate (``s_variance_m_s``), against the
#: paper's 5 mm/s: EKF2 fuses horizontal and vertical position and velocity from it
#: (``EKF2_EV_CTRL`` bits 0-2; no yaw: the magnetometer keeps the heading), with its stated
#: variance (``EKF2_EV_NOISE_MD`` 0) floored at ``EKF2_EVP_NOISE`` / ``EKF2_EVV_NOISE``
#: (their minimum, 1 cm and 1 cm/s; ev_pos_control.cpp floors at 1 cm too), without delay,
#: as the height reference (``EKF2_HGT_REF`` 3); GPS and baro not fused (a GNSS position
#: would raise the vision variance to ``EKF2_GPS_P_NOISE``, ev_pos_control.cpp).
PX4_VISION_POSITION_PARAMS: dict[str, float] = {
    "EKF2_EV_CTRL": 7, "EKF2_EV_NOISE_MD": 0, "EKF2_EVP_NOISE": 0.01, "EKF2_EVV_NOISE": 0.01,
    "EKF2_EV_DELAY": 0, "EKF2_HGT_REF": 3, "EKF2_GPS_CTRL": 0, "EKF2_BARO_CTRL": 0,
}


#: ArduCopter's external navigation from the bridge [Hz of simulated time]
#: (``sim_vehicle.bridge.ardupilot_extnav``): as fast as EKF3 takes fixes, one per 20 ms
#: (``extNavIntervalMin_ms``: a fix stamped less than 20 ms after the one before is
#: dropped). The link's jitter correction (``JitterCorrection``: each stamp plus the least
#: receive lag of a window, re-taken every window) can move a stamp earlier by the receive
#: time's granularity when it re-takes that lag, and then one fix is dropped; at 40 Hz, where
#: none can be, EKF3 was 12.4-12.5 mm off the vehicle along Fig. 3's 5 m steps (two
#: flights) against 7.1-8.4 mm at 50 Hz (seven): a rare drop costs less than the lower rate.
ARDUPILOT_EXTNAV_RATE_HZ = 50.0
#: SITL's serial port the external navigation comes in on: SERIAL2, TCP 5763 + 10·N
#: (SERIAL0 is the companion's, SERIAL1 a ground station's).
ARDUPILOT_EXTNAV_SERIAL = 2
#: ArduCopter parameters that make EKF3 estimate position and velocity from the paper's
#: position sensor, sent by the bridge as ODOMETRY on SITL's SERIAL2
#: (``ardupilot_extnav``), instead of SITL's GPS, which EKF3 weights less the harder the
#: vehicle accelerates: SERIAL2 speaks MAVLink 2 (``SERIAL2_PROTOCOL`` 2) at a baud whose
#: transport time SITL reckons as 0 µs a byte (``UARTDriver::receive_time_constraint_us``
#: takes (10⁷ / baud) µs a byte, integer division, off each fix's stamp: 40 ms at the
#: default 57 600 baud, which put EKF3's estimate 0.22 m ahead of the vehicle on Fig. 3's
#: 5 m steps), the fixes are
#: MAVLink visual odometry (``VISO_TYPE`` 1) without delay (the bridge stamps each with
#: the simulated time of its state, and sends it before SITL's loop at that time),
#: with EKF3's floors as their noise (0.01 m; 0.05 m/s, ``VISO_VEL_M_NSE``'s least) — the
#: paper's sensor is 2 mm; EKF3's source 1 takes horizontal and vertical position and
#: velocity from it (``EK3_SRC1_*`` 6), the heading from the compass (1).
ARDUPILOT_EXTNAV_PARAMS: dict[str, float] = {
    f"SERIAL{ARDUPILOT_EXTNAV_SERIAL}_PROTOCOL": 2,
    f"SERIAL{ARDUPILOT_EXTNAV_SERIAL}_BAUD": 20_000_000, "VISO_TYPE": 1, "VISO_DELAY_MS": 0,
    "VISO_POS_M_NSE": 0.01, "VISO_VEL_M_NSE": 0.05, "EK3_SRC1_POSXY": 6, "EK3_SRC1_VELXY": 6,
    "EK3_SRC1_POSZ": 6, "EK3_SRC1_VELZ": 6, "EK3_SRC1_YAW": 1,
}


def px4_rate_params(imu_rate_hz: float = PX4_IMU_RATE_HZ,
                    position_rate_hz: float | None = None) -> dict[str, float]:
    """The PX4 parameters that follow the bridge's HIL_SENSOR rate ``imu_rate_hz`` [Hz], so
    that PX4 answers every HIL_SENSOR with a HIL_ACTUATOR_CONTROLS (the bridge's lockstep
    never times out) and its estimate and controllers run on every sample:

    - ``IMU_INTEG_RATE`` [Hz] = the HIL_SENSOR rate. ``simulator_mavlink``'s sender sends
      HIL_ACTUATOR_CONTROLS only after ``px4_lockstep_wait_for_components``
      (SimulatorMavlink.cpp, ``SimulatorMavlink::send``), and one of those components is
      the logger, which makes progress once per pass of its loop (logger.cpp,
      ``px4_lockstep_progress`` before ``px4_poll``) and passes once per ``ekf2_timestamps``
      (rcS: ``logger ... -p ekf2_timestamps``), which EKF2 publishes once per
      ``vehicle_imu``: one per ``IMU_INTEG_RATE`` integration interval of whole gyro samples
      (``VehicleIMU::UpdateIntegratorConfiguration``). PX4's simulator default
      (px4-rc.simulator: 250) at a 500 Hz HIL_SENSOR integrates 2 samples, and the sample
      between is not answered until the next one arrives: measured, 825 of 2403 HIL_SENSORs
      waited out the bridge's lockstep timeout; 0 with the logger off (``SDLOG_BACKEND``
      0) or with ``IMU_INTEG_RATE`` 500. EKF2 then also runs on every sample.
    - ``IMU_GYRO_RATEMAX`` [Hz] = the HIL_SENSOR rate: ``VehicleAngularVelocity::
      UpdateSampleRate`` publishes ``vehicle_angular_velocity`` (what ``mc_rate_control``
      → ``control_allocator`` → ``pwm_out_sim`` → ``actuator_outputs_sim`` run on) every
      round(rate / ``IMU_GYRO_RATEMAX``) samples: every sample (the SITL default, 800 from
      rc.mc_defaults, would skip samples above 1200 Hz).
    - ``EKF2_PREDICT_US`` [µs]: one HIL_SENSOR period (``px4_ekf_predict_us``).

    With ``position_rate_hz`` (the bridge's ODOMETRY), ``PX4_VISION_POSITION_PARAMS`` too.
    """
    hz = round(imu_rate_hz)
    out: dict[str, float] = {"EKF2_PREDICT_US": px4_ekf_predict_us(imu_rate_hz),
                             "IMU_INTEG_RATE": hz, "IMU_GYRO_RATEMAX": hz}
    if position_rate_hz is not None:
        out.update(PX4_VISION_POSITION_PARAMS)
    return out


def px4_gyro_samples_per_integration(integ_rate_hz: float, imu_rate_hz: float) -> int:
    """Gyro samples PX4 integrates into one ``vehicle_imu`` (so one EKF2 update, one
    ``ekf2_timestamps``, one logger pass) at ``IMU_INTEG_RATE`` ``integ_rate_hz`` and
    ``imu_rate_hz`` [Hz]: ``VehicleIMU::UpdateIntegratorConfiguration``,
    max(1, round(interval / gyro interval)), the rate constrained to
    ``PX4_IMU_INTEG_RATE_RANGE_HZ`` first (``ParametersUpdate``)."""
    lo, hi = PX4_IMU_INTEG_RATE_RANGE_HZ
    integ = min(max(integ_rate_hz, lo), hi)
    return max(1, round((1e6 / integ) / (1e6 / imu_rate_hz)))


def px4_gyro_samples_per_rate_loop(gyro_ratemax_hz: float, imu_rate_hz: float) -> int:
    """Gyro samples per ``vehicle_angular_velocity`` (one rate-controller pass, one
    actuator output) at ``IMU_GYRO_RATEMAX`` ``gyro_ratemax_hz`` and ``imu_rate_hz`` [Hz]:
    ``VehicleAngularVelocity::UpdateSampleRate``, round(configured / sample interval) (at
    least 1; 0 = every sample)."""
    if gyro_ratemax_hz <= 0:
        return 1
    return max(1, round((1e6 / gyro_ratemax_hz) / (1e6 / imu_rate_hz)))


#: ArduCopter arms only with at least this many gyro samples per main loop
#: (``AP_InertialSensor::pre_arm_check_gyro_backend_rate_hz``: "Gyro 0 rate 400Hz < loop
#: rate*1.8"); SITL's IMU makes at most one sample per physics frame.
ARDUPILOT_GYRO_SAMPLES_PER_LOOP_MIN = 1.8
#: SITL's gyro rates [Hz] at most, whatever the frame rate, of its first and second IMU
#: (``AP_InertialSensor_SITL.h``, ``INS_SITL_SENSOR_A`` and ``_B``: 1000 and 760 Hz; SITL
#: makes ``SIM_IMU_COUNT`` of them, 2 by default). Measured: "Gyro 0 rate 1000Hz < loop
#: rate*1.8 1440Hz" at 800 Hz, "Gyro 1 rate 760Hz < loop rate*1.8 900Hz" at 500 Hz.
ARDUPILOT_SITL_GYRO_RATES_HZ = (1000.0, 760.0)
#: ArduCopter's main loop in the ``paper`` profile [Hz]: the fastest round rate that arms
#: with SITL's first IMU (1.8 × 500 = 900 ≤ 1000), at 1000 frames/s (1 ms); the second IMU
#: (760 Hz) is then left out (``ardupilot_imu_count``).
ARDUPILOT_PAPER_LOOP_RATE_HZ = 500.0


def _gyro_keeps_up(gyro_hz: float, loop_rate_hz: float) -> bool:
    frames = ardupilot_frame_rate_hz(loop_rate_hz)
    return min(frames, gyro_hz) >= ARDUPILOT_GYRO_SAMPLES_PER_LOOP_MIN * loop_rate_hz


def ardupilot_imu_count(loop_rate_hz: float) -> int:
    """``SIM_IMU_COUNT`` for ArduCopter's main loop ``loop_rate_hz`` [Hz]: SITL's IMUs, in
    order, as long as each one's gyro gives 1.8 samples per loop (0: none arms)."""
    n = 0
    for gyro_hz in ARDUPILOT_SITL_GYRO_RATES_HZ:
        if not _gyro_keeps_up(gyro_hz, loop_rate_hz):
            break
        n += 1
    return n


def ardupilot_loop_arms(loop_rate_hz: float) -> bool:
    """Whether ArduCopter SITL arms at main loop ``loop_rate_hz`` [Hz] with the frame rate
    ``ardupilot_frame_rate_hz`` gives it: at least its first IMU's gyro, at the lesser of the
    frame rate and its own, gives 1.8 samples per loop."""
    return ardupilot_imu_count(loop_rate_hz) > 0


def ardupilot_frame_rate_hz(loop_rate_hz: float = ARDUPILOT_LOOP_RATE_HZ) -> int:
    """ArduCopter's physics frame rate [Hz] (SITL ``--rate``, the bridge's step rate): the
    smallest whole number of frames per main loop that arms
    (``ARDUPILOT_GYRO_SAMPLES_PER_LOOP_MIN``), 2 per loop."""
    return round(math.ceil(ARDUPILOT_GYRO_SAMPLES_PER_LOOP_MIN) * loop_rate_hz)


@dataclass(frozen=True)
class StackRates:
    """The loop rates a flight stack runs at [Hz of simulated time], and what follows from
    them: PX4's IMU (its lockstep tick and its controllers' loop, ``px4_hil.Px4HilConfig``)
    and position sensor (GPS, or the bridge's ODOMETRY at ``px4_position_rate_hz``), and
    ArduCopter's main loop (``SCHED_LOOP_RATE``)."""

    px4_imu_rate_hz: float
    ardupilot_loop_rate_hz: float
    #: the bridge's ODOMETRY to PX4 [Hz] (the position sensor as external vision); None: GPS
    px4_position_rate_hz: float | None = None
    #: the bridge's ODOMETRY to ArduCopter [Hz] (the position sensor as EKF3's external
    #: navigation, ``ARDUPILOT_EXTNAV_PARAMS``); None: SITL's GPS
    ardupilot_extnav_rate_hz: float | None = None

    @property
    def px4_ekf_predict_us(self) -> int:
        """PX4 ``EKF2_PREDICT_US`` [µs] at this IMU rate (``px4_ekf_predict_us``)."""
        return px4_ekf_predict_us(self.px4_imu_rate_hz)

    @property
    def px4_params(self) -> dict[str, float]:
        """The PX4 parameters that follow this IMU rate and position source
        (``px4_rate_params``)."""
        return px4_rate_params(self.px4_imu_rate_hz, self.px4_position_rate_hz)

    @property
    def ardupilot_imu_count(self) -> int:
        """ArduCopter SITL's ``SIM_IMU_COUNT`` at this loop rate (``ardupilot_imu_count``)."""
        return ardupilot_imu_count(self.ardupilot_loop_rate_hz)

    @property
    def ardupilot_frame_rate_hz(self) -> int:
        """ArduCopter's physics frames per simulated second (``ardupilot_frame_rate_hz``)."""
        return ardupilot_frame_rate_hz(self.ardupilot_loop_rate_hz)


#: The stacks' loop rates, by profile:
#:
#: - ``fast`` (``qfsitl run --stack``'s default): PX4's 250 Hz HIL_SENSOR, ArduCopter's
#:   default 400 Hz loop; the least CPU per simulated second, for the speed target.
#: - ``paper`` (``qfsitl paper --stack``, which flies at real time, so CPU per simulated
#:   second does not set its pace): ArduCopter's loop as fast as SITL arms
#:   (``ARDUPILOT_PAPER_LOOP_RATE_HZ``) and PX4's HIL_SENSOR at the same rate
#:   (``PX4_PAPER_IMU_RATE_HZ``), each loop of lag the cascade adds to the paper's attitude
#:   loop shorter (``qfsitl.compose.paper.STACK_LOOPS``); and PX4's EKF2 on the paper's
#:   position sensor (``PX4_PAPER_POSITION_RATE_HZ``, ``PX4_VISION_POSITION_PARAMS``), not
#:   HIL_GPS: its velocity error of 1-2 cm/s held Fig. 3's 0.5 m steps 1-2 cm off.
STACK_RATE_PROFILES: dict[str, StackRates] = {
    "fast": StackRates(PX4_IMU_RATE_HZ, ARDUPILOT_LOOP_RATE_HZ),
    "paper": StackRates(PX4_PAPER_IMU_RATE_HZ, ARDUPILOT_PAPER_LOOP_RATE_HZ,
                        PX4_PAPER_POSITION_RATE_HZ, ARDUPILOT_EXTNAV_RATE_HZ),
}
#: The profile ``qfsitl run --stack`` uses unless told otherwise.
DEFAULT_STACK_RATES = "fast"
#: The profile ``qfsitl paper --stack`` flies.
PAPER_STACK_RATES = "paper"
