"""The paper's position loop as a companion computer flying a real flight stack, which closes
attitude: the Fig. 2 steps (short: a 1 m x step at yaw 60° and a 1 m z step) flown by
``qfsitl run --stack STACK`` as a user runs it (the launcher makes the loopback-only network
namespace, starts the stack's SITL build, the bridged vehicle and the companion), with the
telemetry recorded (``--record``): the recording of the bridged vehicle's truth, joined with
the companion's reference by time, reports the same flight as the companion's own log (which
holds the stack's estimate) up to the stack's estimation error.

Tolerances. The ideal response is the paper's designed linear loop, which assumes the paper's
attitude loop (4.24 Hz, ζ 1). Here the stack's own attitude controller closes attitude, with
its input shaping and rate limits: its lag costs the position loop phase, so x overshoots
and lags the ideal (the yaw step is also flown by the stack's yaw controller). What was
measured on this machine (docs/flight-stacks.md), as fractions of the 1 m step:
ArduCopter x RMS 4.0 % / max 18.3 %, z 0.8 % / 1.7 %, y within 4 cm; PX4 x 3.5 % / 15.7 %,
z 0.8 % / 3.0 %, y within 2 cm. The bounds below are those figures with a margin of about 1.5
for run-to-run spread (the stacks' timing is not deterministic). z has tight bounds: vertical
thrust does not go through the stack's attitude loop, so a wrong thrust model (e.g.
ArduCopter's air-density compensation, see qfsitl/runtime/flightstacks.py) shows there first.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from tests.flightstacks.runner import free_instance, skip_reason
from tests.sitl import MISSIONS, qfsitl

#: tier (see pyproject.toml): real PX4 / ArduCopter SITL builds
pytestmark = pytest.mark.stack

#: Flown at the default speed, as fast as stack, bridge and companion go (no --stack-speed):
#: the companion reads only the ids it needs, has every other stream stopped, and flies the
#: newest estimate of whatever arrived (tests/test_companion_drain.py), so it keeps up with
#: an uncapped stack (before: pymavlink on every message, PX4 had to be paced at 1x).
WALL_LIMIT_S = 420.0
#: per stack: (RMS, max) of actual - ideal as fractions of the 1 m step per axis; y in m
BOUNDS = {
    "ardupilot": {"x": (0.06, 0.28), "z": (0.013, 0.026)},
    "px4": {"x": (0.053, 0.24), "z": (0.013, 0.045)},
}
Y_MAX_M = {"ardupilot": 0.06, "px4": 0.03}
#: truth (recording) vs the stack's estimate (companion log), difference of the RMS errors
#: per axis [m]: seen 0.1-1.4 cm horizontally and 0.05-4.5 cm in height (PX4's EKF height
#: from baro and GPS wanders by centimetres on a loaded machine); a recording joined at the
#: wrong times (a clock offset) would be off by tens of centimetres on the 1 m steps
ESTIMATE_RMS_TOL_M = 0.10
YAW_END_TOL_DEG = 3.0


@pytest.mark.parametrize("stack", ["ardupilot", "px4"])
def test_fig2_steps_through_a_real_stack(stack: str, tmp_path: Path) -> None:
    reason = skip_reason(stack)
    if reason:
        pytest.skip(reason)
    out = tmp_path / stack
    mcap = out / "run.mcap"
    r = subprocess.run(
        qfsitl("run", "--stack", stack, "--instance", str(free_instance(stack, first=3)),
               "--mission",
               str(MISSIONS / "steps_short.yaml"), "--out", str(out), "--record", str(mcap),
               "--name", f"companion-{stack}", "--quiet"),
        capture_output=True, text=True, timeout=WALL_LIMIT_S, check=False)
    log = r.stdout[-3000:] + r.stderr[-2000:]
    metrics_file = out / "metrics.json"
    assert metrics_file.exists(), log
    m = json.loads(metrics_file.read_text())
    assert m["complete"] and m["mode"] == f"companion-{stack}", log
    assert m["sim_time_s"] >= 19.9, log
    for axis, (rms, mx) in BOUNDS[stack].items():
        a = m["axes"][axis]
        assert a["rms_fraction"] <= rms and a["max_fraction"] <= mx, (axis, a, log)
    assert m["axes"]["y"]["max_m"] <= Y_MAX_M[stack], (m["axes"]["y"], log)
    cols = np.genfromtxt(out / "timeseries.csv", delimiter=",", names=True)
    end = cols["t"] >= cols["t"][-1] - 2.0
    yaw_err = np.degrees(np.abs(cols["psi"][end] - cols["psi_ref"][end]))
    assert yaw_err.max() <= YAW_END_TOL_DEG, log
    assert r.returncode == 0, log
    # the recording: plots and a report of the truth, agreeing with the estimate's log
    rep = subprocess.run(qfsitl("report", str(mcap), "--json"), capture_output=True, text=True,
                         timeout=120, check=False)
    assert rep.returncode == 0, rep.stdout + rep.stderr
    recorded = json.loads(rep.stdout)
    assert recorded["mission"] == m["mission"] and recorded["sim_time_s"] >= 19.0
    for axis in "xyz":
        diff = abs(recorded["axes"][axis]["rms_m"] - m["axes"][axis]["rms_m"])
        assert diff <= ESTIMATE_RMS_TOL_M, (axis, recorded["axes"][axis], m["axes"][axis])
    plots = subprocess.run(qfsitl("plot", str(mcap), "--out", str(out / "plots")),
                           capture_output=True, text=True, timeout=120, check=False)
    assert plots.returncode == 0 and (out / "plots" / "overview.png").stat().st_size > 10_000
