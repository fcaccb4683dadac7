"""The paper's position loop as a companion computer flying a real flight stack, which closes
attitude with the paper's attitude design (sim_vehicle/bridge/tuning.py): Fig. 2
(``missions/steps.yaml``) flown by ``qfsitl run --stack STACK --attitude-steps`` as a user
runs it (the launcher makes the loopback-only network namespace, starts the stack's SITL
build, the bridged vehicle and the companion), with the telemetry recorded (``--record``).

One flight per stack (a module fixture) holds three claims:

- Fig. 2 within the paper's own tolerances (the mission's ``check``: RMS ≤ 2 %, max ≤ 8 % of
  the step on x, y and z). The ideal response assumes the paper's attitude loop (4.24 Hz,
  ζ 1); the stacks now realise it, so the paper's bounds apply unchanged.
- The stack's attitude loop, identified by the step experiment through the stack, is the
  design seen through the stack's cascade and the loops its setpoint takes to reach it,
  within the tolerance the companion's answer time implies
  (``qfsitl.compose.paper.stack_attitude_prediction``, derived there). Through PX4 the
  cascade is the one its own log shows for each step (``qfsitl.compose.px4_cascade``: on a
  loaded machine EKF2 runs a loop behind and the read comes a loop late, and the loop
  identified moves with them, 3.59 → 3.15 Hz).
- The recording of the bridged vehicle's truth, joined with the companion's reference by
  time, reports the same flight as the companion's own log (the stack's estimate) up to the
  stack's estimation error.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from qfsitl.compose.blocks import vehicle_params
from qfsitl.compose.paper import (
    read_window,
    stack_attitude_prediction,
    stack_loop,
    step_path_of,
)
from qfsitl.mission import load_mission
from sim_vehicle.bridge.rates import DEFAULT_STACK_RATES, STACK_RATE_PROFILES
from tests.flightstacks.runner import free_instance, skip_reason
from tests.sitl import MISSIONS, NO_PLOTS, qfsitl

#: tier (see pyproject.toml): real PX4 / ArduCopter SITL builds
pytestmark = pytest.mark.stack

#: Flown at the default speed, as fast as stack, bridge and companion go (no --stack-speed):
#: the companion reads only the ids it needs, has every other stream stopped, and flies the
#: newest estimate of whatever arrived (tests/test_companion_drain.py), so it keeps up with
#: an uncapped stack (before: pymavlink on every message, PX4 had to be paced at 1x).
WALL_LIMIT_S = 480.0
#: the paper's tolerances: Fig. 2's own mission check
PAPER = load_mission(MISSIONS / "steps.yaml")
#: truth (recording) vs the stack's estimate (companion log), difference of the RMS errors
#: per axis [m]: seen 0.1-1.4 cm horizontally and 0.05-4.5 cm in height (PX4's EKF height
#: from baro and GPS wanders by centimetres on a loaded machine); a recording joined at the
#: wrong times (a clock offset) would be off by tens of centimetres on the 1 m steps
ESTIMATE_RMS_TOL_M = 0.10
#: the yaw step (60°) at the end of the flight: the paper's settled-yaw tolerance (0.01 rad)
#: is for its noise-free attitude; the stack's yaw estimate wanders with the magnetometer
YAW_END_TOL_DEG = 3.0


@pytest.fixture(scope="module", params=["ardupilot", "px4"])
def flight(request, tmp_path_factory) -> tuple[str, Path, subprocess.CompletedProcess]:
    """Fig. 2 with the attitude step experiment through ``stack``, recorded."""
    stack = request.param
    reason = skip_reason(stack)
    if reason:
        pytest.skip(reason)
    out = tmp_path_factory.mktemp(f"fig2-{stack}") / stack
    r = subprocess.run(
        qfsitl("run", "--stack", stack, "--instance", str(free_instance(stack, first=3)),
               "--mission", str(MISSIONS / "steps.yaml"),
               "--attitude-steps", "--out", str(out), "--record", str(out / "run.mcap"),
               "--name", f"companion-{stack}", "--quiet", *NO_PLOTS),
        capture_output=True, text=True, timeout=WALL_LIMIT_S, check=False)
    return stack, out, r


def _metrics(flight: tuple[str, Path, subprocess.CompletedProcess]) -> dict:
    stack, out, r = flight
    log = r.stdout[-3000:] + r.stderr[-2000:]
    metrics_file = out / "metrics.json"
    assert metrics_file.exists(), log
    m = json.loads(metrics_file.read_text())
    assert m["complete"] and m["mode"] == f"companion-{stack}", log
    return m


def test_fig2_through_a_real_stack_within_the_paper_s_tolerances(flight) -> None:
    stack, out, r = flight
    m = _metrics(flight)
    log = r.stdout[-3000:] + r.stderr[-2000:]
    assert m["sim_time_s"] >= PAPER.duration_s - 0.1, log
    for axis in PAPER.check.axes:
        a = m["axes"][axis]
        assert a["rms_fraction"] <= PAPER.check.rms_fraction, (stack, axis, a)
        assert a["max_fraction"] <= PAPER.check.max_fraction, (stack, axis, a)
    cols = np.genfromtxt(out / "timeseries.csv", delimiter=",", names=True)
    end = cols["t"] >= cols["t"][-1] - 2.0
    yaw_err = np.degrees(np.abs(cols["psi"][end] - cols["psi_ref"][end]))
    assert yaw_err.max() <= YAW_END_TOL_DEG, log
    assert r.returncode == 0, log
    # the recording: plots and a report of the truth, agreeing with the estimate's log
    mcap = out / "run.mcap"
    rep = subprocess.run(qfsitl("report", str(mcap), "--json"), capture_output=True, text=True,
                         timeout=120, check=False)
    assert rep.returncode == 0, rep.stdout + rep.stderr
    recorded = json.loads(rep.stdout)
    assert recorded["mission"] == m["mission"] and recorded["sim_time_s"] >= 59.0
    for axis in "xyz":
        diff = abs(recorded["axes"][axis]["rms_m"] - m["axes"][axis]["rms_m"])
        assert diff <= ESTIMATE_RMS_TOL_M, (axis, recorded["axes"][axis], m["axes"][axis])
    plots = subprocess.run(qfsitl("plot", str(mcap), "--out", str(out / "plots")),
                           capture_output=True, text=True, timeout=120, check=False)
    assert plots.returncode == 0 and (out / "plots" / "overview.png").stat().st_size > 10_000


def test_attitude_loop_through_a_real_stack_is_the_design(flight) -> None:
    """Roll, pitch and yaw steps through the stack identify as the paper's design seen
    through the stack's cascade and setpoint path (prediction and tolerance derived in
    ``stack_attitude_prediction``); the stacks' stock tuning (PX4 angle P 4 behind a 50 rad/s
    reference model, ArduCopter's 0.15 s input shaping) identifies far outside it."""
    stack, _, _ = flight
    m = _metrics(flight)
    steps = m.get("attitude_steps", [])
    assert [s["axis"] for s in steps] == ["phi", "theta", "psi"], steps
    d = PAPER.controller.attitude
    rates = STACK_RATE_PROFILES[DEFAULT_STACK_RATES]  # run --stack flies the default rates
    paths = [step_path_of(s) for s in steps]
    # through PX4 its log places the steps (read, cascade), which a loaded machine moves; a
    # step may go unplaced (the logger missed a sample at its jump), not two of the three
    placed = sum(p is not None for p in paths)
    assert placed >= 2 if stack == "px4" else placed == 0, (stack, steps)
    window = read_window(stack_loop(stack, rates), m["rate_hz"])
    for s, path in zip(steps, paths, strict=True):
        # the read within what the stack's sending and the companion's period allow: later,
        # the host held a thread of the stack (the experiment disturbed, not the design)
        assert path is None or window[0] <= path[0] <= window[1], (s["px4_path"], window)
        hz, zeta, tol = stack_attitude_prediction(
            d.natural_frequency_hz, d.damping, m["rate_hz"], stack,
            vehicle_params(PAPER).motor_time_constant_s, rates, path)
        seen = (stack, s["axis"], s["identified_hz"], s["identified_zeta"], s.get("px4_path"),
                "predicted", hz, zeta, tol)
        assert abs(s["identified_hz"] - hz) <= tol * hz, seen
        assert abs(s["identified_zeta"] - zeta) <= tol * zeta, seen
