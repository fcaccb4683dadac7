"""Lockstep through two processes gives the in-process result (Fig. 2 through MAVLink),
the vehicle's and the offboard's periods compiled (``sim_vehicle.lockstep_period``,
``qfsitl.apps.offboard.compiled_period``)."""

from __future__ import annotations

import json

import pytest

from tests.conftest import flown
from tests.gcs import vehicle_counters
from tests.sitl import assert_same_metrics, free_instance, run_offboard, vehicle

#: tier (see pyproject.toml): real processes on loopback
pytestmark = pytest.mark.sitl


def test_lockstep_steps_equals_simulate(tmp_path):
    n = free_instance()
    with vehicle(tmp_path, n):
        rc, output, out = run_offboard(tmp_path, n, "steps.yaml", "--check")
    assert rc == 0, output
    # the answers were flown by the compiled period (sim_vehicle/lockstep_period.py), the
    # rest (preflight, a late answer the Python path takes as before) the Python way
    counters = vehicle_counters(tmp_path / "vehicle.log")
    assert counters["compiled_answers"] >= counters["periods"] // 2, counters
    sitl = json.loads((out / "metrics.json").read_text())
    # ... and the offboard's (qfsitl/apps/offboard/compiled_period.py)
    assert sitl["compiled_answers"] >= counters["periods"] // 2, sitl
    ref = flown("steps").metrics
    assert_same_metrics(sitl, ref)
    for axis in "xyz":
        assert sitl["axes"][axis]["rms_fraction"] <= 0.02
        assert sitl["axes"][axis]["max_fraction"] <= 0.08
    assert sitl["complete"] and sitl["check"]["failures"] == []
    for name in ("timeseries.csv", "x.png", "y.png", "z.png", "psi.png"):
        assert (out / name).stat().st_size > 0
