"""Lockstep through two processes gives the in-process result (Fig. 2 through MAVLink),
the vehicle's and the offboard's periods compiled (``sim_vehicle.lockstep_period``,
``qfsitl.apps.offboard.compiled_period``)."""

from __future__ import annotations

import argparse
import json

import pytest

from qfsitl.apps import run as launcher
from sim_vehicle.pace import BEHIND_S
from tests.conftest import flown
from tests.gcs import vehicle_counters
from tests.sitl import (
    assert_same_metrics,
    free_instance,
    one_line_error,
    run_offboard,
    vehicle,
)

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


#: ``qfsitl vehicle --lockstep-speed`` below: steps_short.yaml's 20 s last >= 4 wall s
LOCKSTEP_SPEED = 5.0


def test_a_lockstep_held_to_a_speed_runs_no_faster_and_flies_the_same(tmp_path):
    """``--lockstep-speed F``: no faster than F x real time (a person watching in a ground
    station), and the same flight, answered the Python way (the hold comes before each
    state goes out, which the compiled period's call would send at once)."""
    n = free_instance()
    with vehicle(tmp_path, n, "--lockstep-speed", f"{LOCKSTEP_SPEED:g}",
                 mission="steps_short.yaml"):
        rc, output, out = run_offboard(tmp_path, n, "steps_short.yaml", "--check")
    assert rc == 0, output
    counters = vehicle_counters(tmp_path / "vehicle.log")
    assert counters["compiled_answers"] == 0, counters
    assert counters["lockstep_paced_ms"] > 0, counters
    sitl = json.loads((out / "metrics.json").read_text())
    # the pace's origin is the vehicle's first period, before the offboard's window; a clock
    # behind the pace by less than BEHIND_S may catch that up, so the window can be that much
    # shorter than its simulated time / F, never more
    sim_s = sitl["sim_time_s"]
    assert sitl["real_time_factor"] <= sim_s / (sim_s / LOCKSTEP_SPEED - BEHIND_S), sitl
    assert_same_metrics(sitl, flown("steps_short").metrics)


def _run_args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    launcher.register(parser.add_subparsers())
    return parser.parse_args(["run", "--mission", "missions/steps_short.yaml", *argv])


def test_run_speed_caps_the_lockstep_or_paces_real_time() -> None:
    def vehicle_of(*argv: str) -> list[str]:
        return launcher.vehicle_command(_run_args(*argv))

    assert "--lockstep-speed" not in vehicle_of() and "--speed" not in vehicle_of()
    cmd = vehicle_of("--speed", "5")
    assert "--lockstep" in cmd and cmd[cmd.index("--lockstep-speed") + 1] == "5.0"
    for argv, speed in ((["--realtime"], "1.0"), (["--realtime", "--speed", "2"], "2.0")):
        cmd = vehicle_of(*argv)
        assert "--lockstep" not in cmd and "--lockstep-speed" not in cmd
        assert cmd[cmd.index("--speed") + 1] == speed


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf"])
def test_a_bad_speed_is_exit_2_with_one_line_naming_it(capsys, value: str) -> None:
    n = str(free_instance())
    mission = "missions/steps_short.yaml"
    for args, flag in ((("vehicle", "--lockstep", "--lockstep-speed", value), "--lockstep-speed"),
                       (("vehicle", "--speed", value), "--speed"),
                       (("run", "--mission", mission, "--speed", value), "--speed")):
        line = one_line_error(capsys, *args, "--instance", n, "--no-telemetry")
        assert f"{flag} {float(value)}" in line, line
