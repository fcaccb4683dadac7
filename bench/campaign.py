"""Benchmark of ``qfsitl campaign``: runs of Fig. 5's 40 s mission (missions/mass_low_pd.yaml),
varying the mass estimate as issue 17's figure does, on Dask.

Prints, side by side:
- the headline: ``--runs`` (default 1000) runs on the default local cluster (one worker per
  CPU), wall time against the target of 20 s, runs/s, and the throughput as a ratio to
  (workers x the single-run rate of the serial baseline below, measured in the same run;
  target >= 0.5);
- the scaling: ``--scaling-runs`` runs on a local cluster of 1 worker and of 2 workers, and
  through a loopback cluster of ``dask scheduler`` + 2 ``dask worker`` processes
  (``--scheduler``), each as runs/s and as a ratio to the 1-worker case;
- the serial baseline: the same runs flown one after the other in this process, no Dask,
  each through the single-run ``simulate`` path.
Each case also prints the CPU time a run cost the workers (Dask's own threads included)
and this process (client and, locally, scheduler): on a machine shared with other work the
wall-time rates follow the load, the CPU per run much less.
Cluster start-up (spawning workers, their imports) is timed apart from the flying; each
case flies a warm-up batch per worker first (imports, numba cache loads). Nothing here
fails on time.

Run: .venv/bin/python bench/campaign.py [--runs 1000] [--scaling-runs 100] [--smoke]
"""

from __future__ import annotations

import argparse
import contextlib
import os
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
    WORKER_ENV,
    dask_client,
    default_workers,
    fly_runs,
    worker_count,
)
from qfsitl.mavlink.ports import LOOPBACK
from qfsitl.mission import load_mission
from qfsitl.runtime.ports import free_tcp_port

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "missions" / "mass_low_pd.yaml"
TARGET_S = 20.0  # 1000 runs, issue 17
TARGET_RATIO = 0.5  # of workers x the single-run rate
VARY = ("controller.estimates.mass_scale=uniform(0.7, 1.0)",)
SMOKE_RUNS = 4
NO_DASHBOARD = ("--no-dashboard", "--dashboard-address", f"{LOOPBACK}:0")


def mission():
    """Fig. 5's mission with the PD law, 40 s, as ``qfsitl campaign`` flies it."""
    return base_mission(load_mission(MISSION))


@contextlib.contextmanager
def loopback_cluster(n_workers: int) -> Iterator[str]:
    """``dask scheduler`` and ``n_workers`` ``dask worker`` processes on 127.0.0.1 (with the
    environment docs/campaigns.md advises), stopped by their pids at the end."""
    port = free_tcp_port()
    address = f"tcp://{LOOPBACK}:{port}"
    procs: list[subprocess.Popen] = []
    try:
        procs.append(subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host",
                                       LOOPBACK, "--port", str(port), *NO_DASHBOARD],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        for i in range(n_workers):
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "dask", "worker", address, "--host", LOOPBACK,
                 *NO_DASHBOARD, "--nthreads", "1", "--name", f"bench{i}"],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                env={**os.environ, **WORKER_ENV}))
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
        names = list(client.scheduler_info()["workers"])
        warm = plan_runs(campaign_spec(base, VARY, len(names), seed=99))
        client.gather([client.submit(run_batch, base, [p], workers=[w], pure=False)
                       for p, w in zip(warm, names, strict=True)])
        with tempfile.TemporaryDirectory() as tmp:
            store = CampaignStore(keep or tmp)
            store.open(spec.fingerprint(base.model_dump_json()), {})
            cpu0, mine0 = client.run(time.process_time), time.process_time()
            t1 = time.perf_counter()
            fly_runs(client, base, plans, store, progress=True)
            wall = time.perf_counter() - t1
            cpu1, mine = client.run(time.process_time), time.process_time() - mine0
            n = worker_count(client)
            if keep is not None:
                runs_frame, traj = store.finalize()
                write_report(keep, runs_frame, traj, [v.path for v in spec.varies],
                             f"{base.name}, {base.duration_s:g} s")
    rate = runs / wall
    worker_cpu = sum(cpu1[w] - cpu0[w] for w in cpu0 if w in cpu1)
    print(f"{label:<38} {n} workers  start {started:6.1f} s  fly {wall:7.1f} s  "
          f"{rate:6.2f} runs/s  {rate * base.duration_s:7.0f} sim s/s  CPU a run: workers "
          f"{worker_cpu / runs * 1e3:5.1f} ms, this process {mine / runs * 1e3:4.1f} ms; "
          f"load {os.getloadavg()[0]:.1f}", flush=True)
    return {"label": label, "rate": rate, "wall": wall, "start": started, "workers": n,
            "cpu": worker_cpu / runs}


def serial(runs: int, base) -> tuple[float, float]:
    """Runs/s of the single-run ``simulate`` path (``compose.campaign.fly``: simulate, its
    metrics, the run's row), one after the other in this process, no Dask."""
    plans = plan_runs(campaign_spec(base, VARY, runs, seed=0))
    fly(base, plans[0])  # warm up
    t0, cpu0 = time.perf_counter(), time.process_time()
    for p in plans:
        fly(base, p)
    rate = runs / (time.perf_counter() - t0)
    cpu = (time.process_time() - cpu0) / runs
    print(f"{'serial simulate, this process, no Dask':<38} 1 process  {'':<14}  fly "
          f"{runs / rate:7.1f} s  {rate:6.2f} runs/s  {rate * base.duration_s:7.0f} sim s/s  "
          f"CPU a run: {cpu * 1e3:5.1f} ms; load {os.getloadavg()[0]:.1f}", flush=True)
    return rate, cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1000, help="runs of the headline case")
    parser.add_argument("--scaling-runs", type=int, default=100, help="runs per scaling case")
    parser.add_argument("--skip-headline", action="store_true")
    parser.add_argument("--smoke", action="store_true",
                        help=f"tiny size: {SMOKE_RUNS} runs a case, no loopback cluster "
                             "(checks the bench runs)")
    parser.add_argument("--out", type=Path, default=None,
                        help="keep the headline campaign's tables, summary and plots here")
    args = parser.parse_args()
    if args.smoke:
        args.runs = args.scaling_runs = SMOKE_RUNS
    base = mission()
    cpus = default_workers()
    print(f"{base.duration_s:g} s runs of {MISSION.name}, varying {', '.join(VARY)}; "
          f"{cpus} CPUs, load average {os.getloadavg()[0]:.1f}", flush=True)
    base_rate, base_cpu = serial(max(2, args.scaling_runs // 2), base)
    if not args.skip_headline:
        head = timed_case(f"headline: {args.runs} runs, local cluster", None, cpus,
                          args.runs, base, keep=args.out)
        total = head["start"] + head["wall"]
        print(f"headline: {args.runs} runs x {base.duration_s:g} s in {total:.1f} s wall "
              f"(start {head['start']:.1f} s + fly {head['wall']:.1f} s); "
              f"1000 runs at this rate: {1000 / head['rate'] + head['start']:.0f} s "
              f"(target <= {TARGET_S:g} s: "
              f"{'met' if 1000 / head['rate'] + head['start'] <= TARGET_S else 'NOT met'})",
              flush=True)
        ratio = head["rate"] / (head["workers"] * base_rate)
        print(f"throughput ratio: {head['rate']:.2f} runs/s / ({head['workers']} workers x "
              f"{base_rate:.2f} runs/s single-run) = {ratio:.2f} (target >= {TARGET_RATIO:g}: "
              f"{'met' if ratio >= TARGET_RATIO else 'NOT met'}); with the start-up: "
              f"{args.runs / total / (head['workers'] * base_rate):.2f}; CPU a run "
              f"{head['cpu'] * 1e3:.1f} ms in the workers against {base_cpu * 1e3:.1f} ms "
              f"serial; load average now {os.getloadavg()[0]:.1f}", flush=True)
    one = timed_case("local cluster, 1 worker", None, 1, args.scaling_runs, base)
    two = timed_case("local cluster, 2 workers", None, 2, args.scaling_runs, base)
    remote = None
    if not args.smoke:
        with loopback_cluster(2) as address:
            remote = timed_case("--scheduler, loopback dask cluster", address, 2,
                                args.scaling_runs, base)
    loop = "" if remote is None else f", x{remote['rate'] / one['rate']:.2f} (loopback cluster)"
    print(f"scaling 1 -> 2 workers: x{two['rate'] / one['rate']:.2f} (local){loop}; "
          f"1 worker against serial: x{one['rate'] / base_rate:.2f}; "
          f"load average now {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
