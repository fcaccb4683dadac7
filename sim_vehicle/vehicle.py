"""The simulated vehicle as one block: rotor commands in, true state and sensor samples out.

No sockets and no clocks: the caller advances simulated time (``advance``). The same object
runs inside ``qfsitl simulate`` and inside the ``qfsitl vehicle`` process.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from qfsitl.math.rotations import euler_to_quat, quat_to_euler
from sim_vehicle import dynamics
from sim_vehicle.params import VehicleParams
from sim_vehicle.sensors import NO_NOISE, ImuSample, Measurement, SensorConfig, SensorModel
from sim_vehicle.wind import NO_WIND, WindConfig

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class VehicleState:
    """True state, paper E-frame (NWU, z up), body FLU."""

    t_s: float
    pos_m: Vec3
    vel_m_s: Vec3
    quat_wxyz: tuple[float, float, float, float]
    euler_rad: Vec3
    omega_body_rad_s: Vec3
    rotor_rad_s: tuple[float, float, float, float]
    accel_m_s2: Vec3
    on_ground: bool


class VehicleArrays(NamedTuple):
    """What ``dynamics.advance`` works on, for a compiled loop that steps the vehicle itself
    (then ``Vehicle.stepped`` tells the vehicle)."""

    y: np.ndarray
    cmd: np.ndarray
    accel: np.ndarray
    p: np.ndarray
    wind: np.ndarray
    omega_min_rad_s: float
    omega_max_rad_s: float
    dt_s: float
    steps: int


class Vehicle:
    """Rigid body + motors + ground contact + wind + sensors, fixed-step RK4."""

    def __init__(
        self,
        params: VehicleParams,
        *,
        physics_rate_hz: float,  # the mission's vehicle.physics_rate_hz: no default here
        sensors: SensorConfig | None = None,  # None: the truth
        wind: WindConfig | None = None,
        seed: int = 0,
    ) -> None:
        self.params = params
        self.dt_s = 1.0 / physics_rate_hz
        self._p = dynamics.param_vector(params)
        self._wind = wind.vector() if wind is not None else NO_WIND.copy()
        self._sensors = SensorModel(sensors or NO_NOISE, seed)
        self._y = np.zeros(dynamics.STATE_SIZE)
        self._cmd = np.zeros(4)
        self._lo, self._hi = params.omega_min_rad_s, params.omega_max_rad_s
        self.t_s = 0.0
        self._steps = 0
        self._touched = False
        self._accel_buf = np.zeros(3)
        self.reset()
        self.advance((0.0, 0.0, 0.0, 0.0), 0)  # compile (or load the cached kernel) now

    def reset(
        self, pos_m: Vec3 = (0.0, 0.0, 0.0), psi_rad: float = 0.0, *, hover: bool | None = None
    ) -> None:
        """Place the vehicle at rest at ``pos_m`` with heading ``psi_rad``.

        Rotors start at hover speed when in the air (``hover`` defaults to z > 0).
        """
        y = self._y
        y[:] = 0.0
        y[0:3] = pos_m
        y[6:10] = euler_to_quat(0.0, 0.0, psi_rad)
        airborne = pos_m[2] > 0.0 if hover is None else hover
        y[13:17] = self.params.hover_omega_rad_s if airborne else 0.0
        self._cmd[:] = y[13:17]
        self.t_s = 0.0
        self._steps = 0
        self._touched = not airborne
        self._accel_buf[:] = 0.0

    def advance(self, omega_cmd_rad_s: tuple[float, float, float, float], n_steps: int) -> None:
        """Hold the rotor commands (a 4-tuple of floats) for ``n_steps`` physics steps (ZOH)."""
        self._touched = dynamics.advance(
            self._y, self._cmd, omega_cmd_rad_s, self._lo, self._hi, self._accel_buf, self._p,
            self._wind, self.t_s, self.dt_s, n_steps,
        ) != 0  # NaN/inf commands are refused inside: the last command holds
        self._steps += n_steps
        self.t_s = self._steps * self.dt_s

    def arrays(self) -> VehicleArrays:
        """The state, command and parameter arrays ``dynamics.advance`` steps in place."""
        return VehicleArrays(self._y, self._cmd, self._accel_buf, self._p, self._wind,
                             self._lo, self._hi, self.dt_s, self._steps)

    def stepped(self, n_steps: int, on_ground: bool) -> None:
        """``n_steps`` physics steps were taken on ``arrays()`` outside ``advance``."""
        self._touched = on_ground
        self._steps += n_steps
        self.t_s = self._steps * self.dt_s

    @property
    def y(self) -> list[float]:
        """The state as a list (layout in ``sim_vehicle.dynamics``)."""
        return self._y.tolist()

    @property
    def accel_m_s2(self) -> Vec3:
        """Mean acceleration over the last ``advance`` (world frame)."""
        x, y, z = self._accel_buf.tolist()  # one call: 3 indexings cost 0.4 µs more
        return (x, y, z)

    @property
    def on_ground(self) -> bool:
        """Resting on the ground at the end of the last ``advance``."""
        return self._touched

    def measure(self, y: list[float] | None = None) -> Measurement:
        """What the controller sees now (``y``: the state list, if the caller has it)."""
        return self._sensors.measure(self.t_s, self._y.tolist() if y is None else y)

    def noise_rows(self, n: int) -> np.ndarray:
        """The noise of the next ``n`` measurements (n × 12), drawn now: a compiled loop
        applies them with ``sim_vehicle.sensors.noisy_state`` instead of calling ``measure``."""
        return self._sensors.noise_rows(n)

    def next_noise(self) -> tuple[np.ndarray, int] | None:
        """The next measurement's noise row, for a compiled caller
        (``sim_vehicle.sensors.SensorModel.next_noise``; then ``skip_noise``)."""
        return self._sensors.next_noise()

    def skip_noise(self) -> None:
        """A compiled caller applied the row ``next_noise`` gave."""
        self._sensors.skip_noise()

    def measure_truth(self, y: list[float] | None = None) -> Measurement:
        """The true state in the measurement's form (no noise drawn)."""
        return self._sensors.truth(self.t_s, self._y.tolist() if y is None else y)

    def set_params(self, params: VehicleParams) -> None:
        """Change the physical parameters in flight (e.g. from a MAVLink PARAM_SET)."""
        self.params = params
        self._p = dynamics.param_vector(params)
        self._lo, self._hi = params.omega_min_rad_s, params.omega_max_rad_s

    def imu(self) -> ImuSample:
        """Raw IMU, baro and magnetometer now."""
        return self._sensors.imu(self.t_s, self._y.tolist(), self.accel_m_s2,
                                 self.params.gravity_m_s2)

    def state(self) -> VehicleState:
        """True state now."""
        y = self._y.tolist()
        q = (y[6], y[7], y[8], y[9])
        return VehicleState(
            self.t_s, (y[0], y[1], y[2]), (y[3], y[4], y[5]), q, quat_to_euler(q),
            (y[10], y[11], y[12]), (y[13], y[14], y[15], y[16]), self.accel_m_s2, self._touched,
        )
