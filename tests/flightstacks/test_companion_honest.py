"""The companion as honest as the offboard, against the real stacks (``qfsitl run --stack``,
driven by ``tests.flightstacks.companions`` inside one loopback-only network namespace):

- a ground station switching the stack's mode mid-mission (PX4 AUTO.LOITER, ArduCopter LAND)
  ends the companion with EXIT_MODE_LOST (4), a warning naming that mode, the mission not
  complete, and no target sent after the switch (the companion log has a row per target: it
  ends within the time the stack took to report the new mode, well before the mission's end);
- instances N and N + 1 of one stack, each with its bridge and companion, fly at once: both
  complete within the bounds of a single flight (``test_companion``'s: the paper's Fig. 2
  tolerances), each flew its own
  stack's system and heard no other (the stacks' links and ports do not cross). The second
  ArduCopter is given system id 2 (``run --sysid``: its MAV_SYSID), since ArduCopter is
  system 1 on every instance.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20.common import MAV_RESULT_ACCEPTED

from qfsitl.mavlink.ids import ARDUPILOT_SYSID, sysid_for_instance
from qfsitl.mission import load_mission
from qfsitl.runtime import flightstacks as fs
from qfsitl.runtime.exit_codes import EXIT_MODE_LOST, EXIT_OK
from tests.flightstacks.companions import RESULT_PREFIX
from tests.flightstacks.imu_merges import imu_report
from tests.flightstacks.runner import free_instance, skip_reason
from tests.sitl import MISSIONS, ROOT

#: tier (see pyproject.toml): real PX4 / ArduCopter SITL builds
pytestmark = pytest.mark.stack

SWITCH_AT_S = 6.0  # mission time of the mode switch: after the x step started (t = 4 s)
MISSION_S = 20.0  # steps_short.yaml
MODE_NAME = {"px4": "AUTO.LOITER", "ardupilot": "LAND"}
DRIVE_TIMEOUT_S = 420.0
#: a single flight's bounds: the paper's own Fig. 2 tolerances (``missions/steps.yaml``'s
#: check, RMS ≤ 2 %, max ≤ 8 % of the step), the ones ``test_companion`` holds a single
#: Fig. 2 through each stack to (the stacks fly the paper's attitude loop). Until ci71 these
#: were per-stack figures measured with the stacks' stock attitude tuning (PX4 z RMS
#: ≤ 1.3 %), which a side-by-side PX4 flight at 1.37 % then failed while within the paper's.
PAPER_CHECK = load_mission(MISSIONS / "steps.yaml").check
Y_MAX_M = {"ardupilot": 0.06, "px4": 0.03}


def stack_sysid(stack: str, instance: int) -> int:
    """The stack's own system id for ``instance`` (PX4: N + 1; ArduCopter: 1)."""
    return sysid_for_instance(instance) if stack == "px4" else ARDUPILOT_SYSID


def drive(what: str, stack: str, instance: int, workdir: Path, *extra: str) -> dict[str, Any]:
    """Run ``tests.flightstacks.companions`` in a loopback-only namespace; its result."""
    prefix = fs.netns_prefix()
    assert prefix is not None
    argv = [*prefix, sys.executable, "-m", "tests.flightstacks.companions", what, "--stack",
            stack, "--instance", str(instance), "--workdir", str(workdir), "--timeout",
            f"{DRIVE_TIMEOUT_S:g}", *extra]
    r = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT,
                       timeout=DRIVE_TIMEOUT_S + 120, check=False)
    for line in reversed(r.stdout.splitlines()):
        if line.startswith(RESULT_PREFIX):
            return dict(json.loads(line[len(RESULT_PREFIX):]))
    raise AssertionError(f"no result: {r.stdout[-3000:]}\n{r.stderr[-3000:]}")


def metrics(run: dict[str, Any]) -> dict[str, Any]:
    """The run's metrics.json (asserted to exist)."""
    path = Path(run["out"]) / "metrics.json"
    assert path.exists(), run["output"]
    return dict(json.loads(path.read_text()))


def imu(run: dict[str, Any]) -> list[dict[str, Any]]:
    """PX4's merged IMU samples and vertical-velocity error in the run's ULogs (none for
    ArduCopter): what a start that does not settle is looked at for first."""
    return [imu_report(p) for p in sorted(Path(run["out"]).rglob("*.ulg"))]


@pytest.mark.parametrize("stack", ["px4", "ardupilot"])
def test_a_mode_switch_mid_mission_ends_the_companion(stack: str, tmp_path: Path) -> None:
    reason = skip_reason(stack)
    if reason:
        pytest.skip(reason)
    n = free_instance(stack, first=2)
    r = drive("lost", stack, n, tmp_path, "--sysid", str(stack_sysid(stack, n)),
              "--switch-at", f"{SWITCH_AT_S:g}")
    log = r["output"]
    # the ground station's switch taken: the stack's HEARTBEAT showed it to the ground
    # station, or (the run over before the next one on its link) the stack acknowledged it;
    # either way the stack's HEARTBEAT named the mode to the companion (its warning)
    assert r["switched"] and (r["mode_seen"] == r["mode_wanted"]
                              or r["ack"] == MAV_RESULT_ACCEPTED), (r, log)
    assert r["returncode"] == EXIT_MODE_LOST, log
    assert f"is in {MODE_NAME[stack]} (armed)" in log and "not commanding it" in log, log
    m = metrics(r)
    assert m["complete"] is False, m
    # a row per target sent: none after the stack reported the new mode (the row count
    # stopped where it was when the mode switch was seen, not at the mission's end)
    assert SWITCH_AT_S <= r["t_switch_s"] <= m["sim_time_s"] < MISSION_S - 5.0, (r, m)


@pytest.mark.parametrize("stack", ["px4", "ardupilot"])
def test_two_instances_side_by_side(stack: str, tmp_path: Path) -> None:
    reason = skip_reason(stack)
    if reason:
        pytest.skip(reason)
    n = free_instance(stack, first=0, count=2)
    want = [stack_sysid(stack, n), stack_sysid(stack, n + 1)]
    if want[0] == want[1]:  # ArduCopter: system 1 on both unless told
        want[1] = want[0] + 1
    r = drive("pair", stack, n, tmp_path, "--second-sysid", str(want[1]))
    assert len(r["runs"]) == 2
    for run, sysid in zip(r["runs"], want, strict=True):
        m = metrics(run)
        assert run["returncode"] == EXIT_OK and m["complete"], (run["output"], imu(run))
        assert m["check"]["status"] != "not checked", m["check"]
        for axis in ("x", "z"):  # the steps (y has none: its max in m, below)
            a = m["axes"][axis]
            assert a["rms_fraction"] <= PAPER_CHECK.rms_fraction, (axis, a)
            assert a["max_fraction"] <= PAPER_CHECK.max_fraction, (axis, a)
        assert m["axes"]["y"]["max_m"] <= Y_MAX_M[stack], m["axes"]["y"]
        assert m["sysid"] == sysid, m
        # no other vehicle's message on its link (a ground station's would be 255)
        assert not set(m["foreign_messages"]) - {"255"}, m
