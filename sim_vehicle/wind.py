"""Wind and gust disturbance: a mean wind plus a sinusoidal gust, acting through linear drag."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class WindConfig:
    """F_drag = c (w(t) - v), w(t) = mean + gust · sin(2π t / period); paper E-frame (NWU).

    The defaults are the mission schema's (``qfsitl.mission.schema.Wind``)."""

    velocity_m_s: Vec3
    gust_amplitude_m_s: Vec3
    gust_period_s: float
    drag_coefficient_n_s_m: float

    def vector(self) -> np.ndarray:
        """The layout ``sim_vehicle.dynamics`` reads (drag 0 switches the model off)."""
        return np.array(
            [*self.velocity_m_s, *self.gust_amplitude_m_s, self.gust_period_s,
             self.drag_coefficient_n_s_m],
            dtype=np.float64,
        )


NO_WIND = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0], dtype=np.float64)
