"""A real lockstep flight whose offboard is SIGKILLed mid-flight (issue 23): its streamed
timeseries (CSV, and Parquet: parts and a journal) reads, every period from t = 0 without
a gap, as far as it got, and ``qfsitl report`` takes the output directory as it is. Every
process is stopped by its pid at the end, also when the test fails."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import numpy as np
import pytest

from qfsitl.analysis.log_file import read_timeseries, timeseries_path
from qfsitl.analysis.timeseries import COLUMNS
from qfsitl.mission import load_mission
from tests.sitl import (
    INTERRUPTIBLE,
    NO_PLOTS,
    PATIENT,
    ROOT,
    free_instance,
    process,
    qfsitl,
    stop,
    vehicle,
)

#: tier (see pyproject.toml): real processes on loopback
pytestmark = pytest.mark.sitl

MISSION = ROOT / "tests" / "missions" / "hold_1m.yaml"  # 120 s: tens of wall seconds
DT_S = 1.0 / load_mission(MISSION).controller.rate_hz  # its control period
KILL_AT_S = 3.0  # simulated seconds on disk before the kill


def _rows(path) -> int:
    try:
        return len(read_timeseries(path)["t"])
    except (OSError, ValueError):
        return 0


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_a_killed_offboard_leaves_its_log_readable_up_to_where_it_got(tmp_path, fmt):
    n = free_instance()
    out = tmp_path / "out"
    log = timeseries_path(out, fmt)
    args = qfsitl("offboard", "--mission", str(MISSION), "--instance", str(n), "--out",
                  str(out), "--no-telemetry", "--quiet", *NO_PLOTS, "--lockstep", "--format",
                  fmt)
    with vehicle(tmp_path, n, *PATIENT, *INTERRUPTIBLE, mission=str(MISSION)) as veh:
        with process(args, tmp_path / "offboard.log") as off:
            deadline = time.monotonic() + 180
            while _rows(log) * DT_S < KILL_AT_S:  # streamed: on disk while it flies
                assert off.poll() is None, (tmp_path / "offboard.log").read_text()
                assert time.monotonic() < deadline, "the log did not grow"
                time.sleep(0.1)
            before = _rows(log)
            os.kill(off.pid, signal.SIGKILL)
            assert off.wait(10) == -signal.SIGKILL
        stop(veh)
    assert not (out / "metrics.json").exists()  # killed: it never came to write its files
    if fmt == "parquet":  # killed: no last part written, the journal holds the rest
        assert list(log.glob("_tail-*.arrows"))
    cols = read_timeseries(log)
    assert list(cols) == list(COLUMNS)
    t = cols["t"]
    assert len(t) >= before and len(t) * DT_S < 120.0  # what was on disk, not the whole flight
    # every period from 0, none missing, none twice (9 digits: exact at these times)
    assert np.array_equal(np.round(t / DT_S), np.arange(len(t)))
    assert np.all(np.isfinite(cols["z"])) and abs(cols["z"][-1] - 1.0) < 0.05  # hovering
    report = subprocess.run(qfsitl("report", str(out), "--json"), capture_output=True,
                            text=True, timeout=120, cwd=ROOT)
    assert report.returncode == 0, report.stderr
    metrics = json.loads(report.stdout)
    assert metrics["sim_time_s"] == pytest.approx(len(t) * DT_S, abs=1e-9)
    assert metrics["axes"]["z"]["rms_m"] < 0.01  # a hover at 1 m
