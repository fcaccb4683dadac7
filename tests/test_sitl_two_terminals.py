"""The two-terminal flow as a new user types it: ``qfsitl vehicle`` (no mission: on the ground
at home) and ``qfsitl offboard --mission FILE``, two processes started separately.

The offboard first flies the vehicle to the mission's start pose (the approach) and settles
there by the companion's rule (within 0.1 m, below 0.1 m/s, for 2 s), then flies the mission
from t = 0 and judges only that. What must hold:

- exit 0 and the mission's own check passes (its tolerances as the mission file states them:
  steps_short.yaml Fig. 2's doubled for real time, steps.yaml Fig. 2's in lockstep);
- the approach was flown from the ground (from z = 0, 1 m to the start) and ended settled,
  and ``metrics.json`` says so;
- the mission part equals the flight of ``qfsitl run`` (which gives the vehicle the start
  pose: no approach) within the same tolerances, axis by axis: the approach leaves the
  vehicle within the settle rule, not exactly at the start, and the sensor noise differs
  (the vehicle drew noise during the approach), so not to the last bit.
"""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

from qfsitl.analysis.timeseries import read_csv
from qfsitl.apps.offboard.approach import SETTLE_S, SettleRule
from qfsitl.mavlink.ports import LOOPBACK, gcs_port
from qfsitl.mission import load_mission
from tests.sitl import (
    MISSIONS,
    NO_PLOTS,
    PATIENT,
    free_instance,
    process,
    qfsitl,
    run_offboard,
    vehicle,
)

#: tier (see pyproject.toml once the tiers are in): real processes on loopback
pytestmark = pytest.mark.sitl

GROUND_Z_TOL_M = 0.01  # the estimate on the ground: 5 sigma of the 2 mm position noise
START_M = (0.0, 0.0, 1.0)  # both missions hover at z = 1 m at t = 0
PHASES = ("offboard: approach: from (", "offboard: settled at the start pose",
          "offboard: mission {name}: t = 0", "check passed")


def _qfsitl_run(tmp_path: Path, mission: str) -> Path:
    """``qfsitl run --mission`` (lockstep, the vehicle given the start pose); its out dir."""
    n = free_instance()
    out = tmp_path / "run_out"
    log = tmp_path / "run.log"
    args = qfsitl("run", "--mission", str(MISSIONS / mission), "--instance", str(n), "--out",
                  str(out), "--no-telemetry", "--quiet", *NO_PLOTS, "--gcs",
                  f"udp:{LOOPBACK}:{gcs_port(n)}")
    with process(args, log) as p:
        try:
            rc = p.wait(300.0)
        except subprocess.TimeoutExpired as exc:
            raise AssertionError("qfsitl run still running:\n" + log.read_text()) from exc
    assert rc == 0, log.read_text()
    m = json.loads((out / "metrics.json").read_text())
    assert m["approach"]["flown"] is False  # at the start pose already: no approach
    assert m["approach"]["duration_s"] == 0.0
    return out


def _assert_flown_from_the_ground(mission: str, rc: int, output: str, out: Path) -> dict:
    """Exit 0, the phases on the console in order, the check passed, the approach as flown."""
    assert rc == 0, output
    name = load_mission(MISSIONS / mission).name
    at = [output.find(p.format(name=name)) for p in PHASES]
    assert all(i >= 0 for i in at) and at == sorted(at), output
    m = json.loads((out / "metrics.json").read_text())
    assert m["complete"] and m["check"]["status"] == "passed", output
    assert m["check"]["failures"] == []
    a = m["approach"]
    assert a["flown"] is True
    assert abs(a["from_pos_m"][2]) < GROUND_Z_TOL_M  # it started on the ground
    assert a["distance_m"] == pytest.approx(math.dist(a["from_pos_m"], START_M))
    rule = SettleRule()
    assert a["settle_rule"] == {"pos_m": rule.pos_m, "vel_m_s": rule.vel_m_s,
                                "hold_s": rule.hold_s}
    assert a["duration_s"] >= a["reference_s"] + SETTLE_S - 0.01  # arrived, then 2 s still
    assert a["start_error_m"] < rule.pos_m and a["start_speed_m_s"] < rule.vel_m_s
    return m


def _assert_mission_part_equals_run(mission: str, out: Path, run_out: Path) -> None:
    """The two flights' positions differ, axis by axis, by no more than the mission's
    tolerances (RMS and max as fractions of the axis's step amplitude)."""
    check = load_mission(MISSIONS / mission).check
    two, run = read_csv(out / "timeseries.csv"), read_csv(run_out / "timeseries.csv")
    assert len(two["t"]) == len(run["t"])  # the whole mission, from t = 0, nothing more
    assert np.array_equal(two["t"], run["t"])
    assert two["t"][0] == 0.0
    compared = 0
    for axis in check.axes:
        amp = float(np.ptp(run[f"{axis}_ref"]))
        if amp <= 0.0:
            continue
        d = two[axis] - run[axis]
        rms, worst = float(np.sqrt(np.mean(d * d))), float(np.max(np.abs(d)))
        assert rms <= check.rms_fraction * amp, (axis, rms)
        assert worst <= check.max_fraction * amp, (axis, worst)
        compared += 1
    assert compared >= 2


def test_realtime_two_terminals_steps_short_from_the_ground(tmp_path: Path) -> None:
    """Both processes on the wall clock, the vehicle without a mission."""
    mission = "steps_short.yaml"
    n = free_instance()
    with vehicle(tmp_path, n, mission=None, lockstep=False):
        rc, output, out = run_offboard(tmp_path, n, mission, "--check", timeout_s=180.0)
    m = _assert_flown_from_the_ground(mission, rc, output, out)
    assert m["sim_time_s"] == pytest.approx(20.0, abs=0.01)  # the mission only
    _assert_mission_part_equals_run(mission, out, _qfsitl_run(tmp_path, mission))


def test_lockstep_two_terminals_steps_from_the_ground(tmp_path: Path) -> None:
    """Both started with ``--lockstep`` by hand, the vehicle without a mission."""
    mission = "steps.yaml"
    n = free_instance()
    with vehicle(tmp_path, n, *PATIENT, mission=None, lockstep=True):
        rc, output, out = run_offboard(tmp_path, n, mission, "--check", "--lockstep")
    m = _assert_flown_from_the_ground(mission, rc, output, out)
    assert m["sim_time_s"] == pytest.approx(60.0, abs=0.01)
    _assert_mission_part_equals_run(mission, out, _qfsitl_run(tmp_path, mission))
