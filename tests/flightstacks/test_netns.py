"""The loopback-only network namespace the stacks run in: made, and recognised from inside.

``in_loopback_netns`` must read the namespace of the calling process: ``/sys/class/net``
lists the interfaces of the namespace that mounted sysfs (the host's, even inside
``unshare -n``), ``/proc/self/net/dev`` those of the caller's.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from qfsitl.mavlink.ports import LOOPBACK
from qfsitl.runtime import flightstacks as fs

#: tier (see pyproject.toml): processes in a loopback-only network namespace
pytestmark = pytest.mark.sitl

ROOT = Path(__file__).resolve().parents[2]
PROBE = ("from qfsitl.runtime.flightstacks import in_loopback_netns as f; "
         f"import socket; s = socket.socket(); s.bind(({LOOPBACK!r}, 0)); print(f())")


def test_inside_the_namespace_only_loopback_is_seen() -> None:
    prefix = fs.netns_prefix()
    if prefix is None:
        pytest.skip("no network namespace can be made here")
    r = subprocess.run([*prefix, sys.executable, "-c", PROBE], capture_output=True, text=True,
                       timeout=60, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "True"  # and the loopback is up: 127.0.0.1 binds


def test_outside_it_the_host_interfaces_are_seen() -> None:
    names = [ln.split(":", 1)[0].strip()
             for ln in Path("/proc/self/net/dev").read_text().splitlines()[2:]]
    if names == ["lo"]:
        pytest.skip("this test already runs in a loopback-only namespace")
    assert fs.in_loopback_netns() is False
