"""The real flight stacks fly the paper's quadrotor through the bridges, from a pymavlink GCS.

Each test runs ``tests.flightstacks.scenario`` inside a loopback-only network namespace (the
stacks bind every interface): the bridged vehicle (``qfsitl vehicle --bridge STACK``), the
stack's SITL build from ``$QFSITL_FLIGHTSTACKS`` (default ``/opt/flightstacks``) with the
parameter file shipped in ``sim_vehicle/data/``, and a ground station. Skipped, with the
reason, where the build or a namespace is missing.

What is measured (the issue's ±0.2 m): the **true** position of the vehicle — the bridge's
state as the stack hands it back (ArduPilot SIM_STATE, PX4 its HIL_STATE_QUATERNION ground
truth) — over a 10 s window of simulated time that starts when the true height first comes
within 5 cm of the 2 m target: |height − 2 m| ≤ 0.2 m and the horizontal distance from the
window's first position ≤ 0.2 m (measured on the 2-core machine: |dz| ≤ 6 cm, of which the
first 5 cm are the window's opening, and ≤ 6 cm horizontally, on both stacks; see
``bench/bridge.py``). The stack's own estimate (LOCAL_POSITION_NED) is reported
beside it. Time limits are in simulated time; both stacks run faster than real time (the
bridge is their clock: ArduPilot ``--speedup``, PX4 lockstep with PX4_SIM_SPEED_FACTOR).
"""

from __future__ import annotations

import pytest

from tests.flightstacks.runner import run_scenario, skip_reason, summary

#: tier (see pyproject.toml): real PX4 / ArduCopter SITL builds
pytestmark = pytest.mark.stack

ALT_M = 2.0
HOLD_S = 10.0
HOLD_TOL_M = 0.2  # the issue's ±0.2 m, on the true position
# speed-ups that the 2-core CI machine sustains (stack, bridge and GCS share its cores)
AP_SPEEDUP = 8.0
PX4_SPEEDUP = 8.0
# wall-clock limit per flight: generous against the ~30-60 s they take
# (docs/flight-stacks.md, bench/bridge.py)
WALL_LIMIT_S = 180.0


def _fly(stack: str, tmp_path, speedup: float, *extra: str) -> dict:
    reason = skip_reason(stack)
    if reason:
        pytest.skip(reason)
    r = run_scenario(stack, tmp_path / stack, speedup=speedup, timeout_s=WALL_LIMIT_S,
                     extra=("--alt", f"{ALT_M:g}", "--hold", f"{HOLD_S:g}", *extra))
    assert r.get("ok"), summary(r)
    return r


def _check_hold(r: dict) -> None:
    hold = r["hold"]
    msg = summary(r)
    assert hold["samples"] >= 5 * HOLD_S, msg  # truth streamed at 20 Hz (≥ 5 Hz kept)
    assert hold["armed_throughout"], msg
    assert hold["max_dz_m"] <= HOLD_TOL_M, msg
    assert hold["max_horiz_from_start_m"] <= HOLD_TOL_M, msg
    assert r["landed_truth_m"][2] < 0.05, msg  # on the ground when it disarmed


def test_arducopter_guided_takeoff_hold_land(tmp_path) -> None:
    """ArduCopter: pre-arm OK and EKF on GPS, GUIDED, arm, NAV_TAKEOFF 2 m, hold 10 s within
    ±0.2 m, LAND mode, disarms by itself."""
    r = _fly("ardupilot", tmp_path, AP_SPEEDUP)
    msg = summary(r)
    assert r["hold"]["guided"], msg
    assert r["t_ready_s"] <= 90.0, msg  # seen with stub physics: pre-arm 23 s, GPS 41 s
    assert r["climb_s"] <= 15.0, msg  # measured 4.2-4.4 s
    assert abs(r["hover_thrust_learned"] - 0.1892) < 0.01, msg  # the thrust model holds
    _check_hold(r)


def test_px4_takeoff_loiter_land(tmp_path) -> None:
    """PX4: EKF with a global position and pre-arm checks passed, arm, NAV_TAKEOFF to
    MIS_TAKEOFF_ALT 2 m, AUTO.LOITER 10 s within ±0.2 m, NAV_LAND, disarms by itself."""
    r = _fly("px4", tmp_path, PX4_SPEEDUP)
    msg = summary(r)
    assert r["hold"]["loiter"], msg
    assert r["t_ready_s"] <= 30.0, msg  # measured 4.3-5.4 s
    assert r["climb_s"] <= 25.0, msg  # measured 9-11 s: PX4 ramps up, then eases in
    assert "Preflight check: OK" in r.get("px4_check_before_arm", ""), msg
    assert "hover_thrust: 0.18" in r.get("px4_hover_thrust_estimate", ""), msg  # 0.189
    _check_hold(r)
