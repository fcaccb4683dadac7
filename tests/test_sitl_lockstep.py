"""Lockstep through two processes gives the in-process result (Fig. 2 through MAVLink),
the vehicle's and the offboard's periods compiled (``sim_vehicle.lockstep_period``,
``qfsitl.apps.offboard.compiled_period``)."""

from __future__ import annotations

import json

import pytest

from sim_vehicle.pace import BEHIND_S
from tests.conftest import flown
from tests.gcs import vehicle_counters
from tests.sitl import (
    assert_same_metrics,
    free_instance,
    run_offboard,
    vehicle,
)

#: tier (see pyproject.toml): real processes on loopback
pytestmark = pytest.mark.sitl


def test_lockstep_steps_equals_simulate(tmp_path):
    n = free_instance()
    with vehicle(tmp_path, n):
        rc, output, out = run_offboard(tmp_path, n, "steps.yaml", "--check", plots=True)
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


#: ``qfsitl vehicle --lockstep-speed`` below: steps_short.yaml's 20 s last >= 4 wall s
LOCKSTEP_SPEED = 5.0


def test_a_lockstep_held_to_a_speed_runs_no_faster_and_flies_the_same(tmp_path):
    """``--lockstep-speed F``: no faster than F x real time (a person watching in a ground
    station), and the same flight, the answers still flown by the compiled period (which
    holds each state until it is due before it sends it)."""
    n = free_instance()
    with vehicle(tmp_path, n, "--lockstep-speed", f"{LOCKSTEP_SPEED:g}",
                 mission="steps_short.yaml"):
        rc, output, out = run_offboard(tmp_path, n, "steps_short.yaml", "--check")
    assert rc == 0, output
    counters = vehicle_counters(tmp_path / "vehicle.log")
    assert counters["compiled_answers"] >= counters["periods"] // 2, counters  # held too
    assert counters["lockstep_paced_ms"] > 0, counters
    sitl = json.loads((out / "metrics.json").read_text())
    # the pace's origin is the first lockstep period, before the offboard's window; a clock
    # behind the pace by less than BEHIND_S may catch that up, so the window can be that much
    # shorter than its simulated time / F, never more
    sim_s = sitl["sim_time_s"]
    assert sitl["real_time_factor"] <= sim_s / (sim_s / LOCKSTEP_SPEED - BEHIND_S), sitl
    assert_same_metrics(sitl, flown("steps_short").metrics)

