"""Mixer: inverse of the input map of §II, hover speed, desaturation order."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qfsitl.compose.blocks import nominal_estimates
from qfsitl.control.mixer import Mixer
from sim_vehicle.params import VehicleParams

P = VehicleParams.default()
MIXER = Mixer(nominal_estimates(P))


def test_hover_speed_from_table_one():
    out = MIXER.mix(P.mass_kg * P.gravity_m_s2, 0.0, 0.0, 0.0)
    # Ω = sqrt(m g / 4b) = sqrt(0.5·9.81 / (4·7.2e-5)) = 130.5 rad/s
    assert np.allclose(out[:4], 130.5, atol=0.05)
    assert math.isclose(P.hover_omega_rad_s, 130.5, abs_tol=0.05)


@pytest.mark.parametrize("u", [(5.0, 0.1, -0.2, 0.01), (3.0, -0.3, 0.0, -0.02),
                               (8.0, 0.0, 0.5, 0.0)])
def test_inverse_when_feasible(u):
    out = MIXER.mix(*u)
    assert np.allclose(MIXER.forward(out[:4]), u, rtol=1e-9, atol=1e-12)
    assert np.allclose(out[4:], u, rtol=1e-9, atol=1e-12)


def test_yaw_is_shed_first():
    # hover thrust, modest roll, a yaw demand far beyond what d allows
    u = (P.mass_kg * P.gravity_m_s2, 0.2, -0.1, 5.0)
    out = MIXER.mix(*u)
    achieved = MIXER.forward(out[:4])
    assert np.allclose(achieved[:3], u[:3], rtol=1e-9)  # thrust and roll/pitch kept
    assert 0.0 < achieved[3] < u[3]  # yaw reduced, same sign
    w2 = np.square(out[:4])
    assert w2.max() <= P.omega_max_rad_s**2 * (1 + 1e-12)
    assert w2.min() >= P.omega_min_rad_s**2 - 1e-9
    # and it is the most yaw that fits: one rotor sits at a limit
    assert math.isclose(w2.max(), P.omega_max_rad_s**2) or w2.min() < 1e-6


def test_roll_pitch_scaled_only_when_they_cannot_fit_with_zero_yaw():
    u = (P.mass_kg * P.gravity_m_s2, 5.0, 2.5, 1.0)
    achieved = MIXER.forward(MIXER.mix(*u)[:4])
    assert math.isclose(achieved[0], u[0], rel_tol=1e-9)  # thrust kept
    assert math.isclose(achieved[1] / achieved[2], 2.0, rel_tol=1e-9)  # direction kept
    assert achieved[1] < u[1]
    # yaw gets what is left: same sign, not more than asked, rotors in range, one at a limit
    w2 = np.square(MIXER.mix(*u)[:4])
    assert 0.0 <= achieved[3] <= u[3]
    assert w2.max() <= P.omega_max_rad_s**2 * (1 + 1e-12) and w2.min() >= -1e-9
    assert np.isclose(w2, P.omega_max_rad_s**2).any() or np.isclose(w2, 0.0, atol=1e-6).any()


def test_thrust_clamped_to_rotor_range():
    out = MIXER.mix(1e3, 0.0, 0.0, 0.0)
    assert np.allclose(out[:4], P.omega_max_rad_s)
    out = MIXER.mix(-1.0, 0.0, 0.0, 0.0)
    assert np.allclose(out[:4], P.omega_min_rad_s)
