"""Sensor model: what the controller (and a flight stack's estimator) sees.

Two outputs from the true state:

- ``Measurement``: the estimator's view that the controller consumes (position, velocity,
  Euler angles, body rates), the truth plus seeded white noise (switchable);
- ``ImuSample``: raw IMU, barometer and magnetometer (FRD/NED are for the MAVLink adapter;
  here body FLU), for ``HIL_SENSOR``.
"""

from __future__ import annotations

import random
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from qfsitl.math.jit import kernel
from qfsitl.math.rotations import (
    as_vec3,
    quat_conj,
    quat_rotate,
    quat_to_euler,
    specific_force_body,
)

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class SensorConfig:
    """Noise standard deviations; ``noise=False`` gives the truth. The defaults are the
    mission schema's (``qfsitl.mission.schema.Sensors``); ``NO_NOISE`` reports the truth."""

    noise: bool
    position_std_m: float
    velocity_std_m_s: float
    attitude_std_rad: float
    rate_std_rad_s: float
    accel_std_m_s2: float
    baro_std_pa: float
    mag_std_gauss: float


#: Sensors that report the true state.
NO_NOISE = SensorConfig(False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


class Measurement(NamedTuple):
    """Controller input, paper E-frame (NWU, z up) and body FLU."""

    t_s: float
    pos_m: Vec3
    vel_m_s: Vec3
    euler_rad: Vec3  # φ, θ, ψ
    omega_body_rad_s: Vec3


class ImuSample(NamedTuple):
    """Raw sensors, body FLU: specific force, rates, field; barometric pressure."""

    t_s: float
    accel_flu_m_s2: Vec3
    gyro_flu_rad_s: Vec3
    mag_flu_gauss: Vec3
    pressure_hpa: float
    pressure_alt_m: float
    temperature_c: float


# Earth field at the default home (NWU, gauss), roughly Zurich: 0.21 N, 0.0 E, 0.43 down
MAG_WORLD_NWU_GAUSS: Vec3 = (0.21, 0.0, -0.43)


NOISE_BLOCK = 4096  # rows of pre-drawn noise per refill


def noisy_state(y, euler_rad, n):  # noqa: ANN001 - compiled too (``noisy_state_kernel``)
    """The measured (position, velocity, Euler angles, body rates) of the state ``y`` with
    true ``euler_rad`` and one noise row ``n`` (12 values, in that order)."""
    return (
        (y[0] + n[0], y[1] + n[1], y[2] + n[2]),
        (y[3] + n[3], y[4] + n[4], y[5] + n[5]),
        (euler_rad[0] + n[6], euler_rad[1] + n[7], euler_rad[2] + n[8]),
        (y[10] + n[9], y[11] + n[10], y[12] + n[11]),
    )


noisy_state_kernel = kernel(noisy_state)


class SensorModel:
    """Seeded noise on the true state. Pure: state in, sample out.

    The measurement noise is drawn from ``numpy.random.default_rng(seed)`` in blocks (one
    row of 12 standard normals per sample), so a seed fixes every run.
    """

    def __init__(self, config: SensorConfig, seed: int = 0) -> None:
        self.config = config
        self._rng = random.Random(seed)
        self._np_rng = np.random.default_rng(seed)
        on = config.noise
        self._scale = np.array(
            [config.position_std_m] * 3 + [config.velocity_std_m_s] * 3
            + [config.attitude_std_rad] * 3 + [config.rate_std_rad_s] * 3
        ) * (1.0 if on else 0.0)
        self._noisy = on and bool(self._scale.any())
        self._block: list[list[float]] | None = []  # _draw as lists, made when first read
        self._draw = np.zeros((0, 12))
        self._i = NOISE_BLOCK

    def _refill(self) -> None:
        self._draw = self._np_rng.standard_normal((NOISE_BLOCK, 12)) * self._scale
        self._block = None  # the compiled loop reads _draw only (noise_rows)
        self._i = 0

    def _noise_row(self) -> list[float]:
        if self._i >= len(self._draw):
            self._refill()
        if self._block is None:
            self._block = self._draw.tolist()
        row = self._block[self._i]
        self._i += 1
        return row

    def noise_rows(self, n: int) -> np.ndarray:
        """The next ``n`` noise rows (n × 12, zeros without noise), as ``n`` calls of
        ``measure`` would draw them: a compiled loop applies them with ``noisy_state``."""
        out = np.zeros((n, 12))
        done = 0
        while self._noisy and done < n:
            if self._i >= len(self._draw):
                self._refill()
            take = min(n - done, len(self._draw) - self._i)
            out[done:done + take] = self._draw[self._i:self._i + take]
            self._i += take
            done += take
        return out

    def next_noise(self) -> tuple[np.ndarray, int] | None:
        """Where the noise row of the next ``measure`` is: (block, row index), or None
        without noise; a compiled caller that applies ``block[row]`` (``noisy_state``) then
        calls ``skip_noise``, so the rows go as ``measure`` would take them."""
        if not self._noisy:
            return None
        if self._i >= len(self._draw):
            self._refill()
        return self._draw, self._i

    def skip_noise(self) -> None:
        """The row ``next_noise`` gave was applied by its caller."""
        self._i += 1

    @staticmethod
    def truth(t_s: float, y: list[float]) -> Measurement:
        """The state itself as a measurement (draws no noise)."""
        return Measurement(
            t_s, (y[0], y[1], y[2]), (y[3], y[4], y[5]), quat_to_euler((y[6], y[7], y[8], y[9])),
            (y[10], y[11], y[12]),
        )

    def measure(self, t_s: float, y: list[float]) -> Measurement:
        """Measurement of the state list ``y`` (layout of ``sim_vehicle.dynamics``)."""
        if not self._noisy:
            return self.truth(t_s, y)
        pos, vel, euler, omega = noisy_state(y, quat_to_euler((y[6], y[7], y[8], y[9])),
                                             self._noise_row())
        return Measurement(t_s, pos, vel, euler, omega)
    def imu(self, t_s: float, y: list[float], accel_world_m_s2: Vec3, gravity_m_s2: float
            ) -> ImuSample:
        """Raw IMU/baro/mag sample; ``accel_world_m_s2`` is the true acceleration."""
        c = self.config
        n = 1.0 if c.noise else 0.0
        gauss = self._rng.gauss
        q = (y[6], y[7], y[8], y[9])
        f = specific_force_body(q, accel_world_m_s2, gravity_m_s2)
        mag = quat_rotate(quat_conj(q), MAG_WORLD_NWU_GAUSS)
        alt = y[2]
        pressure_pa = 101325.0 * (1.0 - 2.25577e-5 * alt) ** 5.25588 + n * gauss(0.0, c.baro_std_pa)
        return ImuSample(
            t_s,
            as_vec3(v + n * gauss(0.0, c.accel_std_m_s2) for v in f),
            as_vec3(y[10 + i] + n * gauss(0.0, c.rate_std_rad_s) for i in range(3)),
            as_vec3(v + n * gauss(0.0, c.mag_std_gauss) for v in mag),
            pressure_pa / 100.0,
            (1.0 - (pressure_pa / 101325.0) ** (1.0 / 5.25588)) / 2.25577e-5,
            15.0,
        )


__all__ = ["NO_NOISE", "ImuSample", "Measurement", "SensorConfig", "SensorModel"]
