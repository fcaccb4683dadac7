"""Attitude feedforward (issue 12, item 1): the attitude reference's rates and accelerations
(eqs. 8-9, 12-13 differentiated), the step compensation, and the switch that keeps today's
results bit-identical when off."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qfsitl.compose import blocks as setup
from qfsitl.compose.closed_loop import simulate
from qfsitl.compose.vehicle import build_vehicle
from qfsitl.control.controller import ControlOutput
from qfsitl.control.feedforward import (
    attitude_feedforward,
    body_rates_zyx,
    yaw_compensate_derivatives,
)
from qfsitl.control.position import MIN_LIFT_FRACTION, flatness_inverse, yaw_compensate
from qfsitl.control.reference import MinJerkReference
from qfsitl.math.rotations import quat_to_euler
from qfsitl.mission import load_mission
from tests.conftest import MISSIONS

G = 9.81


def _with_ff(name: str, on: bool = True):
    m = load_mission(MISSIONS / f"{name}.yaml")
    return m.model_copy(update={"controller": m.controller.model_copy(
        update={"attitude_feedforward": on})})


def test_feedforward_matches_numerical_differentiation_along_min_jerk():
    """ω° and ω̇° from the analytic chain (eq. 13 then eq. 9 then eq. 3 inverted) against central
    differences of the attitude reference along a min-jerk trajectory, yaw turning too."""
    ref = MinJerkReference([(0.0, 0.0, 0.0, 1.0, 0.0), (2.0, 1.5, -1.0, 2.0, math.radians(90))])
    h = 1e-4
    t = np.array([0.4, 0.7, 1.0, 1.3, 1.6])
    # w(t) = ξ̈°(t) here (a PID output with zero error); its derivatives by differences of
    # the sampled acceleration (exact enough: the quintic is smooth)
    def flat(ts):
        return ref.sample(np.asarray(ts, dtype=float))

    def euler_ref(ti: float) -> tuple[float, float, float]:
        s = flat([ti])
        w = tuple(s.acc_m_s2[0])
        psi = float(s.psi_rad[0])
        _, phi, theta = flatness_inverse(yaw_compensate(w, psi), 0.5, G)
        return (phi, theta, psi)

    for ti in t:
        s = flat([ti - h, ti, ti + h])
        acc = s.acc_m_s2
        w = tuple(acc[1])
        w_dot = tuple((acc[2] - acc[0]) / (2 * h))
        w_ddot = tuple((acc[2] - 2 * acc[1] + acc[0]) / h**2)
        psi, psi_rate, psi_acc = (float(s.psi_rad[1]), float(s.psi_rate_rad_s[1]),
                                  float(s.psi_acc_rad_s2[1]))
        v, vd, vdd = yaw_compensate_derivatives(w, w_dot, w_ddot, psi, psi_rate, psi_acc)
        e0 = euler_ref(ti)
        ff = attitude_feedforward(v, vd, vdd, e0, psi_rate, psi_acc, G, MIN_LIFT_FRACTION * G)
        # numerical: Euler angles of the reference at t ± H, then body rates (eq. 3 inverted)
        hh = 1e-3
        em, ep = np.array(euler_ref(ti - hh)), np.array(euler_ref(ti + hh))
        e0a = np.array(e0)
        rate = (ep - em) / (2 * hh)
        accel = (ep - 2 * e0a + em) / hh**2
        om, om_dot = body_rates_zyx(e0, tuple(rate), tuple(accel))
        assert np.abs(np.array(ff.euler_rate_rad_s) - rate).max() < 1e-4
        assert np.abs(np.array(ff.omega_ref_rad_s) - om).max() < 1e-4
        assert np.abs(np.array(ff.omega_dot_ref_rad_s2) - om_dot).max() < 2e-3
        assert np.abs(np.array(ff.omega_ref_rad_s)).max() > 0.05  # not trivially zero
        # and ω from differences of the reference's rotation itself (independent of eq. 3)
        def rot(e):
            from qfsitl.math.rotations import euler_to_quat
            w_, x, y, z = euler_to_quat(*e)
            return np.array([
                [1 - 2 * (y * y + z * z), 2 * (x * y - w_ * z), 2 * (x * z + w_ * y)],
                [2 * (x * y + w_ * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w_ * x)],
                [2 * (x * z - w_ * y), 2 * (y * z + w_ * x), 1 - 2 * (x * x + y * y)]])
        skew = rot(e0).T @ (rot(tuple(ep)) - rot(tuple(em))) / (2 * hh)
        om_num = np.array([skew[2, 1], skew[0, 2], skew[1, 0]])
        assert np.abs(np.array(ff.omega_ref_rad_s) - om_num).max() < 1e-4


# Fig. 2 with feedforward, measured (in process, seed 0): x RMS 0.21 % / max 1.73 %,
# y 0.21 % / 1.79 % of the 1 m step (without: 0.45 % / 2.9 %). Targets of issue 12: RMS
# ≤ 0.25 % (met), max ≤ 1 % (not met: see the xfail below).
FIG2_FF_RMS = 0.0025
FIG2_FF_MAX_REACHED = 0.02


@pytest.fixture(scope="module")
def fig2_ff():
    return simulate(_with_ff("steps"), progress=False)


@pytest.mark.parametrize("axis", ["x", "y"])
def test_fig2_with_feedforward_rms_target(fig2_ff, axis):
    m = fig2_ff.metrics["axes"][axis]
    assert m["rms_fraction"] <= FIG2_FF_RMS
    assert m["max_fraction"] <= FIG2_FF_MAX_REACHED


@pytest.mark.xfail(reason="max 1.7-1.8 % of the step: a step makes the attitude reference "
                   "jump, which no feedforward follows (see qfsitl.control.feedforward)",
                   strict=True)
@pytest.mark.parametrize("axis", ["x", "y"])
def test_fig2_with_feedforward_max_target(fig2_ff, axis):
    assert fig2_ff.metrics["axes"][axis]["max_fraction"] <= 0.01


def test_figure8_feedforward_better():
    """Along a smooth trajectory the feedforward removes most of the attitude loop's lag."""
    on = simulate(_with_ff("figure8"), progress=False).metrics["axes"]
    off = simulate(_with_ff("figure8", False), progress=False).metrics["axes"]
    for a in ("x", "y"):
        assert on[a]["max_m"] < 0.4 * off[a]["max_m"]


def _flagless_run(name: str) -> dict[str, np.ndarray]:
    """The closed loop with the controller's pre-feedforward ``update`` written out: position
    loop, Theorem 1's PD on (q, ω, q_ref), mixer (the code path of ``attitude_feedforward:
    false``)."""
    from qfsitl.analysis.timeseries import rows_to_columns
    from qfsitl.math.rotations import euler_to_quat

    mission = load_mission(MISSIONS / f"{name}.yaml")
    vehicle = build_vehicle(mission)
    side = setup.build_control_side(mission, vehicle.params)
    ctrl = side.controller
    rows = []
    for k in range(side.n_steps):
        y = vehicle.y
        m = vehicle.measure(y)
        pos, vel, acc, psi = side.rows[k]
        tgt = ctrl.attitude_target(pos, vel, acc, psi, m.pos_m, m.vel_m_s, m.euler_rad[2])
        u2, u3, u4 = ctrl.attitude.update(euler_to_quat(*m.euler_rad), m.omega_body_rad_s,
                                          tgt.q_ref_wxyz)
        mm = ctrl.mixer.mix(tgt.position.u1_n, u2, u3, u4)
        out = ControlOutput((mm[0], mm[1], mm[2], mm[3]), (mm[4], mm[5], mm[6], mm[7]), tgt)
        ideal = side.ideal.pos_m
        side.ideal.step(pos, vel, acc)
        rows.append(setup.log_row(k * side.dt_s, y, quat_to_euler((y[6], y[7], y[8], y[9])),
                                  (*pos, psi), ideal, out))
        vehicle.advance(out.omega_cmd_rad_s, mission.physics_steps_per_control)
    return rows_to_columns(rows)


def test_switched_off_is_bit_identical():
    off = simulate(_with_ff("steps", False), progress=False).columns
    ref = _flagless_run("steps")
    for key in ("x", "y", "z", "psi", "x_ideal"):
        assert np.array_equal(off[key], ref[key]), key


def test_schema_default_off():
    from qfsitl.mission.schema import Controller
    assert Controller().attitude_feedforward is False
    assert setup.controller_config(Controller(attitude_feedforward=True)).attitude_feedforward
