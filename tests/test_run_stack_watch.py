"""``qfsitl run --stack``: a flight stack that ends before the offboard (it did not start —
"PX4 server already running for instance N" —, or it died) stops the offboard at once,
instead of leaving it to wait out its 180 s heartbeat timeout, and the run reports the
vehicle lost; an offboard that finishes first is waited for as before. Real child
processes stand in for both."""

from __future__ import annotations

import signal
import subprocess
import sys

import pytest

from qfsitl.apps.run import STACK_WATCH_S, wait_offboard
from qfsitl.runtime.exit_codes import EXIT_VEHICLE_LOST

pytestmark = pytest.mark.sitl  # real child processes


def _child(code: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", code], start_new_session=True)


def _reap(*procs: subprocess.Popen) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGKILL)
        p.wait(10)


def test_a_stack_that_ends_first_stops_the_waiting_offboard(tmp_path, capsys):
    offboard = _child("import time\ntime.sleep(60)")
    stack = _child("raise SystemExit(3)")
    try:
        assert wait_offboard(offboard, stack, tmp_path / "px4") == EXIT_VEHICLE_LOST
        assert offboard.poll() is not None  # stopped, not left waiting
        assert stack.returncode == 3
        out = capsys.readouterr().out
        assert "flight stack exited (status 3)" in out and str(tmp_path / "px4") in out
    finally:
        _reap(offboard, stack)


def test_an_offboard_that_finishes_first_gives_its_own_status(tmp_path):
    offboard = _child(f"import time\ntime.sleep({2 * STACK_WATCH_S})\nraise SystemExit(4)")
    stack = _child("import time\ntime.sleep(60)")
    try:
        assert wait_offboard(offboard, stack, tmp_path / "px4") == 4
        assert stack.poll() is None  # the launcher stops the stack after, as before
    finally:
        _reap(offboard, stack)


def test_without_a_stack_the_offboard_is_waited_for(tmp_path):
    offboard = _child("raise SystemExit(0)")
    try:
        assert wait_offboard(offboard, None, tmp_path) == 0
    finally:
        _reap(offboard)


def test_a_vehicle_whose_telemetry_port_is_taken_says_so_in_one_line(tmp_path):
    """A second vehicle of the same instance finds its zenoh port taken: an error line
    naming the port and the way out, the bad-input status, no traceback (it was a
    zenoh.ZError traceback through ``qfsitl run``)."""
    from qfsitl.mavlink.ports import LOOPBACK, zenoh_vehicle_port
    from qfsitl.runtime.exit_codes import EXIT_BAD_INPUT
    from qfsitl.telemetry.session import TelemetryOpenError, open_session

    instance = 9
    port = zenoh_vehicle_port(instance)
    holder = open_session(listen_port=port, connect_ports=[])
    try:
        with pytest.raises(TelemetryOpenError, match=str(port)):
            open_session(listen_port=port, connect_ports=[])
        r = subprocess.run([sys.executable, "-m", "qfsitl", "vehicle", "--instance",
                            str(instance), "--duration", "1"], capture_output=True, text=True,
                           timeout=120, check=False)
    finally:
        holder.close()
    out = r.stdout + r.stderr
    assert r.returncode == EXIT_BAD_INPUT, out
    assert f"tcp/{LOOPBACK}:{port}" in out and "--no-telemetry" in out, out
    assert "Traceback" not in out, out
