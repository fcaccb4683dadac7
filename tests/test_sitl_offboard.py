"""``qfsitl offboard`` against ``qfsitl vehicle``: real time, and the attitude-target output.

Tolerances are the paper's Fig. 2 figures as the missions state them (RMS <= 2 %, max <= 8 %
of the step, actual against the ideal response):

- real time (no lockstep: the vehicle is paced by the wall clock and holds the last
  command): the answer to state k may land after the vehicle advanced, i.e. one control
  period late, so the tolerances are doubled (missions/steps_short.yaml's check says so);
- ``--output attitude`` (position loop in the offboard, SET_ATTITUDE_TARGET; the vehicle's
  own MRP attitude loop closes attitude): the vehicle's loop is the same design (Theorem 1,
  gains placed on the sampled model at 4.24 Hz / zeta 1, the same mixer) with the same
  nominal parameters, so in lockstep the flight is the one of ``qfsitl simulate`` up to the
  float32 rounding of the quaternion and thrust on the wire: Fig. 2's tolerances hold as
  they stand, and the metrics agree with the in-process run to 1e-6 m.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

from qfsitl.mission import load_mission
from tests.conftest import flown
from tests.sitl import MISSIONS, assert_same_metrics, free_instance, run_offboard, vehicle

#: tier (see pyproject.toml): real processes on loopback
pytestmark = pytest.mark.sitl

FIG2_RMS, FIG2_MAX = 0.02, 0.08  # missions/steps.yaml: fractions of the 1 m step
REALTIME_RMS, REALTIME_MAX = 2 * FIG2_RMS, 2 * FIG2_MAX  # one period late: doubled
STEP_M = 1.0  # every step of steps.yaml and steps_short.yaml is 1 m
# wall-clock pacing: the vehicle never runs ahead of real time (it may fall behind on a slow
# machine, which this bound allows); 10 % covers the start-up of the offboard's clock
MAX_REALTIME_FACTOR = 1.1


def _rate_hz(mission: str) -> float:
    """The control rate of a shipped mission: one log row per period."""
    return load_mission(MISSIONS / mission).controller.rate_hz


def _csv_rows(path: Path) -> list[dict[str, float]]:
    """Every row of a timeseries.csv as floats; fails on a truncated or ragged file."""
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        rows = []
        for i, row in enumerate(reader, start=2):
            assert len(row) == len(header), f"{path}:{i}: {len(row)} fields, {len(header)} named"
            rows.append({k: float(v) for k, v in zip(header, row, strict=True)})
    assert rows, f"{path}: no rows"
    return rows


def test_realtime_short_steps_within_doubled_fig2(tmp_path: Path) -> None:
    """Wall-clock paced vehicle (last command held): steps_short.yaml within 2x Fig. 2."""
    n = free_instance()
    with vehicle(tmp_path, n, mission="steps_short.yaml", lockstep=False):
        rc, output, out = run_offboard(tmp_path, n, "steps_short.yaml", "--check",
                                       timeout_s=120.0)
    assert rc == 0, output
    m = json.loads((out / "metrics.json").read_text())
    assert m["complete"] and m["check"]["failures"] == [], output
    assert m["check"]["rms_fraction"] == REALTIME_RMS  # the mission states the doubled ones
    assert m["check"]["max_fraction"] == REALTIME_MAX
    for axis in "xz":
        a = m["axes"][axis]
        assert a["amplitude_m"] == pytest.approx(STEP_M)
        assert a["rms_fraction"] <= REALTIME_RMS, (axis, a)
        assert a["max_fraction"] <= REALTIME_MAX, (axis, a)
    # y has no step: its error against the ideal (a constant) is bounded by the same fraction
    assert m["axes"]["y"]["max_m"] <= REALTIME_MAX * STEP_M, m["axes"]["y"]
    assert m["sim_time_s"] == pytest.approx(20.0, abs=0.01)
    # real time, not lockstep: the flight took (at least about) its simulated duration
    assert m["real_time_factor"] <= MAX_REALTIME_FACTOR, m["real_time_factor"]
    rows = _csv_rows(out / "timeseries.csv")
    assert len(rows) == round(20.0 * _rate_hz("steps_short.yaml"))
    assert all(math.isfinite(r["x"]) and math.isfinite(r["z"]) for r in rows)


def test_attitude_output_fig2_steps(tmp_path: Path) -> None:
    """SET_ATTITUDE_TARGET, the vehicle's attitude loop: Fig. 2 within Fig. 2's tolerances."""
    n = free_instance()
    with vehicle(tmp_path, n):
        rc, output, out = run_offboard(tmp_path, n, "steps.yaml", "--output", "attitude",
                                       "--check", timeout_s=120.0)
    assert rc == 0, output
    m = json.loads((out / "metrics.json").read_text())
    assert m["mode"] == "offboard-attitude"
    assert m["complete"] and m["check"]["failures"] == [], output
    ref = flown("steps").metrics
    for axis in "xyz":
        a = m["axes"][axis]
        assert a["rms_fraction"] <= FIG2_RMS, (axis, a)
        assert a["max_fraction"] <= FIG2_MAX, (axis, a)
    assert_same_metrics(m, ref)
    assert m["yaw"]["rms_rad"] == pytest.approx(ref["yaw"]["rms_rad"], abs=1e-5)
    rows = _csv_rows(out / "timeseries.csv")
    assert len(rows) == round(60.0 * _rate_hz("steps.yaml"))
    # the position loop alone ran here: rotor commands are the vehicle's, logged as NaN
    assert all(math.isnan(r["U2"]) for r in rows[:10])
