"""``tests.flightstacks.runner.px4_instance_free`` sees the lock a running PX4 holds on
``/tmp/px4_lock-N``: a POSIX record lock (``fcntl`` F_SETLK, as PX4's main.cpp takes it), held
here by a child process (record locks never conflict within one process)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.flightstacks.runner import px4_instance_free

#: tier (see pyproject.toml): starts a process
pytestmark = pytest.mark.sitl

HOLD = """
import fcntl, sys, time
fh = open(sys.argv[1], "a")
fcntl.lockf(fh, fcntl.LOCK_EX)
print("held", flush=True)
sys.stdin.read()
"""


def test_an_instance_locked_by_another_process_is_not_free(tmp_path: Path) -> None:
    lock = tmp_path / "px4_lock-5"
    assert px4_instance_free(5, tmp_path)  # no file
    lock.touch()
    assert px4_instance_free(5, tmp_path)  # a file nobody holds (a PX4 that was killed)
    with subprocess.Popen([sys.executable, "-c", HOLD, str(lock)], stdin=subprocess.PIPE,
                          stdout=subprocess.PIPE, text=True) as holder:
        try:
            assert holder.stdout is not None and holder.stdout.readline() == "held\n"
            assert not px4_instance_free(5, tmp_path)
            assert px4_instance_free(6, tmp_path)
        finally:
            holder.kill()
    assert px4_instance_free(5, tmp_path)  # released with its process
