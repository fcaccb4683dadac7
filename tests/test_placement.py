"""CPU placement of the lockstep processes (qfsitl.runtime.placement, --cpu, qfsitl run)."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from qfsitl.apps import run as launcher
from qfsitl.runtime import placement
from qfsitl.runtime.exit_codes import EXIT_BAD_INPUT

#: tier (see pyproject.toml): real processes pinned to CPUs
pytestmark = pytest.mark.sitl
ROOT = Path(__file__).resolve().parents[1]

linux_only = pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="Linux only")


def test_lockstep_cpus_are_two_different_ones_per_instance(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(placement, "available_cpus", lambda: [0, 1, 2, 3])
    assert placement.lockstep_cpus(0) == (0, 1)
    assert placement.lockstep_cpus(1) == (2, 3)
    assert placement.lockstep_cpus(2) == (0, 1)  # wraps around
    monkeypatch.setattr(placement, "available_cpus", lambda: [4, 7, 9])
    assert placement.lockstep_cpus(1) == (9, 4)  # odd count: still two different CPUs
    monkeypatch.setattr(placement, "available_cpus", lambda: [3])
    assert placement.lockstep_cpus(0) is None  # one CPU: nothing to separate
    assert placement.cpu_options(0) == ([], [])
    monkeypatch.setattr(placement, "available_cpus", lambda: [0, 1])
    assert placement.cpu_options(5) == (["--cpu", "0"], ["--cpu", "1"])


@linux_only
def test_pin_process_rejects_a_cpu_it_may_not_use() -> None:
    with pytest.raises(ValueError, match=r"--cpu 4096: this process may run on CPUs \[") as exc:
        placement.pin_process(4096)
    assert str(placement.available_cpus()) in str(exc.value)


PIN_CHILD = """
import os, threading, time
from qfsitl.runtime import placement
stop = threading.Event()
before = threading.Thread(target=stop.wait)
before.start()
placement.pin_process(int(os.environ["CPU"]))
after = threading.Thread(target=stop.wait)
after.start()
tids = [int(t) for t in os.listdir("/proc/self/task")]
print(sorted({tuple(sorted(os.sched_getaffinity(t))) for t in tids}), len(tids))
stop.set()
"""


@linux_only
def test_pin_process_moves_every_thread_and_the_ones_started_later() -> None:
    cpu = placement.available_cpus()[-1]
    out = subprocess.run([sys.executable, "-c", PIN_CHILD], env=dict(os.environ, CPU=str(cpu)),
                         capture_output=True, text=True, timeout=60, check=True).stdout.split()
    assert out[0] == f"[({cpu},)]"  # one affinity set over all threads: just that CPU
    assert int(out[1]) >= 3  # main, the thread from before and the one from after


def _run_args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    launcher.register(parser.add_subparsers())
    return parser.parse_args(["run", "--mission", "missions/steps.yaml", *argv])


def _cpu_of(cmd: list[str]) -> int | None:
    return int(cmd[cmd.index("--cpu") + 1]) if "--cpu" in cmd else None


def test_run_pins_vehicle_and_offboard_to_different_cpus_in_lockstep(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(placement, "available_cpus", lambda: [0, 1])
    args = _run_args("--instance", "3")
    assert (_cpu_of(launcher.vehicle_command(args)), _cpu_of(launcher.offboard_command(args))) \
        == (0, 1)
    for argv in (["--no-pin"], ["--realtime"]):  # opted out, or nobody spins
        args = _run_args(*argv)
        assert _cpu_of(launcher.vehicle_command(args)) is None
        assert _cpu_of(launcher.offboard_command(args)) is None


@linux_only
@pytest.mark.parametrize("command", ["vehicle", "offboard"])
def test_cpu_option_refuses_a_cpu_that_is_not_there(command: str) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "qfsitl", command, "--mission", "missions/steps.yaml",
         "--cpu", "4096", "--no-telemetry"],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == EXIT_BAD_INPUT, proc.stdout + proc.stderr  # 2 for both
    assert "error: --cpu 4096: this process may run on CPUs" in proc.stdout


_PINNED_WORKERS = """
import json, os, sys
from qfsitl.runtime import placement
from qfsitl.runtime.plot_workers import PlotWorkers
out = sys.argv[1]

def where(tag):
    def draw(payload):
        with open(f"{out}.{tag}", "w") as f:
            json.dump(sorted(os.sched_getaffinity(0)), f)
    return draw

placement.pin_process(placement.available_cpus()[-1])
w = PlotWorkers(drawers=(where("first"), where("second")), prepare=lambda: None)
assert w.hand(None) and w.join()
print(json.dumps(sorted(os.sched_getaffinity(0))))
"""


@pytest.mark.skipif(len(placement.available_cpus()) < 2, reason="one CPU: nothing to pin apart")
def test_the_plot_workers_of_a_pinned_process_draw_on_every_cpu_it_had(tmp_path) -> None:
    """``qfsitl run`` pins the offboard to one core; its two plot workers, forked after,
    draw side by side on the CPUs it had before (on its one core they took turns)."""
    base = tmp_path / "cpus"
    out = subprocess.run([sys.executable, "-c", _PINNED_WORKERS, str(base)], cwd=ROOT,
                         capture_output=True, text=True, timeout=60, check=True).stdout
    cpus = placement.available_cpus()
    assert json.loads(out) == [cpus[-1]]  # the parent stays pinned
    for tag in ("first", "second"):
        assert json.loads((tmp_path / f"cpus.{tag}").read_text()) == cpus
