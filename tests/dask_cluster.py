"""A real Dask cluster on loopback for the campaign tests: ``dask scheduler`` and ``dask worker``
processes, each stopped by its pid at the end (tests/sitl.py's ``process``), even on failure."""

from __future__ import annotations

import contextlib
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from qfsitl.mavlink.ports import LOOPBACK
from qfsitl.runtime.ports import free_tcp_port
from tests.sitl import process

READY_TIMEOUT_S = 120.0
# no dashboard, and the HTTP server each process starts anyway (health, metrics) on loopback:
# without --dashboard-address it listens on every interface
NO_DASHBOARD = ("--no-dashboard", "--dashboard-address", f"{LOOPBACK}:0")


def dask(*args: str) -> list[str]:
    """The command line of ``dask ARGS`` with this interpreter."""
    return [sys.executable, "-m", "dask", *args]


@dataclass
class Cluster:
    """The scheduler's address, its process and the worker processes (to kill one)."""

    address: str
    scheduler: subprocess.Popen
    workers: list[subprocess.Popen]


@contextlib.contextmanager
def cluster(tmp_path: Path, n_workers: int = 2) -> Iterator[Cluster]:
    """A scheduler on 127.0.0.1 and ``n_workers`` single-threaded workers without a nanny
    (so that killing a worker's pid removes that worker), no dashboards."""
    port = free_tcp_port()
    address = f"tcp://{LOOPBACK}:{port}"
    with contextlib.ExitStack() as stack:
        scheduler = stack.enter_context(process(
            dask("scheduler", "--host", LOOPBACK, "--port", str(port), *NO_DASHBOARD),
            tmp_path / "scheduler.log", ready="Scheduler at:", ready_timeout_s=READY_TIMEOUT_S))
        workers = [stack.enter_context(process(
            dask("worker", address, "--host", LOOPBACK, *NO_DASHBOARD, "--no-nanny",
                 "--nthreads", "1", "--name", f"w{i}"),
            tmp_path / f"worker{i}.log", ready="Registered to:",
            ready_timeout_s=READY_TIMEOUT_S)) for i in range(n_workers)]
        yield Cluster(address, scheduler, workers)
