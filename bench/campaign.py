"""Benchmark of ``qfsitl campaign``: runs of Fig. 2's steps cut to 40 s, on Dask.

Prints, side by side:
- the headline: ``--runs`` (default 1000) runs on the default local cluster (one worker per
  CPU), wall time against the target of 60 s, runs/s;
- the scaling: ``--scaling-runs`` runs on a local cluster of 1 worker and of 2 workers, and
  through a loopback cluster of ``dask scheduler`` + 2 ``dask worker`` processes
  (``--scheduler``), each as runs/s and as a ratio to the 1-worker case;
- the serial baseline: the same runs flown one after the other in this process, no Dask.
Cluster start-up (spawning workers, their imports) is timed apart from the flying; each
case flies a warm-up batch per worker first (imports, numba cache loads). Nothing here
fails on time.

Run: .venv/bin/python bench/campaign.py [--runs 1000] [--scaling-runs 100]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from qfsitl.campaign.plan import plan_runs
from qfsitl.campaign.report import write_report
from qfsitl.campaign.store import CampaignStore
from qfsitl.compose.campaign import base_mission, campaign_spec, fly, run_batch
from qfsitl.compose.campaign_dask import (
    dask_client,
    default_workers,
    fly_runs,
    worker_count,
)
from qfsitl.mission import load_mission, with_fields

ROOT = Path(__file__).resolve().parents[1]
DURATION_S = 40.0
TARGET_S = 60.0
VARY = ("controller.estimates.mass_scale=uniform(0.8, 1.2)",
        "wind.velocity_m_s[0]=normal(0, 1)")
NO_DASHBOARD = ("--no-dashboard", "--dashboard-address", "127.0.0.1:0")


def mission():
    """Fig. 2's steps, 40 s (the yaw step and the x, y, z steps up and x back)."""
    return with_fields(base_mission(load_mission(ROOT / "missions" / "steps.yaml")),
                       {"duration_s": DURATION_S})


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def loopback_cluster(n_workers: int) -> Iterator[str]:
    """``dask scheduler`` and ``n_workers`` ``dask worker`` processes on 127.0.0.1, stopped by
    their pids at the end."""
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs: list[subprocess.Popen] = []
    try:
        procs.append(subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host",
                                       "127.0.0.1", "--port", str(port), *NO_DASHBOARD],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        for i in range(n_workers):
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "dask", "worker", address, "--host", "127.0.0.1",
                 *NO_DASHBOARD, "--nthreads", "1", "--name", f"bench{i}"],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        yield address
    finally:
        for p in reversed(procs):
            p.terminate()
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def wait_for_workers(client, n: int) -> None:
    client.wait_for_workers(n, timeout=300)


def timed_case(label: str, scheduler: str | None, workers: int, runs: int, base,
               keep: Path | None = None) -> dict:
    """Start the cluster, warm every worker up, fly ``runs``; the figures of the case.
    ``keep``: write the campaign's tables, summary and plots there."""
    spec = campaign_spec(base, VARY, runs, seed=0)
    plans = plan_runs(spec)
    t0 = time.perf_counter()
    with dask_client(scheduler, None if scheduler else workers) as client:
        wait_for_workers(client, workers)
        started = time.perf_counter() - t0
        warm = plan_runs(campaign_spec(base, VARY, workers, seed=99))
        client.gather([client.submit(run_batch, base, [p], pure=False) for p in warm])
        with tempfile.TemporaryDirectory() as tmp:
            store = CampaignStore(keep or tmp)
            store.open(spec.fingerprint(base.model_dump_json()), {})
            t1 = time.perf_counter()
            fly_runs(client, base, plans, store, progress=True)
            wall = time.perf_counter() - t1
            n = worker_count(client)
            if keep is not None:
                runs_frame, traj = store.finalize()
                write_report(keep, runs_frame, traj, [v.path for v in spec.varies],
                             f"{base.name}, {DURATION_S:g} s")
    rate = runs / wall
    print(f"{label:<38} {n} workers  start {started:6.1f} s  fly {wall:7.1f} s  "
          f"{rate:6.2f} runs/s  {rate * DURATION_S:7.0f} sim s/s", flush=True)
    return {"label": label, "rate": rate, "wall": wall, "start": started}


def serial(runs: int, base) -> float:
    """Runs/s flown one after the other in this process (no Dask)."""
    plans = plan_runs(campaign_spec(base, VARY, runs, seed=0))
    fly(base, plans[0])  # warm up
    t0 = time.perf_counter()
    for p in plans:
        fly(base, p)
    rate = runs / (time.perf_counter() - t0)
    print(f"{'serial, this process, no Dask':<38} 1 process  {'':<14}  fly "
          f"{runs / rate:7.1f} s  {rate:6.2f} runs/s  {rate * DURATION_S:7.0f} sim s/s",
          flush=True)
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1000, help="runs of the headline case")
    parser.add_argument("--scaling-runs", type=int, default=100, help="runs per scaling case")
    parser.add_argument("--skip-headline", action="store_true")
    parser.add_argument("--out", type=Path, default=None,
                        help="keep the headline campaign's tables, summary and plots here")
    args = parser.parse_args()
    base = mission()
    cpus = default_workers()
    print(f"{DURATION_S:g} s missions of Fig. 2's steps, varying {', '.join(VARY)}; "
          f"{cpus} CPUs, load average {os.getloadavg()[0]:.1f}", flush=True)
    if not args.skip_headline:
        head = timed_case(f"headline: {args.runs} runs, local cluster", None, cpus,
                          args.runs, base, keep=args.out)
        total = head["start"] + head["wall"]
        print(f"headline: {args.runs} runs x {DURATION_S:g} s in {total:.0f} s wall "
              f"(start {head['start']:.0f} s + fly {head['wall']:.0f} s); target "
              f"<= {TARGET_S:g} s for 1000: {'met' if total <= TARGET_S else 'NOT met'}; "
              f"1000 runs at this rate: {1000 / head['rate'] + head['start']:.0f} s; "
              f"load average now {os.getloadavg()[0]:.1f}", flush=True)
    base_rate = serial(max(5, args.scaling_runs // 4), base)
    one = timed_case("local cluster, 1 worker", None, 1, args.scaling_runs, base)
    two = timed_case("local cluster, 2 workers", None, 2, args.scaling_runs, base)
    with loopback_cluster(2) as address:
        remote = timed_case("--scheduler, loopback dask cluster", address, 2,
                            args.scaling_runs, base)
    print(f"scaling 1 -> 2 workers: x{two['rate'] / one['rate']:.2f} (local), "
          f"x{remote['rate'] / one['rate']:.2f} (loopback cluster); "
          f"1 worker against serial: x{one['rate'] / base_rate:.2f}; "
          f"load average now {os.getloadavg()[0]:.1f}")

if __name__ == "__main__":
    main()
