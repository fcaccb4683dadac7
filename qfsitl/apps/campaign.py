"""``qfsitl campaign``: Monte Carlo and grid sweeps of a mission, on a Dask cluster."""

from __future__ import annotations

import argparse
import contextlib
import signal
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

from qfsitl.campaign.plan import (
    BATCH_SIM_S,
    BATCHES_PER_WORKER,
    CampaignSpec,
    RunPlan,
    plan_runs,
)
from qfsitl.campaign.report import report_workers, write_report
from qfsitl.campaign.store import RUNS_FILE, TRAJECTORIES_FILE, CampaignDirError, CampaignStore
from qfsitl.campaign.summary import summary_text
from qfsitl.compose.campaign import CampaignError, base_mission, campaign_spec, check_plans
from qfsitl.mavlink.ports import LOOPBACK
from qfsitl.mission import Mission, MissionError, load_mission
from qfsitl.runtime.exit_codes import (
    EXIT_BAD_INPUT,
    EXIT_CLUSTER_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
)


@contextlib.contextmanager
def _stop_on_signals() -> Iterator[Callable[[], bool]]:
    """While inside, SIGINT (Ctrl-C) and SIGTERM ask the campaign to stop (finished batches
    kept): the flag this yields, which ``fly_runs`` looks at between batches. Not an
    exception raised wherever the main thread is, which inside Dask's client can leave a
    lock held and the process hung. A second signal raises KeyboardInterrupt at once (a
    cluster that does not start, say)."""
    stop = threading.Event()

    def handler(_signum: int, _frame: object) -> None:
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop.is_set
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``campaign`` subcommand."""
    p = sub.add_parser("campaign")
    p.add_argument("--mission", required=True, help="mission YAML file (its campaign section, "
                                                     "if any, is the default spec)")
    p.add_argument("--runs", type=_positive, default=None,
                   help="runs (per grid point with grid axes); default the mission's "
                        "campaign.runs, else 100")
    p.add_argument("--seed", type=int, default=None,
                   help="campaign seed: run i is determined by (seed, i); default "
                        "campaign.seed, else 0")
    p.add_argument("--vary", action="append", default=[], metavar="PATH=DIST",
                   help="vary a mission field, e.g. controller.estimates.mass_scale="
                        "uniform(0.8,1.2), wind.velocity_m_s[0]=normal(0,1), "
                        "controller.rate_hz=grid(100,250); repeatable")
    p.add_argument("--out", default=None, help="output directory (default "
                                               "out/campaign-<mission>); resumes if it holds "
                                               "this campaign")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786",
                   help=f"an existing Dask scheduler (default: a local cluster on {LOOPBACK})")
    p.add_argument("--workers", type=_positive, default=None,
                   help="worker processes of the local cluster (default: one per CPU)")
    p.add_argument("--batch-size", type=_positive, default=None,
                   help=f"runs per Dask task (default: ~{BATCH_SIM_S:g} s of simulated time, "
                        f"at least {BATCHES_PER_WORKER} tasks per worker)")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    p.set_defaults(func=run_campaign)


def run_campaign(args: argparse.Namespace) -> int:
    """Check everything, fly the runs not done yet, write the tables, summary and plots."""
    try:
        mission = load_mission(args.mission)
        spec = campaign_spec(mission, args.vary, args.runs, args.seed)
        base = base_mission(mission)
        plans = plan_runs(spec)
        check_plans(base, plans)
    except (MissionError, CampaignError) as exc:
        print(f"error: {exc}")
        return EXIT_BAD_INPUT
    except (ValueError, OverflowError) as exc:  # numpy refusing a distribution's arguments
        print(f"error: --vary: cannot draw from {', '.join(args.vary)}: {exc}")
        return EXIT_BAD_INPUT
    out = Path(args.out) if args.out else Path("out") / f"campaign-{Path(args.mission).stem}"
    store = CampaignStore(out)
    varied = [v.path for v in spec.varies]
    try:
        store.open(spec.fingerprint(base.model_dump_json()), {
            "mission": str(args.mission), "runs": spec.runs, "seed": spec.seed,
            "total_runs": spec.total_runs,
            "vary": {v.path: v.distribution.text for v in spec.varies}})
    except CampaignDirError as exc:
        print(f"error: {exc}")
        return EXIT_BAD_INPUT
    done = store.done_runs()
    pending = [p for p in plans if p.index not in done]
    print(f"campaign {mission.name}: {spec.total_runs} runs of {mission.duration_s:g} s, "
          f"varying {', '.join(varied) or 'nothing but the seed'}; "
          f"{len(done)} already in {out}, {len(pending)} to fly", flush=True)
    # forked before the cluster's threads: they import matplotlib while the runs fly
    workers = report_workers()
    try:
        failed = _fly_pending(args, base, spec, store, out, pending, len(done))
        if failed is not None:
            return failed
        runs, trajectories = store.finalize()
        summary, paths = write_report(out, runs, trajectories, varied, mission.name,
                                      workers=workers)
        print(summary_text(summary))
        print(f"wrote {out}/: {RUNS_FILE}, {TRAJECTORIES_FILE}, "
              + ", ".join(p.name for p in paths))
        return EXIT_OK
    finally:
        workers.close()  # not handed the tables (an error, an interrupt): they exit


def _fly_pending(args: argparse.Namespace, base: Mission, spec: CampaignSpec,
                 store: CampaignStore, out: Path, pending: list[RunPlan], done: int
                 ) -> int | None:
    """Fly the ``pending`` runs on the cluster; None when all are in ``store``, else the
    exit status (interrupted, unreachable scheduler, failed cluster) after saying so. Dask
    is imported here, after the report's workers were forked: they import matplotlib
    meanwhile."""
    from qfsitl.compose.campaign_dask import dask_client, fly_runs, worker_count

    try:
        if pending:
            with _stop_on_signals() as stopping, \
                    dask_client(args.scheduler, args.workers) as client:
                where = args.scheduler or f"a local cluster on {LOOPBACK}"
                print(f"on {where} with {worker_count(client)} workers", flush=True)
                fly_runs(client, base, pending, store, size=args.batch_size,
                         total=spec.total_runs, done=done, progress=not args.quiet,
                         stop=stopping)
    except KeyboardInterrupt:
        print(f"interrupted: {len(store.done_runs())} of {spec.total_runs} runs are in {out}; "
              "the same command resumes", flush=True)
        return EXIT_INTERRUPTED
    except (OSError, TimeoutError) as exc:
        print(f"error: cannot reach the Dask scheduler {args.scheduler}: {exc}", flush=True)
        return EXIT_BAD_INPUT
    except Exception as exc:  # the cluster's failure (e.g. KilledWorker), not a run's
        print(f"error: the cluster failed: {type(exc).__name__}: {exc}; "
              f"{len(store.done_runs())} of {spec.total_runs} runs are in {out}; "
              "the same command resumes", flush=True)
        return EXIT_CLUSTER_FAILED
    return None
