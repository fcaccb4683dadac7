"""The one process helper of the tests: real processes, real UDP on 127.0.0.1.

``spawn`` starts every process a test (or ``tests.flightstacks.scenario``) runs: in its own
session, output to a log. ``process`` runs one for the length of a ``with`` block (waiting
for its ready line) and stops it by its pid at the end (SIGTERM, then SIGKILL), even when the
test fails; ``stop_group`` stops a process and every process of its group (a flight stack's
helpers). ``vehicle`` and ``run_offboard`` are ``qfsitl vehicle`` / ``qfsitl offboard`` on
it. Each test takes its own ``--instance`` so ports never collide with each other or with a
SITL the developer has running (instance 0).
"""

from __future__ import annotations

import contextlib
import itertools
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from qfsitl.apps.run import stop
from qfsitl.mavlink.ids import DEFAULT_SYSID
from qfsitl.mavlink.ports import gcs_port
from qfsitl.runtime import ports
from qfsitl.runtime.background import die_with_parent as _die_with_parent

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "missions"
_next_instance = itertools.count(20 + (os.getpid() % 20) * 7)

# MAVLink carries the estimate and the commands as float32 (relative resolution 6e-8), so a
# lockstep flight and the in-process run of the same mission differ by rounding only.
MAVLINK_METRIC_TOLERANCE_M = 1e-6
METRIC_KEYS = ("rms_m", "max_m", "steady_state_error_m")
#: vehicle options: lockstep waits 5 s of wall time for an answer (not 0.5 s), so that a
#: loaded machine's stall does not turn a flight into a real-time one (whose numbers differ
#: from ``simulate``'s)
PATIENT = ("--lockstep-timeout", "5")
#: vehicle options for a lockstep flight a test interrupts mid-way (kills its offboard or its
#: recorder once the log on disk holds some seconds): held to at most 10× real time, so that
#: tests/missions/hold_1m.yaml's 120 s last ≥ 12 wall s. As fast as it goes (60× and more)
#: it flew whole between two looks at its log on a loaded machine (ci68, ci73)
INTERRUPTIBLE = ("--lockstep-speed", "10")
#: offboard / run / simulate options for a flight whose claims are not its PNG plots: no
#: plots drawn (matplotlib's import and five figures, about 1.5 CPU s a flight, a tenth of
#: the suite's CPU when every flight drew them). The plots are tested where they are
#: claimed: tests/test_plots.py, test_sitl_lockstep, test_sitl_run, test_startup, test_paper.
NO_PLOTS = ("--no-plots",)
#: how long a test lets a stopped app end before SIGKILL when it asserts the exit status: an
#: offboard writes its CSV, JSON and plots first, seconds on a loaded machine (the suite runs
#: in parallel, tests/parallel.py); only a hung process waits this long
STOP_TIMEOUT_S = 30.0


def assert_same_metrics(metrics: dict, reference: dict,
                        tolerance_m: float = MAVLINK_METRIC_TOLERANCE_M,
                        keys: tuple[str, ...] = METRIC_KEYS) -> None:
    """Every axis metric of ``metrics`` equals ``reference``'s within ``tolerance_m``."""
    for axis in "xyz":
        for key in keys:
            assert metrics["axes"][axis][key] == pytest.approx(
                reference["axes"][axis][key], abs=tolerance_m), (axis, key)


class QuietTelemetry:
    """Telemetry that publishes nothing: for vehicle processes built in a test."""

    def publish(self, *a, **k) -> None: ...
    def event(self, *a, **k) -> None: ...
    def publish_status(self, *a, **k) -> None: ...
    def close(self) -> None: ...


def free_instance() -> int:
    """An instance whose ports (and its neighbours', see ``qfsitl.runtime.ports``) are free."""
    return ports.free_instance(_next_instance)


def qfsitl(*args: str) -> list[str]:
    """The command line of ``qfsitl ARGS`` with this interpreter."""
    return [sys.executable, "-m", "qfsitl", *args]


def wait_for_text(log: Path, text: str, timeout_s: float, proc: subprocess.Popen | None = None
                  ) -> None:
    """Wait until ``text`` appears in ``log`` (fail early if ``proc`` dies)."""
    limit = time.monotonic() + timeout_s
    while time.monotonic() < limit:
        if log.exists() and text in log.read_text(errors="replace"):
            return
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"process exited ({proc.returncode}) before {text!r}:\n"
                                 + log.read_text(errors="replace"))
        time.sleep(0.05)
    raise AssertionError(f"{text!r} not seen in {log} within {timeout_s} s:\n"
                         + (log.read_text(errors="replace") if log.exists() else ""))


def spawn(args: list[str], log: Path | None, *, cwd: Path | None = ROOT,
          env: dict[str, str] | None = None, stdin: int | None = None, text: bool = False,
          die_with_parent: bool = False, stdout_pipe: bool = False) -> subprocess.Popen:
    """Start ``args`` in a session of its own (process group = its pid), stdout and stderr
    to ``log`` (its directory made; ``stdout_pipe``: stdout a pipe, only stderr to ``log``;
    ``log`` None: both pipes, to read), ``env`` added to ours with PYTHONUNBUFFERED=1;
    ``die_with_parent``: SIGKILL when this process dies (PR_SET_PDEATHSIG)."""
    with contextlib.ExitStack() as files:  # the child holds its own copy of the log
        if log is None:
            out: Any = subprocess.PIPE
            err: Any = subprocess.PIPE
        else:
            log.parent.mkdir(parents=True, exist_ok=True)
            err = files.enter_context(open(log, "wb"))
            out = subprocess.PIPE if stdout_pipe else err
            if not stdout_pipe:
                err = subprocess.STDOUT
        return subprocess.Popen(args, stdout=out, stderr=err, stdin=stdin, cwd=cwd,
                                env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
                                text=text, start_new_session=True,
                                preexec_fn=_die_with_parent if die_with_parent else None)


def stop_group(proc: subprocess.Popen | None, timeout_s: float = 5.0) -> int | None:
    """SIGTERM to the process group of ``proc`` (its pid), SIGKILL after ``timeout_s``, then
    SIGKILL to what is left of the group (a flight stack's helpers); its exit status."""
    if proc is None:
        return None
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    # stragglers of the group (PX4's rcS helpers) once the leader is gone
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)
    return proc.returncode


@contextlib.contextmanager
def process(args: list[str], log: Path, ready: str | None = None, ready_timeout_s: float = 60.0,
            *, cwd: Path | None = ROOT, stdin: int | None = None, text: bool = False,
            stop_timeout_s: float = 5.0, group: bool = False) -> Iterator[subprocess.Popen]:
    """Run ``args`` with output to ``log``; wait for ``ready``; always stop it at the end
    (by its pid: SIGTERM, SIGKILL after ``stop_timeout_s``; ``group``: its whole process
    group, for a process that starts more)."""
    proc = spawn(args, log, cwd=cwd, stdin=stdin, text=text)
    try:
        if ready is not None:
            wait_for_text(log, ready, ready_timeout_s, proc)
        yield proc
    finally:
        stop(proc, timeout_s=stop_timeout_s, group=group)
        if proc.stdin is not None:
            proc.stdin.close()


#: What ``vehicle`` pins unless told otherwise: system 1 (the single-vehicle tests address
#: it so) and a ground-station port of the test's own, ``gcs_port(instance)`` = GCS_PORT +
#: instance (by default every vehicle sends to GCS_PORT, where tests running side by side would
#: hear each other).
TEST_SYSID = DEFAULT_SYSID


@contextlib.contextmanager
def vehicle(tmp_path: Path, instance: int, *extra: str, mission: str | None = "steps.yaml",
            lockstep: bool = True, name: str = "vehicle", sysid: int | None = TEST_SYSID,
            gcs_peer_port: int | None = None) -> Iterator[subprocess.Popen]:
    """``qfsitl vehicle`` on ``instance`` (telemetry off), ready when its banner is out;
    ``sysid`` None leaves the vehicle's default (instance + 1); ``gcs_peer_port`` defaults to
    ``gcs_port(instance)``, GCS_PORT + instance."""
    peer = gcs_port(instance) if gcs_peer_port is None else gcs_peer_port
    args = ["vehicle", "--instance", str(instance), "--no-telemetry", "--gcs-peer-port", str(peer)]
    if sysid is not None:
        args += ["--sysid", str(sysid)]
    if mission:
        args += ["--mission", str(MISSIONS / mission)]
    if lockstep:
        args.append("--lockstep")
    with process(qfsitl(*args, *extra), tmp_path / f"{name}.log", ready="qfsitl vehicle") as p:
        yield p


def long_mission(tmp_path: Path) -> Path:
    """steps.yaml lasting 600 s instead of 60: a lockstep flight that a test interrupts (a
    signal, a killed process, a ground station) without racing its end."""
    text = (MISSIONS / "steps.yaml").read_text()
    assert "\nduration_s: 60\n" in text
    path = tmp_path / "steps_long.yaml"
    path.write_text(text.replace("\nduration_s: 60\n", "\nduration_s: 600\n"))
    return path


def run_offboard(tmp_path: Path, instance: int, mission: str, *extra: str,
                 timeout_s: float = 300.0, name: str = "offboard",
                 plots: bool = False) -> tuple[int, str, Path]:
    """Run ``qfsitl offboard`` to its end (its plots drawn only if ``plots``); (exit status,
    output, out dir)."""
    out = tmp_path / f"{name}_out"
    args = qfsitl("offboard", "--mission", str(MISSIONS / mission), "--instance", str(instance),
                  "--out", str(out), "--no-telemetry", "--quiet",
                  *(() if plots else NO_PLOTS), *extra)
    log = tmp_path / f"{name}.log"
    with process(args, log) as p:
        try:
            rc = p.wait(timeout_s)
        except subprocess.TimeoutExpired as exc:
            raise AssertionError(f"offboard still running after {timeout_s} s:\n"
                                 + log.read_text(errors="replace")) from exc
    return rc, log.read_text(errors="replace"), out


def one_line_error(capsys: pytest.CaptureFixture[str], *args: str) -> str:
    """Run ``qfsitl ARGS`` in this process (its bad-input path needs no new interpreter): it
    must exit 2 with one line; that line. The signal handlers the apps install are put back."""
    from qfsitl import cli

    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        rc = cli.main(list(args))
    finally:
        for s, handler in saved.items():
            signal.signal(s, handler)
    out, err = capsys.readouterr()
    text = (out + err).strip()
    assert rc == 2, text
    assert len(text.splitlines()) == 1, text
    return text


def spy_on_vehicle_select(monkeypatch: pytest.MonkeyPatch) -> list[float]:
    """From now on, every ``select`` the vehicle process makes goes through and its timeout
    [s] is appended to the list returned (``monkeypatch.undo()`` ends it)."""
    import sim_vehicle.process as process_module

    timeouts: list[float] = []
    real_select = process_module.select.select

    def select(r: Any, w: Any, x: Any, timeout: float) -> Any:
        timeouts.append(timeout)
        return real_select(r, w, x, timeout)

    monkeypatch.setattr(process_module.select, "select", select)
    return timeouts
