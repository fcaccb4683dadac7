"""Lockstep through two processes gives the in-process result (Fig. 2 through MAVLink)."""

from __future__ import annotations

import json

import pytest

from tests.conftest import flown
from tests.sitl import free_instance, run_offboard, vehicle

# MAVLink carries the estimate and the commands as float32 (relative resolution 6e-8), so
# the two runs differ by rounding only: metrics agree to 1e-6 m.
METRIC_TOLERANCE_M = 1e-6


def test_lockstep_steps_equals_simulate(tmp_path):
    n = free_instance()
    with vehicle(tmp_path, n):
        rc, output, out = run_offboard(tmp_path, n, "steps.yaml", "--check")
    assert rc == 0, output
    sitl = json.loads((out / "metrics.json").read_text())
    ref = flown("steps").metrics
    for axis in "xyz":
        for key in ("rms_m", "max_m", "steady_state_error_m"):
            assert sitl["axes"][axis][key] == pytest.approx(ref["axes"][axis][key],
                                                            abs=METRIC_TOLERANCE_M), (axis, key)
        assert sitl["axes"][axis]["rms_fraction"] <= 0.02
        assert sitl["axes"][axis]["max_fraction"] <= 0.08
    assert sitl["complete"] and sitl["check"]["failures"] == []
    for name in ("timeseries.csv", "x.png", "y.png", "z.png", "psi.png"):
        assert (out / name).stat().st_size > 0
