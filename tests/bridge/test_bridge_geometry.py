"""Rotor geometry: the paper's "+" against the dynamics kernel, every stack order's torque signs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qfsitl.mavlink.frames import vec_frd_to_flu
from sim_vehicle import dynamics
from sim_vehicle.bridge import geometry as g
from sim_vehicle.params import load_params

P = load_params()
L, B, D = P.arm_length_m, P.thrust_factor_n_s2, P.drag_factor_n_m_s2
KM = D / B
T_MAX = B * P.omega_max_rad_s**2


def kernel_torque_flu(omega: tuple[float, float, float, float]) -> np.ndarray:
    """Body torque the dynamics kernel applies at rest, from its angular accelerations."""
    y = np.zeros(dynamics.STATE_SIZE)
    y[6] = 1.0
    y[13:17] = omega
    dy = np.zeros(dynamics.STATE_SIZE)
    p = dynamics.param_vector(P.replace(motor_time_constant_s=0.0))
    dynamics.derivative(y, dy, np.array(omega), p, np.zeros(dynamics.W_SIZE), 0.0)
    return dy[10:13] * np.array([P.ixx_kg_m2, P.iyy_kg_m2, P.izz_kg_m2])


@pytest.mark.parametrize("rotor", range(4))
def test_paper_geometry_matches_the_dynamics_kernel(rotor):
    omega = [0.0, 0.0, 0.0, 0.0]
    omega[rotor] = 200.0
    kernel = kernel_torque_flu(tuple(omega))
    thrust = [B * w * w for w in omega]
    geo = g.PAPER_PLUS.scaled(L).body_torque_frd_n_m(tuple(thrust), KM)
    np.testing.assert_allclose(kernel, vec_frd_to_flu(geo), rtol=1e-9, atol=1e-12)
    # and the paper's input map (U2, U3, U4) is the same torque
    _, u2, u3, u4 = g.paper_inputs(tuple(omega), B, D, L)
    np.testing.assert_allclose(kernel, (u2, u3, u4), rtol=1e-9, atol=1e-12)


def px4_mix(geom: g.RotorGeometry, torque_frd: tuple[float, float, float]) -> np.ndarray:
    """PX4's allocation: pseudo-inverse of ActuatorEffectivenessRotors' matrix, around hover."""
    rows = []
    for r in geom.scaled(L).rotors:
        x, y = r.pos_frd_m
        rows.append((-y, x, r.spin * KM, 0.0, 0.0, -1.0))
    eff = np.array(rows).T
    mix = np.linalg.pinv(eff)
    hover = P.mass_kg * P.gravity_m_s2 / 4.0 / T_MAX
    return hover + mix @ np.array([*torque_frd, 0.0, 0.0, 0.0]) * 0.02


def ap_mix(geom: g.RotorGeometry, rpy: tuple[float, float, float]) -> np.ndarray:
    """ArduPilot's AP_MotorsMatrix: factors cos(a + 90°), cos(a), yaw ±1, around hover."""
    out = []
    hover = P.mass_kg * P.gravity_m_s2 / 4.0 / T_MAX
    for r in geom.rotors:
        a = r.bearing_rad
        out.append(hover + 0.02 * (rpy[0] * math.cos(a + math.pi / 2) + rpy[1] * math.cos(a)
                                   + rpy[2] * r.spin))
    return np.array(out)


MIXERS = {
    "px4_plus_qfsitl": px4_mix, "px4_plus": px4_mix, "px4_x": px4_mix,
    "ap_plusrev": ap_mix, "ap_plus": ap_mix, "ap_x": ap_mix,
}
AXES = {"roll": (1.0, 0.0, 0.0), "pitch": (0.0, 1.0, 0.0), "yaw": (0.0, 0.0, 1.0)}


def to_outputs(thrust_frac: np.ndarray) -> list[float]:
    """Thrust fraction -> output with THR_MDL_FAC = MOT_THST_EXPO = 1: output = sqrt(thrust)."""
    return [math.sqrt(t) for t in thrust_frac]


@pytest.mark.parametrize("key", ["px4_plus_qfsitl", "ap_plusrev"])
@pytest.mark.parametrize("axis", list(AXES))
def test_stack_order_commands_the_paper_vehicle_with_the_right_sign(key, axis):
    geom = g.GEOMETRIES[key]
    mapping = g.rotor_map(geom)
    outputs = to_outputs(MIXERS[key](geom, AXES[axis]))
    omega = g.outputs_to_rotor_commands(outputs, mapping, P.omega_max_rad_s)
    torque = g.paper_torque_frd_n_m(omega, B, D, L)  # through the paper's input map
    i = list(AXES).index(axis)
    assert torque[i] > 1e-3, (key, axis, torque)
    for j in range(3):
        if j != i:
            assert abs(torque[j]) < 1e-9 * 1e3, (key, axis, torque)
    # the kernel agrees (no typing twice: the same omega through dynamics.derivative)
    kernel_frd = np.array(vec_frd_to_flu(tuple(kernel_torque_flu(omega))))
    assert kernel_frd[i] == pytest.approx(torque[i], rel=1e-9)


@pytest.mark.parametrize("key", ["px4_plus_qfsitl", "px4_plus", "px4_x", "ap_plusrev", "ap_plus",
                                 "ap_x"])
@pytest.mark.parametrize("axis", list(AXES))
def test_every_stack_geometry_mixes_its_own_torque_signs(key, axis):
    geom = g.GEOMETRIES[key]
    thrust = MIXERS[key](geom, AXES[axis]) * T_MAX
    torque = geom.scaled(L).body_torque_frd_n_m(tuple(thrust), KM)
    i = list(AXES).index(axis)
    assert torque[i] > 1e-3, (key, axis, torque)
    for j in range(3):
        if j != i:
            assert abs(torque[j]) < 1e-6, (key, axis, torque)


def test_rotor_maps():
    assert g.rotor_map(g.PAPER_PLUS) == (0, 1, 2, 3)
    # stack output 0 (right) -> paper rotor 2 (index 1), 1 (left) -> 4, 2 (front) -> 1, 3 -> 3
    assert g.rotor_map(g.PX4_PLUS_QFSITL) == (1, 3, 0, 2)
    assert g.rotor_map(g.AP_PLUSREV) == (1, 3, 0, 2)


@pytest.mark.parametrize("key", ["px4_plus", "ap_plus"])
def test_stock_plus_spins_are_refused_and_would_reverse_yaw(key):
    geom = g.GEOMETRIES[key]
    with pytest.raises(g.GeometryMismatchError, match="spins"):
        g.rotor_map(geom)
    # mapped by position alone, a yaw command would turn the paper's vehicle the wrong way
    by_position = g.rotor_map(g.RotorGeometry(geom.name, tuple(
        g.Rotor(r.pos_frd_m, -r.spin) for r in geom.rotors)))
    outputs = to_outputs(MIXERS[key](geom, AXES["yaw"]))
    omega = g.outputs_to_rotor_commands(outputs, by_position, P.omega_max_rad_s)
    assert g.paper_torque_frd_n_m(omega, B, D, L)[2] < 0.0


@pytest.mark.parametrize("key", ["px4_x", "ap_x"])
def test_x_geometries_do_not_map_onto_the_plus(key):
    with pytest.raises(g.GeometryMismatchError, match="no rotor"):
        g.rotor_map(g.GEOMETRIES[key])


def test_outputs_are_clamped_and_linear_in_speed():
    omega = g.outputs_to_rotor_commands([0.5, -0.2, 1.7, 0.25], (0, 1, 2, 3), 300.0)
    assert omega == (150.0, 0.0, 300.0, 75.0)
