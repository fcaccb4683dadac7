"""The suite in parallel (pytest-xdist): every worker on a network of its own, and the groups.

``QFSITL_TEST_WORKERS=N scripts/test`` runs pytest with ``-n N --dist loadgroup`` (opt-in:
docs/testing.md says which tests still fail under the workers' load). Two things keep the
parallel run as close to the serial one as they can:

- **A private network per worker.** Each xdist worker, before it collects, moves into a new
  network namespace (``unshare(CLONE_NEWNET)``: root, or CAP_SYS_ADMIN) with its loopback
  up and one placeholder interface (down, no address). Every port a test binds — the fixed
  ones too: the ground station's ``GCS_PORT``, zenoh's router and tool ports, Foxglove's
  ``FOXGLOVE_PORT`` (``qfsitl.mavlink.ports``),
  MAVSDK's gRPC port — is then private to the worker: two tests running side by side can
  neither collide nor hear each other (a vehicle of one joining the other's recorder), as
  if each worker had a machine of its own. The worker still sees the host's file system
  (PX4's ``/tmp/px4_lock-N``: the flight-stack tests are one group, below). The placeholder
  interface keeps the worker's namespace what the host's is to the code under test: not
  loopback-only (``qfsitl.runtime.flightstacks.in_loopback_netns`` is False, so a stack is
  still started in a namespace of its own). A worker that cannot make its namespace ends
  the run (``-n`` needs the privilege; without it run the suite serially).
- **Groups** (``xdist_group``, honoured by ``--dist loadgroup``): the tests of one group run
  one after the other on one worker. ``GROUPS`` says which and why: the flights whose
  pass/fail depends on getting the CPU on time (real-time flights, the real flight stacks)
  never run beside one of their own kind, and a module whose fixture flies for all its tests
  flies once. The groups are handed out first, longest first (``order_for_workers``), so the
  small tests fill the other workers around them.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import subprocess
from typing import Any

import pytest

CLONE_NEWNET = 0x40000000
"""``<sched.h>``: unshare the network namespace (``os.unshare`` is Python 3.12+)."""
PLACEHOLDER_INTERFACE = "qfsitl-host"
"""The worker namespace's second interface (a bridge, down, no address): see the module."""
LOADGROUP_KEY = "qfsitl_loadgroup"
"""The controller's word to a worker (``workerinput``): distribution by group is on."""
_host_network: int | None = None
"""In a worker: a descriptor of the network namespace it started in (the host's)."""

#: group -> the test files (or node-id prefixes) in it, in the order the groups are handed
#: out (the longest first). A test in none runs on any worker, on its own.
GROUPS: dict[str, tuple[str, ...]] = {
    # the real flight stacks: CPU-heavy, lockstep with wall-clock link-loss timeouts, and
    # PX4's lock files in the host's /tmp
    "stacks": (
        "tests/flightstacks/",
        "tests/test_ulog_export.py::test_exported_topics_carry_the_fields_of_px4s_own_log",
        "tests/test_bench_smoke.py::test_bench_runs_at_its_smoke_size[bridge.py]",
    ),
    # real-time flights judged by how they fly on the wall clock
    "realtime": (
        "tests/test_sitl_offboard.py::test_realtime_",
        "tests/test_sitl_impaired.py::test_realtime_",
        "tests/test_sitl_two_terminals.py::test_realtime_",
        "tests/test_sitl_gcs.py",
        "tests/test_foxglove_app.py",
        # waiting on wall-clock expiries and viewers, hardly computing (ci67: 36 s of wall
        # time for 3.6 CPU-s): the wall lane's (tests/lanes.py)
        "tests/test_foxglove_input.py::test_each_bad_viewer_",
        "tests/test_sitl_links.py::test_ground_stations_each_keep_the_stream_",
        "tests/test_sitl_plans_protocol.py",
    ),
    # ground-station programs (MAVProxy, MAVSDK) flying the vehicle on the wall clock
    "ground-stations": (
        "tests/test_sitl_mavproxy.py",
        "tests/test_sitl_mavsdk.py",
        "tests/test_sitl_plans_mavproxy.py",
        "tests/test_sitl_plans_mavsdk.py",
        # and beside the offboard's flights (ci79: 24 s of wall time for 9 CPU-s)
        "tests/test_sitl_signing.py::test_mavproxy_is_obeyed_only_with_the_key_",
        "tests/test_sitl_several_vehicles.py::test_mavsdk_hears_two_vehicles_",
        "tests/test_sitl_several_vehicles.py::test_mavproxy_connects_without_a_fence_",
        "tests/test_sitl_several_vehicles.py::test_mav_sys_id_is_applied_at_reboot_",
    ),
    # one flight (or cluster, or report) for the whole module: the module stays together
    # (failsafe: the wall lane's too, waiting on the vehicle's wall-clock link timeouts, ci79:
    # 19 s of wall time for 8 CPU-s)
    "failsafe": ("tests/test_sitl_failsafe.py",),
    "fuzz": ("tests/test_sitl_fuzz.py",),
    "telemetry-sitl": ("tests/test_telemetry_sitl.py",),
    "ulog": ("tests/test_ulog_export.py",),
    "foxglove": ("tests/test_foxglove.py",),
    "campaign": ("tests/test_campaign.py",),
    "paper": ("tests/test_paper.py",),
    "any-input": ("tests/test_any_input.py",),
}


def group_of(nodeid: str) -> str | None:
    """The group of the test ``nodeid`` (``GROUPS``), or None."""
    for group, prefixes in GROUPS.items():
        if any(nodeid.startswith(p) for p in prefixes):
            return group
    return None


def in_worker(config: pytest.Config) -> bool:
    """True in a pytest-xdist worker process (its config carries the controller's input)."""
    return hasattr(config, "workerinput")


def enter_private_network() -> None:
    """Move this process into a new network namespace: loopback up, the placeholder
    interface added (down). Raises ``OSError`` when the kernel refuses the namespace."""
    global _host_network
    host = os.open("/proc/self/ns/net", os.O_RDONLY)
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.unshare(CLONE_NEWNET) != 0:
        err = ctypes.get_errno()
        os.close(host)
        raise OSError(err, f"unshare(CLONE_NEWNET): {os.strerror(err)}")
    _host_network = host
    ip = shutil.which("ip")
    if ip is None:
        raise OSError("no 'ip' command to bring the worker's loopback up")
    subprocess.run([ip, "link", "set", "lo", "up"], check=True, capture_output=True)
    # best effort: without it tests/flightstacks/test_netns.py's outside test skips
    subprocess.run([ip, "link", "add", PLACEHOLDER_INTERFACE, "type", "bridge"],
                   check=False, capture_output=True)


def in_host_network(argv: list[str]) -> tuple[list[str], tuple[int, ...]]:
    """``argv`` run in the host's network namespace when this is an isolated worker
    (``nsenter``), else as it is; with the descriptors the child must inherit (``pass_fds``)."""
    nsenter = shutil.which("nsenter")
    if _host_network is None or nsenter is None:
        return argv, ()
    return [nsenter, f"--net=/proc/self/fd/{_host_network}", "--", *argv], (_host_network,)


def isolate_worker(config: pytest.Config) -> None:
    """In an xdist worker: enter its private network, or end the run saying why."""
    if not in_worker(config):
        return
    try:
        enter_private_network()
    except (OSError, subprocess.CalledProcessError) as exc:
        raise pytest.UsageError(
            f"pytest -n: worker {config.workerinput['workerid']} cannot have a network of its own "
            f"({exc}); the parallel suite needs root (CAP_SYS_ADMIN). Run it serially "
            "(scripts/test does when the privilege is missing).") from exc


def honour_groups(config: pytest.Config) -> None:
    """With ``-n``, distribute by group (``--dist load`` has no groups) in the order of
    ``order_for_workers`` (not xdist's by-size reordering). In the controller; a worker
    parses the command line anew, so it is told (``tell_worker``) and groups its tests."""
    if in_worker(config):
        if config.workerinput.get(LOADGROUP_KEY):
            config.option.loadgroup = True
        return
    if getattr(config.option, "numprocesses", None) and config.option.dist == "load":
        config.option.dist = "loadgroup"
    if getattr(config.option, "dist", "no") == "loadgroup":
        config.option.loadscopereorder = False


def tell_worker(node: Any) -> None:
    """``pytest_configure_node``: whether the worker ``node`` must send its groups."""
    node.workerinput[LOADGROUP_KEY] = node.config.option.dist == "loadgroup"


def order_for_workers(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark each grouped test with its ``xdist_group`` and, in a worker, put the groups first
    in ``GROUPS`` order (a stable sort: the tests keep their order within a group)."""
    rank = {group: i for i, group in enumerate(GROUPS)}
    for item in items:
        group = group_of(item.nodeid)
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))
    if in_worker(config):
        items.sort(key=lambda item: rank.get(group_of(item.nodeid) or "", len(rank)))
