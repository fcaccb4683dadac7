"""Rigid body, rotors and gyroscopic term of the paper's quadrotor (eqs. 1-3), integrated by RK4.

The state is one float64 array (paper E-frame = NWU, z up; body FLU)::

    y[0:3]   position, m            y[3:6]   velocity, m/s
    y[6:10]  attitude quaternion (w, x, y, z), body -> world (no gimbal lock; Euler
             angles are derived from it for the controller)
    y[10:13] body rates p, q, r, rad/s
    y[13:17] rotor speeds Ω1..Ω4, rad/s (first-order lag behind their commands)

The kernels are compiled by numba (``cache=True``); with ``NUMBA_DISABLE_JIT=1`` the very
same code runs as plain Python. Parameter vector layout: see ``P_*`` indices.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sim_vehicle.params import VehicleParams

STATE_SIZE = 17
POS, VEL, QUAT, OMEGA, ROTOR = slice(0, 3), slice(3, 6), slice(6, 10), slice(10, 13), slice(13, 17)

# parameter vector indices
P_M, P_IX, P_IY, P_IZ, P_JM, P_D, P_B, P_L, P_G, P_TAU = range(10)
# wind vector: mean wind (3), gust amplitude (3), gust period, drag coefficient
W_SIZE = 8


def param_vector(p: VehicleParams) -> np.ndarray:
    """Pack the parameters in the layout the kernels read."""
    return np.array(
        [
            p.mass_kg, p.ixx_kg_m2, p.iyy_kg_m2, p.izz_kg_m2, p.jm_kg_m2,
            p.drag_factor_n_m_s2, p.thrust_factor_n_s2, p.arm_length_m, p.gravity_m_s2,
            p.motor_time_constant_s,
        ],
        dtype=np.float64,
    )


@njit(cache=True, fastmath=False)
def derivative(y, dy, omega_cmd, p, wind, t):  # noqa: ANN001, ANN201 - numba kernel
    """dy = f(t, y): eqs. 1-3 in vector form with the rotor model of §II."""
    m, ix, iy, iz, jm, d, b, l, g, tau = (
        p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8], p[9]
    )
    qw, qx, qy, qz = y[6], y[7], y[8], y[9]
    pr, qr, rr = y[10], y[11], y[12]
    o1, o2, o3, o4 = y[13], y[14], y[15], y[16]
    s1, s2, s3, s4 = o1 * o1, o2 * o2, o3 * o3, o4 * o4
    u1 = b * (s1 + s2 + s3 + s4)  # §II: U1 = b ΣΩ²
    u2 = b * l * (s4 - s2)  # U2 = b l (Ω4² - Ω2²)
    u3 = b * l * (s3 - s1)  # U3 = b l (Ω3² - Ω1²)
    u4 = d * (-s1 + s2 - s3 + s4)  # U4 = d(-Ω1² + Ω2² - Ω3² + Ω4²)
    omega_r = -o1 - o3 + o2 + o4  # Ω_R
    # eq. 1: thrust along the body z axis, third column of R(q)
    r13 = 2.0 * (qx * qz + qw * qy)
    r23 = 2.0 * (qy * qz - qw * qx)
    r33 = 1.0 - 2.0 * (qx * qx + qy * qy)
    fx = fy = fz = 0.0
    if wind[7] > 0.0:  # linear drag on the air-relative velocity
        ph = math.sin(2.0 * math.pi * t / wind[6])
        fx = wind[7] * (wind[0] + wind[3] * ph - y[3])
        fy = wind[7] * (wind[1] + wind[4] * ph - y[4])
        fz = wind[7] * (wind[2] + wind[5] * ph - y[5])
    dy[0] = y[3]
    dy[1] = y[4]
    dy[2] = y[5]
    dy[3] = (u1 * r13 + fx) / m
    dy[4] = (u1 * r23 + fy) / m
    dy[5] = (u1 * r33 + fz) / m - g
    # eq. 3 in quaternion form: q̇ = ½ q ⊗ (0, ω)
    dy[6] = 0.5 * (-qx * pr - qy * qr - qz * rr)
    dy[7] = 0.5 * (qw * pr + qy * rr - qz * qr)
    dy[8] = 0.5 * (qw * qr - qx * rr + qz * pr)
    dy[9] = 0.5 * (qw * rr + qx * qr - qy * pr)
    # eq. 2 with the gyroscopic term; U4 already contains d (docs/design.md, "The paper's
    # rough edges")
    dy[10] = (iy - iz) / ix * qr * rr + u2 / ix - jm / ix * qr * omega_r
    dy[11] = (iz - ix) / iy * pr * rr + u3 / iy + jm / iy * pr * omega_r
    dy[12] = (ix - iy) / iz * pr * qr + u4 / iz
    # motors: first-order lag towards the (already limited) command
    if tau > 0.0:
        for i in range(4):
            dy[13 + i] = (omega_cmd[i] - y[13 + i]) / tau
    else:
        for i in range(4):
            dy[13 + i] = 0.0


@njit(cache=True, fastmath=False)
def advance(y, cmd, cmd_in, lo, hi, accel, p, wind, t0, dt, n):  # noqa: ANN001, ANN201
    """Apply the rotor commands ``cmd_in`` and integrate ``n`` steps (see ``rk4_steps``).

    Commands are clamped to [lo, hi]; a NaN or infinite command is refused and the previous
    one is held (``cmd`` keeps the command in force). ``accel`` receives the mean acceleration
    over the interval (m/s², world). Returns the ground-contact flag of ``rk4_steps``.
    """
    for i in range(4):
        w = cmd_in[i]
        if math.isfinite(w):
            cmd[i] = lo if w < lo else hi if w > hi else w
    if n <= 0:
        return 0
    v0, v1, v2 = y[3], y[4], y[5]
    touched = rk4_steps(y, cmd, p, wind, t0, dt, n)
    h = dt * n
    accel[0] = (y[3] - v0) / h
    accel[1] = (y[4] - v1) / h
    accel[2] = (y[5] - v2) / h
    return touched


@njit(cache=True, fastmath=False)
def rk4_steps(y, omega_cmd, p, wind, t0, dt, n):  # noqa: ANN001, ANN201 - numba kernel
    """Advance ``y`` in place by ``n`` RK4 steps of ``dt`` s from time ``t0``.

    Ground contact after each step: the vehicle rests on z = 0 and never sinks (velocity
    and rates zeroed, attitude levelled keeping yaw) while thrust does not lift it.
    Returns 1 if the vehicle rests on the ground after the last step, else 0.
    """
    if p[9] <= 0.0:
        for i in range(4):
            y[13 + i] = omega_cmd[i]
    k1 = np.empty(17)
    k2 = np.empty(17)
    k3 = np.empty(17)
    k4 = np.empty(17)
    tmp = np.empty(17)
    touched = 0
    t = t0
    for _ in range(n):
        derivative(y, k1, omega_cmd, p, wind, t)
        for i in range(17):
            tmp[i] = y[i] + 0.5 * dt * k1[i]
        derivative(tmp, k2, omega_cmd, p, wind, t + 0.5 * dt)
        for i in range(17):
            tmp[i] = y[i] + 0.5 * dt * k2[i]
        derivative(tmp, k3, omega_cmd, p, wind, t + 0.5 * dt)
        for i in range(17):
            tmp[i] = y[i] + dt * k3[i]
        derivative(tmp, k4, omega_cmd, p, wind, t + dt)
        for i in range(17):
            y[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        touched = 0
        qn = math.sqrt(y[6] * y[6] + y[7] * y[7] + y[8] * y[8] + y[9] * y[9])
        for i in range(6, 10):
            y[i] /= qn
        if y[2] <= 0.0 and y[5] <= 0.0:
            touched = 1
            y[2] = 0.0
            for i in range(3, 6):
                y[i] = 0.0
            for i in range(10, 13):
                y[i] = 0.0
            # level the attitude, keep the heading: q = (cos ψ/2, 0, 0, sin ψ/2)
            psi = math.atan2(
                2.0 * (y[6] * y[9] + y[7] * y[8]), 1.0 - 2.0 * (y[8] * y[8] + y[9] * y[9])
            )
            y[6] = math.cos(0.5 * psi)
            y[7] = 0.0
            y[8] = 0.0
            y[9] = math.sin(0.5 * psi)
        t += dt
    return touched
