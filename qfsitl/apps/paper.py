"""``qfsitl paper``: fly every figure of §V and write the reproduction report.

Each figure's missions (``qfsitl.compose.paper.FIGURES``) are flown in ``simulate`` (default),
with ``--sitl`` through the vehicle and offboard processes (``qfsitl run``, lockstep), or with
``--stack px4|ardupilot`` through a real flight stack (``qfsitl run --stack``). The checks, the
identified loops and the plots go into ``report.html`` (self-contained), ``report.md`` and
``summary.json``; each flight's own files into ``runs/<key>/``. Exit status 0 when every check
passed, 1 when one failed or could not be checked, 2 for bad input.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any

from qfsitl.analysis.metrics import write_metrics_json
from qfsitl.analysis.plots import plot_normalised, plot_run
from qfsitl.analysis.report_page import verdict, write_report
from qfsitl.analysis.timeseries import read_csv, write_csv
from qfsitl.compose.closed_loop import simulate
from qfsitl.compose.paper import (
    FIGURES,
    NOT_THROUGH_A_STACK,
    Flight,
    PaperFigure,
    PaperResult,
    PaperRun,
    evaluate,
    judged,
)
from qfsitl.mission import Mission, MissionError, load_mission
from qfsitl.runtime.exit_codes import EXIT_BAD_INPUT, EXIT_CHECK_FAILED, EXIT_OK
from qfsitl.runtime.flightstacks import missing
from qfsitl.runtime.plot_workers import PlotWorkers, import_pyplot
from qfsitl.runtime.progress import Progress
from sim_vehicle.bridge.rates import PAPER_STACK_RATES

#: The missions shipped with qfsitl (beside the package in a checkout).
DEFAULT_MISSIONS = Path(__file__).resolve().parents[2] / "missions"
#: Through a flight stack: the flight of Fig. 2 also carries the attitude step experiment
#: (``qfsitl run --attitude-steps``), which identifies the stack's attitude loop.
STEP_EXPERIMENT_RUN = "steps"
#: Through a flight stack the figures are flown as fast as the machine allows (0; a speed-up
#: F caps it, ``--stack-speed``), the companion at the mission's own control rate (the
#: paper's 250 Hz; ``--rate``). The speed-up does not change the closed loop: the companion
#: is in the lockstep (``run --stack``'s companion gate, ``sim_vehicle.bridge.companion_gate``),
#: so each setpoint reaches the stack within half a control period of stack time of its
#: estimate, however slow the companion is in wall time. Before the gate, an uncapped stack
#: multiplied the companion's computing time by its speed-up, and Fig. 3's 5 m steps, which
#: command 55° of tilt and 1.8 m g of thrust at once, turn a delay δ in the attitude path into
#: vertical speed: (U1/m)(1 − cos 55°)·δ = 7.4 m/s² · δ, about 2 mm of the z excursion per ms
#: (19 mm measured at 50 Hz: 0.4 % of the 5 m step, where the ideal loop already takes 2.7 of
#: Fig. 3's 3 %); so the figures were flown at real time (12 min a stack, 2 min now).
PAPER_STACK_SPEED = 0.0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``paper`` subcommand."""
    p = sub.add_parser("paper")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--sitl", action="store_true",
                   help="fly through the vehicle and offboard processes (qfsitl run, lockstep)")
    p.add_argument("--stack", choices=("px4", "ardupilot"), default=None,
                   help="fly through a real flight stack (qfsitl run --stack; implies --sitl)")
    p.add_argument("--stack-speed", type=float, default=PAPER_STACK_SPEED, metavar="F",
                   help="--stack: cap the stack's speed at F x real time, 0 for as fast as "
                        f"the machine allows (default {PAPER_STACK_SPEED:g}: the companion is in "
                        "the lockstep, so the speed-up leaves the closed loop as it is)")
    p.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="--stack: the companion's control rate (qfsitl run --rate; default: "
                        "each mission's own, the paper's 250 Hz)")
    p.add_argument("--instance", type=int, default=None, metavar="N",
                   help="--sitl/--stack: the instance the flights use (qfsitl run --instance; "
                        "default 0)")
    p.add_argument("--figures", default="2,3,4,5", metavar="LIST",
                   help="figures to fly, comma-separated (default 2,3,4,5)")
    p.add_argument("--missions", default=str(DEFAULT_MISSIONS), metavar="DIR",
                   help="where the figures' mission files are (default: qfsitl's missions/)")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    p.set_defaults(func=run_paper)


def _figures(text: str) -> tuple[PaperFigure, ...]:
    known = {f.number: f for f in FIGURES}
    try:
        wanted = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        wanted = []
    if not wanted or any(n not in known for n in wanted):
        raise ValueError(f"--figures: a comma-separated list of {sorted(known)}, got {text!r}")
    return tuple(known[n] for n in sorted(set(wanted)))


def _mode(args: argparse.Namespace) -> str:
    if args.stack:
        return f"{args.stack} SITL through the bridge and the companion"
    return "the vehicle and offboard processes (lockstep)" if args.sitl else "simulate"


def fly_process(mission_file: Path, run_dir: Path, args: argparse.Namespace,
                mission: Mission) -> Flight:
    """One flight through ``qfsitl run`` (its output in ``run_dir/run.log``): its timeseries
    and metrics, not its own plots (``--no-plots``: the report draws the figures)."""
    cmd = [sys.executable, "-m", "qfsitl", "run", "--mission", str(mission_file),
           "--out", str(run_dir), "--quiet", "--no-telemetry", "--no-plots"]
    if args.instance is not None:
        cmd += ["--instance", str(args.instance)]
    if args.stack:
        cmd += ["--stack", args.stack, "--stack-rates", PAPER_STACK_RATES]
        if args.stack_speed:
            cmd += ["--stack-speed", str(args.stack_speed)]
        cmd += ["--rate", str(args.rate or mission.controller.rate_hz)]
        if run_dir.name == STEP_EXPERIMENT_RUN:
            cmd.append("--attitude-steps")
    run_dir.mkdir(parents=True, exist_ok=True)
    with open(run_dir / "run.log", "w", encoding="utf-8") as log:
        rc = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, check=False).returncode
    csv, metrics = run_dir / "timeseries.csv", run_dir / "metrics.json"
    if not (csv.exists() and metrics.exists()):
        return Flight(mission, {}, {"complete": False, "exit_status": rc})
    m = json.loads(metrics.read_text())
    m.setdefault("exit_status", rc)
    return Flight(mission, read_csv(csv), m)


def fly_in_process(mission: Mission, run_dir: Path) -> Flight:
    """One flight in ``simulate``; its log and metrics also written to ``run_dir``."""
    result = simulate(mission, progress=False)
    run_dir.mkdir(parents=True, exist_ok=True)
    write_csv(result.columns, run_dir / "timeseries.csv")
    write_metrics_json(run_dir / "metrics.json", result.metrics)
    return Flight(mission, result.columns, result.metrics)


#: One drawing of the report: ``plot_run`` or ``plot_normalised`` ("run" / "normalised"),
#: its positional and keyword arguments (picklable: a plot worker draws it).
PlotJob = tuple[str, tuple[Any, ...], dict[str, Any]]

_DRAWERS: dict[str, Callable[..., object]] = {"run": plot_run, "normalised": plot_normalised}


def plot_jobs(figures: tuple[PaperFigure, ...], flights: dict[str, Flight],
              out: Path) -> tuple[list[PlotJob], dict[int, list[Path]]]:
    """The report's drawings of ``figures`` and, per figure, the images they write."""
    jobs: list[PlotJob] = []
    images: dict[int, list[Path]] = {}
    for fig in figures:
        fl = [(r, flights[r.key]) for r in fig.runs if judged(r, flights)]
        if not fl:
            continue
        d = out / "figures" / f"fig{fig.number}"
        if fig.number == 3:
            runs = {r.label: (f.columns, {a: f.metrics["axes"][a]["amplitude_m"]
                                          for a in ("x", "y", "z")}) for r, f in fl}
            jobs.append(("normalised", (runs, d / "normalised.png"),
                         {"title": "Fig. 3 — responses ÷ step amplitude"}))
            images[3] = [d / "normalised.png"]
            for r, f in fl:
                jobs.append(("run", (f.columns, d / r.key),
                             {"title": f"Fig. 3 — {r.label}", "per_axis": False}))
                images[3].append(d / r.key / "overview.png")
            continue
        (r0, f0), rest = fl[0], fl[1:]
        jobs.append(("run", (f0.columns, d),
                     {"title": f"Fig. {fig.number} — {f0.mission.name}",
                      "others": {r.label: f.columns for r, f in rest}, "label": r0.label,
                      "per_axis": False}))
        images[fig.number] = [d / "overview.png"]
    return jobs, images


def draw(jobs: list[PlotJob]) -> None:
    """Draw ``jobs`` here, in order."""
    for kind, args, kwargs in jobs:
        _DRAWERS[kind](*args, **kwargs)


def _draw_even(jobs: list[PlotJob]) -> None:
    draw(jobs[0::2])


def _draw_odd(jobs: list[PlotJob]) -> None:
    draw(jobs[1::2])


def plot_workers() -> PlotWorkers:
    """Two forked drawers for the report's figures, every other drawing each (matplotlib
    imported in them while the flights fly): fork before any thread."""
    return PlotWorkers(drawers=(_draw_even, _draw_odd), prepare=import_pyplot)


def _versions(args: argparse.Namespace) -> dict[str, str]:
    out = {"qfsitl": metadata.version("qfsitl"), "python": platform.python_version(),
           "platform": platform.platform()}
    for pkg in ("numpy", "scipy", "pymavlink", "numba"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    try:
        out["git commit"] = subprocess.run(
            ["git", "-C", str(DEFAULT_MISSIONS.parent), "rev-parse", "--short", "HEAD"],
            capture_output=True, text=True, check=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        out["git commit"] = "unknown"
    if args.stack:
        speed = "as fast as the machine allows" if not args.stack_speed else \
            f"speed-up {args.stack_speed:g}"
        rate = "each mission's own rate" if args.rate is None else f"{args.rate:g} Hz"
        speed += f", companion at {rate}"
        out["flight stack"] = f"{args.stack} ({speed})"
    return out


def build_summary(args: argparse.Namespace, figures: tuple[PaperFigure, ...],
                  flights: dict[str, Flight], result: PaperResult) -> dict[str, Any]:
    """The JSON-able content of summary.json (and of both report pages)."""
    checks = [c.as_dict() for c in result.checks]
    loops = [lp.as_dict() for lp in result.loops]
    counted = ([c for c in checks if c["applicable"]]
               + [lp for lp in loops if lp["passed"] is not None])
    figs = []
    for fig in figures:
        figs.append({"number": fig.number, "caption": fig.caption, "shows": fig.shows,
                     "note": NOT_THROUGH_A_STACK.get(fig.number, "") if args.stack else "",
                     "runs": {r.key: {"mission": flights[r.key].mission.name,
                                      "label": r.label,
                                      "complete": flights[r.key].complete,
                                      "lost_at_s": flights[r.key].lost_at_s,
                                      "axes": flights[r.key].metrics.get("axes", {})}
                              for r in fig.runs if r.key in flights},
                     "checks": [c for c in checks if c["figure"] == str(fig.number)]})
    return {
        "title": "qfsitl — reproduction of the paper's Figs. "
                 + ", ".join(str(f.number) for f in figures),
        "mode": _mode(args),
        "intro": "Each figure of §V beside ours: the paper's caption and claim, our flight "
                 "(reference dotted, ideal dashed, actual solid; actual − ideal in mm under "
                 "each axis) and every tolerance with its result. The ideal response is the "
                 "designed linear closed loop's response to the reference.",
        "all_passed": result.all_passed,
        "passed": sum(1 for c in counted if c["passed"] is True),
        "total": len(counted),
        "figures": figs, "loops": loops, "theory": result.theory,
        "versions": _versions(args),
        "seeds": {k: f.mission.seed for k, f in flights.items()},
    }


def run_paper(args: argparse.Namespace) -> int:
    """Fly, check, plot, write; 0 when every check passed."""
    try:
        figures = _figures(args.figures)
    except ValueError as exc:
        print(f"error: {exc}")
        return EXIT_BAD_INPUT
    if args.stack:
        why = missing(args.stack, None, None)
        if why:
            print(f"error: {why}")
            return EXIT_BAD_INPUT
    runs = [r for f in figures for r in f.runs
            if not (args.stack and f.number in NOT_THROUGH_A_STACK)]
    missions: dict[str, tuple[Path, Mission]] = {}
    for r in runs:
        path = Path(args.missions) / r.mission_file
        try:
            missions[r.key] = (path, load_mission(path))
        except MissionError as exc:
            print(f"error: {exc}")
            return EXIT_BAD_INPUT
    out = Path(args.out)
    workers = plot_workers()  # before any flight (and any thread)
    try:
        return _fly_and_report(args, figures, runs, missions, out, workers)
    finally:
        workers.close()  # reaped whatever happened (nothing drawn if never handed)


def _fly_and_report(args: argparse.Namespace, figures: tuple[PaperFigure, ...],
                    runs: list[PaperRun], missions: dict[str, tuple[Path, Mission]], out: Path,
                    workers: PlotWorkers) -> int:
    """Fly ``runs``, check, plot (``workers`` drawing while the checks are computed), write
    the report; the exit status."""
    bar = Progress(len(runs), "paper", unit="flights", enabled=not args.quiet, period_s=0.0)
    flights: dict[str, Flight] = {}
    for i, r in enumerate(runs):
        path, mission = missions[r.key]
        bar.label = f"paper: {r.key}"
        bar.update(i)
        run_dir = out / "runs" / r.key
        flights[r.key] = (fly_process(path, run_dir, args, mission)
                          if args.sitl or args.stack else fly_in_process(mission, run_dir))
    bar.label = "paper: checks"
    bar.close(len(runs))
    jobs, images = plot_jobs(figures, flights, out)
    handed = workers.hand(jobs)
    result = evaluate(flights, figures, stack=args.stack)
    drawn = workers.join()  # first, whatever ``hand`` said: none is drawing after it
    if not (handed and drawn):  # no fork here, or a worker failed: drawn here
        draw(jobs)
    summary = build_summary(args, figures, flights, result)
    paths = write_report(out, summary, images)
    for c in result.checks:
        mark = verdict(c.passed) if c.applicable else "n/a"
        print(f"Fig. {c.figure}  {mark:<11} {c.name}: {c.measured} "
              f"(required {c.required})")
    for lp in result.loops:
        print(f"loop    {verdict(lp.passed) if lp.passed is not None else 'shown':<11} "
              f"{lp.loop} ({lp.source}): {lp.identified_hz:.3f} Hz / ζ {lp.identified_zeta:.3f}"
              f" (design {lp.design_hz:.3f} Hz / ζ {lp.design_zeta:.3f})")
    print(f"{summary['passed']} of {summary['total']} checks pass"
          f"{'' if result.all_passed else ' — CHECKS FAILED'}")
    print("wrote " + ", ".join(str(p) for p in paths))
    return EXIT_OK if result.all_passed else EXIT_CHECK_FAILED
