"""The opt-in trace of the lockstep's period (``sim_vehicle.period_trace``): off, a stamp
writes nothing; on, each process writes its notes at exit, and the merged timeline gives
the whole periods only."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from sim_vehicle import period_trace

ROOT = Path(__file__).resolve().parents[1]


def test_whole_periods_only_in_the_order_of_the_critical_path() -> None:
    def period(t0: int, order: str = "ASREQB") -> list[tuple[int, str]]:
        return [(t0 + 10 * i, p) for i, p in enumerate(order)]

    notes = (period(0) + period(100, "ASRQB")  # the offboard's answer not noted: left out
             + period(200) + [(205, "R")]  # another datagram's read: no new point
             + period(300, "ASERQB")  # out of order
             + period(400) + [(500, "A")])
    whole = period_trace.periods(list(reversed(notes)))  # merged files: sorted by time
    assert [p["A"] for p in whole] == [0, 200, 400]
    assert whole[0] == {"A": 0, "S": 10, "R": 20, "E": 30, "Q": 40, "B": 50, "A+": 100}
    assert whole[2]["A+"] == 500


@pytest.mark.slow  # fresh interpreters
def test_off_by_default_and_written_at_exit_when_asked(tmp_path) -> None:
    env = {k: v for k, v in os.environ.items() if k != period_trace.ENV}
    code = ("from sim_vehicle.period_trace import tracer\n"
            "stamp = tracer('vehicle'); assert tracer('vehicle') is stamp\n"
            "stamp('A'); stamp('S')\n")
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, check=True, timeout=60)
    assert list(tmp_path.iterdir()) == []
    trace = tmp_path / "trace"
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True, timeout=60,
                   env={**env, period_trace.ENV: str(trace)})
    notes = period_trace.read(str(trace), "vehicle")
    assert [p for _, p in notes] == ["A", "S"] and notes[0][0] <= notes[1][0]
