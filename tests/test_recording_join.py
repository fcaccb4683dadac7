"""A recording's columns when the offboard's periods and the vehicle's state samples are
stamped on different clocks (a real flight stack's ms against the bridge's physics): each
period's state is interpolated between the two samples around it, Euler angles the short
way round, not taken from the nearest sample."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qfsitl.analysis.recording import NEAREST_STATE_US, columns_from_samples

RATE_RAD_S = 3.0  # a fast tilt: 172°/s


def _state(t_s: float) -> dict:
    """A vehicle rolling at ``RATE_RAD_S`` and yawing through ±π, moving at 1 m/s on x."""
    psi = math.remainder(math.pi - 0.01 + 2.0 * t_s, 2.0 * math.pi)
    return {"t_sim_s": t_s, "pos_m": (t_s, 0.0, 1.0), "vel_m_s": (1.0, 0.0, 0.0),
            "euler_rad": (RATE_RAD_S * t_s, 0.0, psi), "omega_body_rad_s": (RATE_RAD_S, 0, 0),
            "rotor_rad_s": (400.0 + 100.0 * t_s,) * 4}


def _samples(state_times_s: np.ndarray, period_times_s: np.ndarray) -> dict:
    refs = [{"t_sim_s": float(t), "pos_m": (0.0, 0.0, 1.0), "psi_rad": 0.0}
            for t in period_times_s]
    return {"state": [_state(float(t)) for t in state_times_s], "reference": refs,
            "events": [{"kind": "mission_start", "t_sim_s": float(period_times_s[0]),
                        "text": "m"}]}


def test_each_period_s_state_is_interpolated_between_the_samples_around_it():
    """States every 4 ms, periods 1.5 ms after each: the columns are the state at the
    period's own time (linear motion: exactly), where the nearest sample is 1.5 ms off,
    0.26° of roll at this rate; ψ crosses ±π between two samples."""
    states = np.arange(0.0, 0.2, 0.004)
    periods = states[:-1] + 0.0015
    assert 0.0015e6 < NEAREST_STATE_US
    cols, _ = columns_from_samples(_samples(states, periods))
    t = periods  # the columns' t is from the mission start; compare on the sample clock
    np.testing.assert_allclose(cols["x"], t, atol=1e-9)
    np.testing.assert_allclose(cols["phi"], RATE_RAD_S * t, atol=1e-9)
    expected_psi = np.array([math.remainder(math.pi - 0.01 + 2.0 * x, 2.0 * math.pi)
                             for x in t])
    wrapped = np.angle(np.exp(1j * (cols["psi"] - expected_psi)))
    assert np.max(np.abs(wrapped)) < 1e-9
    assert (np.diff(np.sign(expected_psi)) != 0).any()  # ψ did cross ±π
    np.testing.assert_allclose(cols["omega1"], 400.0 + 100.0 * t, atol=1e-9)


def test_a_period_beyond_the_last_sample_takes_the_nearest_within_the_bound():
    states = np.array([0.0, 0.004])
    periods = np.array([0.002, 0.0055, 0.004 + NEAREST_STATE_US * 1e-6 + 0.001])
    cols, _ = columns_from_samples(_samples(states, periods))
    assert cols["t"].size == 2  # the last period has no state within the bound: left out
    assert cols["x"][0] == pytest.approx(0.002)
    assert cols["x"][1] == pytest.approx(0.004)  # only one neighbour: the nearest


def test_a_recording_cut_between_a_period_s_topics_ends_at_the_last_whole_period():
    """A recorder killed mid-flight can have a period's reference but not yet its ideal and
    control (ci69: the last 4 periods, and ``qfsitl report`` gave a z RMS of NaN): those
    periods are left out, not NaN-filled; one missing inside the run stays (a real loss)."""
    states = np.arange(0.0, 0.1, 0.004)
    periods = states.copy()
    samples = _samples(states, periods)
    ideal = [{"t_sim_s": float(t), "pos_m": (0.0, 0.0, 1.0)} for t in periods]
    control = [{"t_sim_s": float(t), "attitude_target_euler_rad": (0.0, 0.0, 0.0),
                "v_m_s2": (0.0, 0.0, 0.0), "u": (1.0, 0.0, 0.0, 0.0),
                "omega_cmd_rad_s": (400.0,) * 4} for t in periods]
    samples["ideal"] = ideal[:-4] + ideal[-3:-2]  # the 3rd-last's ideal came, not its control
    samples["control"] = control[:5] + control[6:-4]  # one lost inside the run
    cols, _ = columns_from_samples(samples)
    assert cols["t"].size == len(periods) - 4
    assert np.isfinite(cols["z_ideal"]).all()
    assert np.isnan(cols["U1"]).sum() == 1  # the loss inside the run shows
    samples.pop("ideal"), samples.pop("control")  # an offboard that publishes neither
    assert columns_from_samples(samples)[0]["t"].size == len(periods)
