"""The companion in the lockstep (``sim_vehicle.bridge.companion_gate``): Fig. 2 flown by
``qfsitl run --stack STACK`` at the default speed on a deliberately loaded machine (CPU
burners beside it, one per core at the flight's own priority) comes out as on an idle one.

Without the gate the companion, on the wall clock, falls behind the stack under load: it
skips estimates (it flies the newest of a backlog) and answers late in simulated time, and
the closed loop changes with the machine's load (PX4 Fig. 2 z error 9.3 % of the step under
load avg 4-8, against ≈ 2 % idle). With it, the simulated clock never runs more than
``GATE_AHEAD_PERIODS`` (1.5) control periods ahead of the companion's newest answer, so:

- the paper's tolerances hold (the mission's check: RMS ≤ 2 %, max ≤ 8 % of the step);
- no mission estimate is skipped (the companion's own count): while answer k is out, the
  clock is held short of estimate k + 1 (1.5 periods past estimate k − 1);
- no answer lagged its estimate by more than the bound (the vehicle's ``gate_max_lag_ms``,
  on the stack's clock): the clock stops 1.5 periods past the previous answered estimate
  (plus at most a quarter period a waiting companion gives it), so an answer's lag is at
  most that less the interval between the two estimates, below 1.5 periods for any interval
  above a quarter period (seen ≤ 20 ms: half a period plus the stamps' jitter). No gate
  timeout (a timeout is the gate letting go).

``--companion-gate watch`` (the gate counts the lags, never holds) fails the lag claims on
this loaded machine: seen PX4 105-550 mission estimates skipped and lags up to 60-76 ms,
ArduCopter 11-18 skipped and lags up to 28-43 ms, with 2-4 burners; the tolerances alone
held there (PX4 max 6.0 % at worst).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from qfsitl.mission import load_mission
from qfsitl.runtime.options import STACK_RATE_HZ
from sim_vehicle.bridge.companion_gate import GATE_AHEAD_PERIODS
from tests.flightstacks.launch import bridge_counters
from tests.flightstacks.runner import free_instance, skip_reason
from tests.sitl import MISSIONS, NO_PLOTS, qfsitl

#: tier (see pyproject.toml): real PX4 / ArduCopter SITL builds
pytestmark = pytest.mark.stack

PAPER = load_mission(MISSIONS / "steps.yaml")
WALL_LIMIT_S = 600.0
#: the gate's bound [ms]: the clock at most this far ahead of the newest answered estimate
LIMIT_MS = GATE_AHEAD_PERIODS * 1e3 / STACK_RATE_HZ
#: CPU burners: one per core, as busy as the flight's own processes (nice 0)
BURNERS = max(2, os.cpu_count() or 2)


@pytest.fixture(scope="module")
def load() -> Iterator[list[subprocess.Popen]]:
    """Busy loops beside the flights, stopped by their pids at the end."""
    procs = [subprocess.Popen(["nice", "-n", "0", sys.executable, "-c", "while True: pass"])
             for _ in range(BURNERS)]
    try:
        yield procs
    finally:
        for p in procs:
            p.kill()
            p.wait(10)


@pytest.fixture(scope="module", params=["px4", "ardupilot"])
def flight(request, load, tmp_path_factory) -> tuple[str, Path, subprocess.CompletedProcess]:
    """Fig. 2 through ``stack`` at the default speed (gate on: ``run``'s default), loaded."""
    stack = request.param
    reason = skip_reason(stack)
    if reason:
        pytest.skip(reason)
    out = tmp_path_factory.mktemp(f"gate-{stack}") / stack
    r = subprocess.run(
        qfsitl("run", "--stack", stack, "--instance", str(free_instance(stack, first=4)),
               "--mission", str(MISSIONS / "steps.yaml"), "--out", str(out),
               "--no-telemetry", "--quiet", *NO_PLOTS),
        capture_output=True, text=True, timeout=WALL_LIMIT_S, check=False)
    assert all(p.poll() is None for p in load), "a burner died: the machine was not loaded"
    return stack, out, r


def _log(r: subprocess.CompletedProcess) -> str:
    return r.stdout[-3000:] + r.stderr[-2000:]


def test_fig2_on_a_loaded_machine_within_the_paper_s_tolerances(flight) -> None:
    stack, out, r = flight
    m = json.loads((out / "metrics.json").read_text())
    assert m["complete"] and r.returncode == 0, _log(r)
    for axis in PAPER.check.axes:
        a = m["axes"][axis]
        assert a["rms_fraction"] <= PAPER.check.rms_fraction, (stack, axis, a)
        assert a["max_fraction"] <= PAPER.check.max_fraction, (stack, axis, a)


def test_the_companion_kept_up_in_simulated_time(flight) -> None:
    """Every mission estimate flown, every answer within the bound, the gate never let go."""
    stack, out, r = flight
    m = json.loads((out / "metrics.json").read_text())
    n = round(PAPER.duration_s * m["rate_hz"])
    assert m["estimates_skipped_mission"] == 0 and m["periods_flown"] == n, (stack, m)
    c = bridge_counters(out / "vehicle.log")
    assert c is not None, _log(r)
    assert c["gate_messages"] >= n and c["gate_refused"] == 0, c
    assert c["gate_timeouts"] == 0, c
    assert c["gate_max_lag_ms"] <= LIMIT_MS, c
    assert c["gate_waits"] > 0, c  # under load the gate did hold the clock
