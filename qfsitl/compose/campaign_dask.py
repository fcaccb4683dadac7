"""Fly a campaign's runs on Dask: a local cluster on 127.0.0.1 sized to the machine, or the
cluster of ``--scheduler tcp://HOST:8786`` (dask scheduler / dask worker, Kubernetes, HPC).

Runs go in batches (one task each) of about ``BATCH_SIM_S`` (``qfsitl.campaign.plan``) of
simulated time, so a task takes seconds and scheduling it milliseconds, but never so few
batches that a worker idles. Each finished batch is written to the store at once; a worker
lost mid-campaign has its tasks flown again by the scheduler on the others, so no run is
lost.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

import dask
from dask.distributed import Client, LocalCluster, as_completed

from qfsitl.campaign.plan import BATCH_SIM_S, BATCHES_PER_WORKER, RunPlan, batches
from qfsitl.campaign.store import CampaignStore
from qfsitl.compose.campaign import run_batch
from qfsitl.mavlink.ports import LOOPBACK
from qfsitl.mission import Mission
from qfsitl.runtime.progress import Progress

CONNECT_TIMEOUT_S = 30
#: wall s between looks at a campaign's stop flag while its batches fly (``fly_runs``)
STOP_POLL_S = 0.02
#: The variable Dask's nanny sets in its worker that the campaign's workers go without
#: (64 KiB: memory handed back to the OS at once, and glibc's adaptive mmap threshold off,
#: so that every array of a run is fresh pages again): a run cost ≈ 30 % more CPU with it
#: (docs/benchmarks.md, campaigns).
UNSET_WORKER_VARIABLE = "MALLOC_TRIM_THRESHOLD_"
#: The local cluster's Dask configuration (None unsets a ``pre-spawn-environ`` variable).
LOCAL_WORKER_CONFIG = {f"distributed.nanny.pre-spawn-environ.{UNSET_WORKER_VARIABLE}": None}
#: The same for ``dask worker`` processes started by hand: their environment.
WORKER_ENV = {"DASK_DISTRIBUTED__NANNY__PRE_SPAWN_ENVIRON": repr({UNSET_WORKER_VARIABLE: None})}


def default_workers() -> int:
    """Worker processes of the local cluster: one per CPU this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def batch_size(n_runs: int, duration_s: float, workers: int) -> int:
    """Runs per task: ~BATCH_SIM_S of simulated time, >= BATCHES_PER_WORKER tasks per worker."""
    by_time = max(1, math.ceil(BATCH_SIM_S / duration_s))
    by_balance = max(1, math.ceil(n_runs / (BATCHES_PER_WORKER * max(1, workers))))
    return min(by_time, by_balance)


@contextmanager
def dask_client(scheduler: str | None, workers: int | None) -> Iterator[Client]:
    """A client of the cluster at ``scheduler``, or of a new local one on 127.0.0.1 with
    ``workers`` single-threaded worker processes (default: one per CPU), no dashboard.

    The caller's main module must be importable without side effects (``if __name__ ==
    "__main__":``): the local workers are spawned processes."""
    if scheduler:
        with Client(scheduler, timeout=CONNECT_TIMEOUT_S) as client:
            yield client
        return
    # no dashboard; the scheduler's HTTP server (health, metrics) on a free loopback port
    with dask.config.set(LOCAL_WORKER_CONFIG), LocalCluster(
            n_workers=workers or default_workers(), threads_per_worker=1, processes=True,
            host=LOOPBACK, dashboard_address=None,
            scheduler_kwargs={"dashboard_address": f"{LOOPBACK}:0"},
            silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        yield client


def worker_count(client: Client) -> int:
    """Workers the cluster has now."""
    return len(client.scheduler_info().get("workers", {}))


def fly_runs(client: Client, base: Mission, plans: Sequence[RunPlan], store: CampaignStore, *,
             size: int | None = None, total: int | None = None, done: int = 0,
             progress: bool = True, stop: Callable[[], bool] = lambda: False) -> int:
    """Fly ``plans`` on ``client``'s cluster in batches, writing each finished batch to
    ``store``; returns the runs flown. ``total``/``done`` are for the progress display.

    ``stop`` is looked at every ``STOP_POLL_S`` of wall time and before each finished batch
    is written: True raises KeyboardInterrupt here (the batches written are kept, the rest
    cancelled), so that a signal never raises inside Dask's client (``qfsitl campaign``'s
    SIGINT/SIGTERM only set a flag: an exception raised wherever the main thread was hung an
    interrupted campaign once, for the test's 300 s)."""
    if not plans:
        return 0
    size = size or batch_size(len(plans), base.duration_s, worker_count(client))
    futures = [client.submit(run_batch, base, batch, pure=False)
               for batch in batches(plans, size)]
    bar = Progress(float(total or len(plans)), "campaign", unit="runs", enabled=progress)
    flown = 0
    finished = as_completed(futures)
    try:
        while finished.count():  # batches not yet taken, finished or not
            if stop():
                raise KeyboardInterrupt
            ready = finished.next_batch(block=False)
            if not ready:
                time.sleep(STOP_POLL_S)
            for future in ready:
                if stop():  # before each batch is kept too: many may finish at once
                    raise KeyboardInterrupt
                result = future.result()  # a failed batch raises its error (the cluster's)
                store.write_batch(result["rows"], result["trajectories"])
                flown += len(result["rows"])
                bar.update(float(done + flown))
    finally:
        client.cancel([f for f in futures if not f.done()])
    bar.close(float(done + flown))
    return flown
