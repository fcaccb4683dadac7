"""``qfsitl simulate``: the in-process closed loop from the command line."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from qfsitl.analysis.log_formats import LOG_FORMATS, add_plots_arg
from qfsitl.compose.closed_loop import fly, run_extra
from qfsitl.mission import MissionError, load_mission
from qfsitl.runtime import phases
from qfsitl.runtime.output import report_log
from qfsitl.runtime.plot_workers import PlotWorkers
from qfsitl.runtime.run_log import RunLog


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``simulate`` subcommand."""
    p = sub.add_parser("simulate")
    p.add_argument("--mission", required=True, help="mission YAML file")
    p.add_argument("--out", default=None, help="output directory (default out/<mission>)")
    p.add_argument("--seed", type=int, default=None, help="override the mission's seed")
    p.add_argument("--compare", metavar="MISSION", default=None,
                   help="also fly this mission and draw it dash-dotted (e.g. Fig. 2 without "
                        "the yaw compensator)")
    p.add_argument("--check", action="store_true",
                   help="exit 1 when the mission's tolerances fail")
    p.add_argument("--format", choices=LOG_FORMATS, default="csv",
                   help="the timeseries file, written as the flight goes (default csv)")
    add_plots_arg(p)
    p.add_argument("--quiet", action="store_true", help="no progress display")
    p.set_defaults(func=run_simulate)


def run_simulate(args: argparse.Namespace) -> int:
    """Run, write the results, print the summary; exit status per ``--check``."""
    try:
        mission = load_mission(args.mission)
        other = load_mission(args.compare) if args.compare else None
    except MissionError as exc:
        print(f"error: {exc}")
        return 2
    if args.seed is not None:
        mission = mission.model_copy(update={"seed": args.seed})
    out = Path(args.out) if args.out else Path("out") / Path(args.mission).stem
    # forked before any thread: they import matplotlib while the kernels load and the run flies
    workers = PlotWorkers() if args.plots else None
    try:
        log = RunLog(out, args.format, background=True)  # written while the next rows fly
        wall = fly(mission, log.append, progress=not args.quiet)
        flight_end = time.monotonic()
        others = {}
        if other is not None and args.plots:  # only drawn: its rows kept for the plots
            other_log = RunLog(None)
            fly(other, other_log.append, progress=not args.quiet)
            others[other.name] = other_log.plot_columns()
        failures = report_log(mission, log, out, wall_time_s=wall, extra=run_extra(mission),
                              others=others, flight_end_s=flight_end, workers=workers,
                              plots=args.plots)
    finally:
        if workers is not None:
            workers.close()  # not handed any plots (an error, no row): they exit
    phases.mark("simulate", "files")
    return 1 if (args.check and failures) else 0
