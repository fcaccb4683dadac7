"""``qfsitl run``: vehicle and offboard as two child processes, their exit statuses and cleanup.

Exit statuses (``qfsitl.apps.offboard.app``): 0 success, 1 ``--check`` failed, 2 bad mission file,
3 vehicle lost, 130 interrupted. Tolerances are Fig. 2's, as missions/steps.yaml states them
(RMS <= 2 %, max <= 8 % of the 1 m step; lockstep, so nothing is late).

The children are found by scanning /proc for processes whose parent is the run process (a
watcher thread, while it runs); at the end each must be gone, and any a failing test left
behind is killed by its pid.
"""

from __future__ import annotations

import contextlib
import csv
import itertools
import json
import math
import os
import re
import signal
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from qfsitl.mavlink.ports import gcs_port
from qfsitl.mission import load_mission
from tests.gcs import GroundStation
from tests.sitl import MISSIONS, free_instance, long_mission, process, qfsitl, stop

#: tier (see pyproject.toml): real processes on loopback
pytestmark = pytest.mark.sitl

FIG2_RMS, FIG2_MAX = 0.02, 0.08
RUN_TIMEOUT_S = 120.0  # a whole run, start-up and files included (lockstep: a few s)
EXIT_OK, EXIT_CHECK, EXIT_BAD, EXIT_LOST, EXIT_INT = 0, 1, 2, 3, 130


# --- processes -------------------------------------------------------------------------


def _stat(pid: int) -> tuple[str, int, int] | None:
    """(state, parent pid, start time in ticks) of ``pid``, None if it does not exist."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()  # after "pid (comm) "
    return fields[0], int(fields[1]), int(fields[19])


def _exists(pid: int, start: int) -> bool:
    """True while the process started at ``start`` runs (a zombie or a reused pid is gone)."""
    st = _stat(pid)
    return st is not None and st[0] != "Z" and st[2] == start


@dataclass
class Child:
    pid: int
    start: int
    cmdline: str


@dataclass
class ChildWatcher:
    """Records the children of ``parent`` (from /proc) until stopped."""

    parent: int
    children: dict[int, Child] = field(default_factory=dict)
    _stop: threading.Event = field(default_factory=threading.Event)

    def _candidates(self) -> list[int]:
        try:  # the kernel's list of the main thread's children (Popen runs there)
            text = Path(f"/proc/{self.parent}/task/{self.parent}/children").read_text()
            return [int(p) for p in text.split()]
        except FileNotFoundError:  # kernel without CONFIG_PROC_CHILDREN: scan /proc
            return [int(e) for e in os.listdir("/proc") if e.isdigit()]
        except (OSError, ValueError):
            return []

    def _scan(self) -> None:
        for pid in self._candidates():
            st = _stat(pid)
            if st is None or st[1] != self.parent or st[0] == "Z":
                continue
            # read again every time: between fork and exec a child shows the parent's cmdline
            try:
                cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                cmd = ""
            known = self.children.get(pid)
            if known is None or (cmd and known.start == st[2]):  # exiting: cmdline is empty
                self.children[pid] = Child(pid, st[2], cmd or (known.cmdline if known else ""))

    def run(self) -> None:
        while not self._stop.is_set():
            self._scan()
            self._stop.wait(0.02)

    def stop(self) -> None:
        self._stop.set()

    def role(self, name: str) -> Child:
        """The child running ``qfsitl <name>``."""
        found = [c for c in self.children.values() if f" -m qfsitl {name} " in c.cmdline]
        assert len(found) == 1, (name, self.children)
        return found[0]

    def wait_for(self, *names: str, timeout_s: float = 60.0) -> None:
        limit = time.monotonic() + timeout_s
        while time.monotonic() < limit:
            cmds = [c.cmdline for c in self.children.values()]
            if all(any(f" -m qfsitl {n} " in c for c in cmds) for n in names):
                return
            time.sleep(0.02)
        raise AssertionError(f"children {names} not seen: {self.children}")


@dataclass
class Run:
    proc: subprocess.Popen
    log: Path
    out: Path
    kids: ChildWatcher

    def wait(self) -> int:
        try:
            return self.proc.wait(RUN_TIMEOUT_S)
        except subprocess.TimeoutExpired as exc:
            raise AssertionError(f"qfsitl run still running after {RUN_TIMEOUT_S} s:\n"
                                 + self.output()) from exc

    def output(self) -> str:
        return self.log.read_text(errors="replace")

    def assert_children_gone(self) -> None:
        self.kids.stop()
        self.kids.role("vehicle")
        self.kids.role("offboard")
        alive = [c for c in self.kids.children.values() if _exists(c.pid, c.start)]
        assert not alive, alive


@contextlib.contextmanager
def sitl_run(tmp_path: Path, instance: int, mission: Path, *extra: str) -> Iterator[Run]:
    """``qfsitl run`` with output to a log; on exit it and every child it had are stopped."""
    out = tmp_path / "out"
    args = qfsitl("run", "--mission", str(mission), "--instance", str(instance), "--out",
                  str(out), "--no-telemetry", "--quiet",
                  f"--vehicle-arg=--gcs-peer-port={gcs_port(instance)}", *extra)
    with process(args, tmp_path / "run.log") as proc:
        kids = ChildWatcher(proc.pid)
        thread = threading.Thread(target=kids.run, daemon=True)
        thread.start()
        try:
            yield Run(proc, tmp_path / "run.log", out, kids)
        finally:
            stop(proc, timeout_s=20.0)  # the run stops its children itself (SIGINT, 15 s)...
            kids.stop()
            thread.join(5.0)
            for c in kids.children.values():  # ...and what it left behind dies here
                if _exists(c.pid, c.start):
                    with contextlib.suppress(ProcessLookupError):
                        os.kill(c.pid, signal.SIGKILL)


@contextlib.contextmanager
def _listener(instance: int) -> Iterator[GroundStation]:
    """A silent ground station on the run's ground-station port, receiving in the
    background: the run's vehicle is system instance + 1."""
    with GroundStation(instance, heartbeat_hz=None, vehicle_sysid=None) as gcs, \
            gcs.listening():
        yield gcs


# --- outputs ---------------------------------------------------------------------------


def _assert_partial_results(out: Path) -> dict:
    """Complete files of an incomplete flight: the CSV parses, metrics say complete: false."""
    m = json.loads((out / "metrics.json").read_text())
    assert m["complete"] is False
    with open(out / "timeseries.csv", newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        ts = []
        for i, row in enumerate(reader, start=2):
            assert len(row) == len(header), f"line {i}: {len(row)} fields"
            values = [float(v) for v in row]
            ts.append(values[0])
    assert ts and ts[0] == 0.0 and all(b > a for a, b in itertools.pairwise(ts))
    dt_s = 1.0 / load_mission(MISSIONS / "steps.yaml").controller.rate_hz  # long_mission's
    assert 0.0 < ts[-1] < 600.0 and math.isclose(m["sim_time_s"], ts[-1] + dt_s, abs_tol=1e-6)
    for name in ("x.png", "z.png", "overview.png"):
        assert (out / name).stat().st_size > 0
    return m


# --- tests -----------------------------------------------------------------------------


def test_run_steps_fig2(tmp_path: Path) -> None:
    """qfsitl run --check on steps.yaml: exit 0, Fig. 2 tolerances, both children gone."""
    n = free_instance()
    with sitl_run(tmp_path, n, MISSIONS / "steps.yaml", "--check") as run:
        run.kids.wait_for("vehicle", "offboard")
        rc = run.wait()
        out = run.output()
        assert rc == EXIT_OK, out
        assert "check passed" in out and "[vehicle] qfsitl vehicle" in out
        m = json.loads((run.out / "metrics.json").read_text())
        assert m["complete"] and m["mode"] == "offboard-actuators"
        for axis in "xyz":
            assert m["axes"][axis]["rms_fraction"] <= FIG2_RMS, (axis, m["axes"][axis])
            assert m["axes"][axis]["max_fraction"] <= FIG2_MAX, (axis, m["axes"][axis])
        run.assert_children_gone()


def test_run_sigint_lands_and_writes(tmp_path: Path) -> None:
    """SIGINT mid-flight: forwarded to the offboard, AUTO.LAND, files written, exit 130."""
    n = free_instance()
    with (_listener(n) as gcs, sitl_run(tmp_path, n, long_mission(tmp_path)) as run):
        run.kids.wait_for("vehicle", "offboard")
        gcs.wait_text("Armed", 60.0, run.proc, run.output)
        time.sleep(0.5)  # some seconds of flight (lockstep: ~40x real time)
        t_int = time.monotonic()
        run.proc.send_signal(signal.SIGINT)
        rc = run.wait()
        out = run.output()
        assert rc == EXIT_INT, out
        after = gcs.texts_since(t_int)
        # the offboard handed the vehicle over itself, before the offboard-loss failsafe
        assert "Mode: AUTO.LAND" in after, (after, out)
        assert not [s for s in after if s.startswith("Failsafe")], after
        _assert_partial_results(run.out)
        run.assert_children_gone()


def test_run_vehicle_lost_exits_3(tmp_path: Path) -> None:
    """The vehicle killed mid-flight: the offboard gives up after --lost-timeout, exit 3."""
    n = free_instance()
    with (_listener(n) as gcs,
          sitl_run(tmp_path, n, long_mission(tmp_path), "--lost-timeout", "1") as run):
        run.kids.wait_for("vehicle", "offboard")
        gcs.wait_text("Armed", 60.0, run.proc, run.output)
        time.sleep(0.5)
        veh = run.kids.role("vehicle")
        os.kill(veh.pid, signal.SIGKILL)
        rc = run.wait()
        out = run.output()
        assert rc == EXIT_LOST, out
        assert "vehicle lost (no state for 1 s)" in out
        _assert_partial_results(run.out)
        run.assert_children_gone()


def test_run_check_failure_exits_1(tmp_path: Path) -> None:
    """--check with tolerances the flight cannot meet: exit 1, the failures printed."""
    text = (MISSIONS / "steps_short.yaml").read_text()
    text = re.sub(r"rms_fraction: [0-9.]+", "rms_fraction: 0.0001", text)
    text = re.sub(r"max_fraction: [0-9.]+", "max_fraction: 0.0001", text)
    mission = tmp_path / "steps_tight.yaml"  # no params_file: nothing relative to move
    mission.write_text(text)
    n = free_instance()
    with sitl_run(tmp_path, n, mission, "--check") as run:
        run.kids.wait_for("vehicle", "offboard")
        rc = run.wait()
        out = run.output()
        assert rc == EXIT_CHECK, out
        assert "CHECK FAILED: x: RMS" in out
        m = json.loads((run.out / "metrics.json").read_text())
        assert m["complete"] and m["check"]["failures"]
        run.assert_children_gone()


def test_run_bad_mission_exits_2(tmp_path: Path) -> None:
    """A bad mission file: exit 2 with file:line:field, before any child starts."""
    lines = (MISSIONS / "steps.yaml").read_text().splitlines()
    i = next(i for i, s in enumerate(lines) if "position: {natural_frequency_hz" in s)
    lines[i] = "  position: {natural_frequency_hz: 0.27, damping: high}"
    mission = tmp_path / "bad.yaml"
    mission.write_text("\n".join(lines) + "\n")
    n = free_instance()
    with sitl_run(tmp_path, n, mission) as run:
        rc = run.wait()
        out = run.output()
        assert rc == EXIT_BAD, out
        expected = f"{mission}:{i + 1}: controller.position.damping: "
        assert expected in out, out
        run.kids.stop()
        assert not run.kids.children, run.kids.children  # nothing was started

