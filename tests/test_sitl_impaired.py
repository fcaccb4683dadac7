"""Impaired links between real processes (UDP on 127.0.0.1): each process impairs what it
sends (``--link-*``), so giving both the options impairs both directions.

- Lockstep survives loss by resending: Fig. 2 (short: ``LOCKSTEP_MISSION``) at 20 % loss
  each way gives every row of the clean trajectory (``qfsitl simulate``'s, which a clean
  lockstep flight reproduces to float32 rounding: ``MAVLINK_METRIC_TOLERANCE_M``), and so
  does a flight whose datagrams are duplicated and reordered, where late copies of answers
  are dropped as stale.
- Real time at 20 % loss: with the whole loop over the link, at a delay its attitude loop
  tolerates (5 ms ± 2 ms each way; see docs/reliability.md, "Impaired links" for 10 and 20 ms), and
  with attitude closed on board (``--output attitude``) at 20 ms ± 2 ms each way: within
  twice Fig. 2's tolerances.
- A bad value is exit 2 with one line naming the option.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from qfsitl.mission import load_mission
from tests.conftest import flown
from tests.gcs import vehicle_counters
from tests.sitl import (
    MAVLINK_METRIC_TOLERANCE_M,
    MISSIONS,
    PATIENT,
    free_instance,
    one_line_error,
    run_offboard,
    stop,
    vehicle,
)
from tests.test_impairment import binomial_bound
from tests.test_sitl_run import sitl_run

#: tier (see pyproject.toml): real processes on loopback
pytestmark = pytest.mark.sitl

LOSS = 0.2
POSITIONS = ("x", "y", "z")
#: Fig. 2 short (20 s: the yaw, a horizontal and a vertical step, as in Fig. 2): a resend
#: costs 2 ms of wall time and a third of the periods need one at 20 % loss, so the full
#: 60 s mission takes a minute or more on a loaded machine (docs/reliability.md has its figures)
LOCKSTEP_MISSION = "steps_short"


def _binomial_ok(count: int, n: int, p: float) -> bool:
    return n > 0 and abs(count - p * n) <= binomial_bound(n, p)


def _columns(path: Path) -> dict[str, list[float]]:
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return {name: [float(r[i]) for r in rows[1:]] for i, name in enumerate(rows[0])}


def _assert_clean_trajectory(out: Path) -> None:
    """Every row of the flight is the clean flight's, to float32 rounding (none missing)."""
    ref = flown(LOCKSTEP_MISSION).columns
    got = _columns(out / "timeseries.csv")
    assert len(got["t"]) == len(ref["t"])
    for name in POSITIONS:
        worst = max(abs(a - b) for a, b in zip(got[name], ref[name], strict=True))
        assert worst <= MAVLINK_METRIC_TOLERANCE_M, (name, worst)


def _fly_lockstep(tmp_path: Path, *impairment: str) -> tuple[dict, dict]:
    """``LOCKSTEP_MISSION`` in lockstep with ``impairment`` on both processes: (vehicle
    counters, the offboard's metrics.json)."""
    n = free_instance()
    mission = f"{LOCKSTEP_MISSION}.yaml"
    with vehicle(tmp_path, n, *PATIENT, *impairment, mission=mission) as veh:
        rc, output, out = run_offboard(tmp_path, n, mission, "--lockstep", "--check",
                                       *impairment)
        stop(veh)
    assert rc == 0, output
    _assert_clean_trajectory(out)
    counters = vehicle_counters(tmp_path / "vehicle.log")
    # none in flight (the trajectory is the clean one); the one after the mission's end
    # needs PATIENT's 5 s, which the vehicle may not have waited before it was stopped
    assert counters["lockstep_timeouts"] <= 1, counters
    return counters, json.loads((out / "metrics.json").read_text())


def test_lockstep_at_20_percent_loss_flies_every_row_of_the_clean_flight(tmp_path: Path):
    counters, metrics = _fly_lockstep(tmp_path, "--link-loss", str(LOSS))
    assert counters["lockstep_resends"] > 0, counters
    sent = counters["impairment"]["offboard"]
    offboard = metrics["impairment"]
    for c in (sent, offboard):  # each side dropped its share of what it sent
        assert _binomial_ok(c["dropped"], c["submitted"], LOSS), c
    assert metrics["repeated_answers"] > 0, metrics  # lost answers, asked for again
    # the truth travels in its estimate's datagram: a loss cannot part them, so no answer
    # waits for a truth (two datagrams a period withheld hundreds at this loss)
    assert metrics["withheld_answers"] == 0, metrics
    assert metrics["complete"] and metrics["check"]["failures"] == []


def test_lockstep_with_duplicates_and_reordering_flies_the_clean_flight(tmp_path: Path):
    p = 0.2
    counters, metrics = _fly_lockstep(tmp_path, "--link-duplicate", str(p), "--link-reorder",
                                      str(p), "--link-jitter-ms", "1")
    for c in (counters["impairment"]["offboard"], metrics["impairment"]):
        assert _binomial_ok(c["duplicated"], c["submitted"], p), c
        assert c["reordered"] > 0 and c["dropped"] == 0, c
    # a copy of answer k that came after answer k + 1 did not replace it
    assert counters["stale_commands"] > 0, counters
    assert counters["refused_commands"] == 0, counters


@pytest.mark.parametrize(("output", "delay_ms"), [("actuators", 5), ("attitude", 20)])
def test_realtime_at_20_percent_loss_within_twice_fig2(tmp_path: Path, output: str,
                                                        delay_ms: int):
    """steps_short.yaml (20 s of wall clock) through ``qfsitl run --realtime``: the full loop
    over the link at the delay its attitude loop tolerates (5 ± 2 ms each way), and the
    position loop over the link, attitude closed on board, at the issue's 20 ± 2 ms."""
    nominal = load_mission(MISSIONS / "steps.yaml").check  # Fig. 2's tolerances
    n = free_instance()
    with sitl_run(tmp_path, n, MISSIONS / "steps_short.yaml", "--realtime", "--check",
                  "--output", output, "--link-loss", str(LOSS), "--link-delay-ms",
                  str(delay_ms), "--link-jitter-ms", "2") as run:
        rc = run.wait()
        assert rc == 0, run.output()
    m = json.loads((run.out / "metrics.json").read_text())
    assert m["complete"] and m["sim_time_s"] > 19.9
    for axis in ("x", "z"):  # the steps (y has none: its error is bounded below)
        a = m["axes"][axis]
        assert a["rms_fraction"] <= 2 * nominal.rms_fraction, (axis, a)
        assert a["max_fraction"] <= 2 * nominal.max_fraction, (axis, a)
    assert m["axes"]["y"]["max_m"] <= 2 * nominal.max_fraction * m["axes"]["x"]["amplitude_m"]
    counters = vehicle_counters(run.out / "vehicle.log")
    for c in (counters["impairment"]["offboard"], m["impairment"]):
        assert _binomial_ok(c["dropped"], c["submitted"], LOSS), c
        # jitter 2 ms under a longer delay: every datagram kept is delayed
        assert c["delayed"] == c["submitted"] - c["dropped"], c
    assert counters["lockstep_resends"] == 0  # real time: nothing to resend


def test_a_bad_impairment_value_is_exit_2_with_one_line_naming_it(capsys) -> None:
    mission = str(MISSIONS / "steps_short.yaml")
    n = str(free_instance())
    assert "--link-loss 1.5" in one_line_error(capsys, "vehicle", "--instance", n, "--no-telemetry",
                                                "--link-loss", "1.5")
    assert "--link-delay-ms nan" in one_line_error(capsys, "offboard", "--mission", mission,
                                                    "--instance", n, "--no-telemetry",
                                                    "--link-delay-ms", "nan")
    assert "--link-duplicate -0.1" in one_line_error(capsys, "run", "--mission", mission,
                                                      "--instance", n, "--no-telemetry",
                                                      "--link-duplicate", "-0.1")
    assert "--lockstep-resend-ms 600" in one_line_error(capsys, "vehicle", "--instance", n,
                                                         "--no-telemetry",
                                                         "--lockstep-resend-ms", "600")
