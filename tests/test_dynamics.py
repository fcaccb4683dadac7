"""Vehicle physics: eqs. 1-3 (with the gyroscopic term), motors, ground contact, wind, sensors."""

from __future__ import annotations

import math

import numpy as np

from qfsitl.compose.vehicle import VehicleSetup, sensor_config
from qfsitl.math.rotations import euler_to_quat
from qfsitl.mission.schema import Sensors
from sim_vehicle import dynamics
from sim_vehicle.params import VehicleParams, load_params
from sim_vehicle.sensors import NO_NOISE
from sim_vehicle.vehicle import Vehicle
from sim_vehicle.wind import NO_WIND, WindConfig

P = VehicleParams.default()
PHYSICS_RATE_HZ = VehicleSetup.physics_rate_hz  # the mission's default


def state(euler=(0.0, 0.0, 0.0), omega=(0.0, 0.0, 0.0), rotors=(0.0,) * 4, z=5.0):
    y = np.zeros(dynamics.STATE_SIZE)
    y[2] = z
    y[6:10] = euler_to_quat(*euler)
    y[10:13] = omega
    y[13:17] = rotors
    return y


def test_derivative_is_eqs_1_to_3():
    rng = np.random.default_rng(3)
    pv = dynamics.param_vector(P)
    b, d, l, m = P.thrust_factor_n_s2, P.drag_factor_n_m_s2, P.arm_length_m, P.mass_kg
    ix, iy, iz, jm, g = P.ixx_kg_m2, P.iyy_kg_m2, P.izz_kg_m2, P.jm_kg_m2, P.gravity_m_s2
    for _ in range(50):
        phi, theta, psi = rng.uniform(-0.8, 0.8, 3)
        p, q, r = rng.uniform(-3, 3, 3)
        om = rng.uniform(80, 250, 4)
        y = state((phi, theta, psi), (p, q, r), om)
        dy = np.zeros_like(y)
        dynamics.derivative(y, dy, om, pv, NO_WIND, 0.0)
        s = om**2
        u1, u2, u3 = b * s.sum(), b * l * (s[3] - s[1]), b * l * (s[2] - s[0])
        u4 = d * (-s[0] + s[1] - s[2] + s[3])
        wr = -om[0] - om[2] + om[1] + om[3]
        cf, sf, ct, st, cp, sp = (math.cos(phi), math.sin(phi), math.cos(theta),
                                  math.sin(theta), math.cos(psi), math.sin(psi))
        eq1 = [u1 * (cp * cf * st + sp * sf) / m, u1 * (sp * cf * st - sf * cp) / m,
               u1 * ct * cf / m - g]
        # U4 already holds d (docs/design.md, "The paper's rough edges")
        eq2 = [(iy - iz) / ix * q * r + u2 / ix - jm / ix * q * wr,
               (iz - ix) / iy * p * r + u3 / iy + jm / iy * p * wr,
               (ix - iy) / iz * p * q + u4 / iz]
        assert np.allclose(dy[3:6], eq1, rtol=1e-12, atol=1e-12)
        assert np.allclose(dy[10:13], eq2, rtol=1e-12, atol=1e-12)
        # eq. 3: the quaternion rate is the Euler-rate kinematics in another chart
        eul_rate = [p + sf * math.tan(theta) * q + cf * math.tan(theta) * r,
                    cf * q - sf * r, sf / ct * q + cf / ct * r]
        h = 1e-7
        e2 = np.array([phi, theta, psi]) + h * np.array(eul_rate)
        q2 = np.array(euler_to_quat(*e2))
        assert np.allclose((q2 - y[6:10]) / h, dy[6:10], atol=1e-5)


def test_hover_is_an_equilibrium():
    v = Vehicle(P, physics_rate_hz=PHYSICS_RATE_HZ, sensors=NO_NOISE)
    v.reset((0.0, 0.0, 2.0), 0.3)
    w = P.hover_omega_rad_s
    for _ in range(1000):
        v.advance((w, w, w, w), 4)
    s = v.state()
    assert np.allclose(s.pos_m, (0.0, 0.0, 2.0), atol=1e-9)
    assert np.allclose(s.euler_rad, (0.0, 0.0, 0.3), atol=1e-9)


def test_free_fall_lands_and_never_sinks():
    v = Vehicle(P, physics_rate_hz=PHYSICS_RATE_HZ, sensors=NO_NOISE)
    v.reset((0.0, 0.0, 1.0), 0.0)
    v.advance((0.0,) * 4, 200)  # 0.2 s of free fall: z = 1 - g t²/2 (motors spin down)
    assert v.state().pos_m[2] < 1.0 - 0.5 * 9.81 * 0.19**2
    for _ in range(300):
        v.advance((0.0,) * 4, 4)
        assert v.state().pos_m[2] >= 0.0
    s = v.state()
    assert s.on_ground and s.pos_m[2] == 0.0 and s.vel_m_s == (0.0, 0.0, 0.0)


def test_resting_on_ground_then_takeoff():
    v = Vehicle(P, physics_rate_hz=PHYSICS_RATE_HZ, sensors=NO_NOISE)
    v.reset((0.0, 0.0, 0.0), 0.0)
    v.advance((100.0,) * 4, 500)  # below hover: stays down
    assert v.state().pos_m[2] == 0.0 and v.on_ground
    v.advance((160.0,) * 4, 500)  # above hover: lifts off
    assert v.state().pos_m[2] > 0.1 and not v.on_ground


def test_gyroscopic_term_couples_roll_into_pitch():
    # spinning rotors 2/4 faster gives Ω_R > 0: a roll rate p then produces q̇ = +Jm p Ω_R / Iy
    pv = dynamics.param_vector(P)
    om = np.array([120.0, 140.0, 120.0, 140.0])
    y = state(omega=(1.0, 0.0, 0.0), rotors=om)
    dy = np.zeros_like(y)
    dynamics.derivative(y, dy, om, pv, NO_WIND, 0.0)
    assert math.isclose(dy[11], P.jm_kg_m2 * 1.0 * 40.0 / P.iyy_kg_m2, rel_tol=1e-12)


def test_motor_lag_is_first_order():
    v = Vehicle(P, physics_rate_hz=PHYSICS_RATE_HZ, sensors=NO_NOISE)
    v.reset((0.0, 0.0, 50.0), 0.0)
    w0 = P.hover_omega_rad_s
    tau = P.motor_time_constant_s
    v.advance((w0 + 10.0,) * 4, 5)  # 5 ms = one time constant
    rise = v.state().rotor_rad_s[0] - w0
    assert math.isclose(rise, 10.0 * (1 - math.exp(-0.005 / tau)), rel_tol=1e-4)


def test_nan_and_inf_commands_are_refused():
    v = Vehicle(P, physics_rate_hz=PHYSICS_RATE_HZ, sensors=NO_NOISE)
    v.reset((0.0, 0.0, 2.0), 0.0)
    w = P.hover_omega_rad_s
    v.advance((w, w, w, w), 4)
    v.advance((float("nan"), float("inf"), -float("inf"), w), 400)
    s = v.state()
    assert all(math.isfinite(c) for c in s.pos_m)
    assert np.allclose(s.pos_m, (0.0, 0.0, 2.0), atol=1e-9)  # last command held


def test_constant_wind_pushes_with_drag():
    wind = WindConfig((2.0, 0.0, 0.0), (0.0, 0.0, 0.0), 5.0, 0.1)
    v = Vehicle(P, physics_rate_hz=PHYSICS_RATE_HZ, sensors=NO_NOISE, wind=wind)
    v.reset((0.0, 0.0, 5.0), 0.0)
    w = P.hover_omega_rad_s
    v.advance((w, w, w, w), 10)
    assert math.isclose(v.state().accel_m_s2[0], 0.1 * 2.0 / P.mass_kg, rel_tol=1e-2)


def test_sensors_are_seeded_and_switchable():
    def samples(seed, noise=True):
        v = Vehicle(P, physics_rate_hz=PHYSICS_RATE_HZ, sensors=sensor_config(Sensors(noise=noise)),
                    seed=seed)
        v.reset((0.0, 0.0, 2.0), 0.0)
        return np.array([v.measure().pos_m for _ in range(2000)])

    a, b, c = samples(1), samples(1), samples(2)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    std = (a - [0.0, 0.0, 2.0]).std(axis=0)
    assert np.allclose(std, Sensors().position_std_m, rtol=0.1)
    assert np.array_equal(samples(1, noise=False), np.tile([0.0, 0.0, 2.0], (2000, 1)))


def test_imu_reads_gravity_at_rest():
    v = Vehicle(P, physics_rate_hz=PHYSICS_RATE_HZ, sensors=NO_NOISE)
    v.reset((0.0, 0.0, 2.0), 0.0)
    w = P.hover_omega_rad_s
    v.advance((w, w, w, w), 4)
    imu = v.imu()
    assert np.allclose(imu.accel_flu_m_s2, (0.0, 0.0, 9.81), atol=1e-6)
    assert math.isclose(imu.pressure_alt_m, 2.0, abs_tol=1e-6)


def test_parameter_file_defaults_are_table_one(tmp_path):
    assert load_params(None) == VehicleParams.default()
    p = VehicleParams.default()  # the paper's Table I
    assert (p.mass_kg, p.ixx_kg_m2, p.iyy_kg_m2, p.izz_kg_m2) == (0.5, 5e-3, 5e-3, 9e-3)
    assert (p.jm_kg_m2, p.drag_factor_n_m_s2, p.thrust_factor_n_s2, p.arm_length_m) == (
        3.4e-5, 1.1e-5, 7.2e-5, 0.25)
    f = tmp_path / "p.yaml"
    f.write_text("mass_kg: 0.6\n")
    assert load_params(f).mass_kg == 0.6
