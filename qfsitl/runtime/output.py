"""Write a run's results: timeseries.csv, metrics.json, PNG plots and a printed summary.

Shared by ``simulate`` and ``offboard`` so both produce the same files. The timeseries is
streamed during the flight (``qfsitl.runtime.run_log.RunLog``); at the end come the
metrics (from the running sums) and the plots (from the decimated rows).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from qfsitl.analysis.metrics import check_tolerances, summary, write_metrics_json
from qfsitl.analysis.plots import plot_files, plot_run
from qfsitl.runtime.background import Forked
from qfsitl.runtime.plot_workers import PlotWorkers
from qfsitl.runtime.run_log import RunLog

#: The line that says how long after the flight the files were complete (benches read it).
FINISHED_TEXT = "files complete"

#: ``metrics.json`` ``check.status`` of a flight that did not complete.
CHECK_NOT_CHECKED = "not checked"


def write_results(out_dir: str | Path, timeseries: Path, plot_columns: Mapping[str, np.ndarray],
                  metrics: Mapping[str, Any], *, title: str,
                  others: Mapping[str, Mapping[str, np.ndarray]] | None = None,
                  workers: PlotWorkers | None = None, plots: bool = True) -> list[Path]:
    """Write the rest of a run's files beside its streamed ``timeseries``: metrics.json and
    (``plots``) the plots of ``plot_columns``; returns every path. ``workers`` (forked before
    the flight, matplotlib imported meanwhile) draw them; without them, or if they fail, the
    overview plot is drawn by a child forked now while this process draws the rest (two
    cores, half the wait)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if not plots:
        write_metrics_json(out / "metrics.json", metrics)
        return [timeseries, out / "metrics.json"]
    handed = workers is not None and workers.draw(plot_columns, out, title=title,
                                                  others=others)
    write_metrics_json(out / "metrics.json", metrics)
    if not (handed and workers is not None and workers.join()):
        overview = Forked(lambda: plot_run(plot_columns, out, title=title, others=others,
                                           per_axis=False))
        plot_run(plot_columns, out, title=title, others=others, overview=False)
        overview.join()
    return [timeseries, out / "metrics.json", *plot_files(out)]


def print_outcome(metrics: Mapping[str, Any], paths: list[Path], failures: list[str]) -> None:
    """What follows the metrics' summary at the end of a run: the files, the check."""
    print(f"wrote {paths[0].parent}/: " + ", ".join(p.name for p in paths))
    if not metrics.get("complete", True):
        print("flight incomplete: the tolerances were not checked")
    elif failures:
        print("CHECK FAILED: " + "; ".join(failures))
    elif "check" in metrics:
        print("check passed")


def report_run(mission: Any, log: RunLog, metrics: dict[str, Any], out_dir: str | Path, *,
               others: Mapping[str, Mapping[str, np.ndarray]] | None = None,
               workers: PlotWorkers | None = None, plots: bool = True) -> list[str]:
    """Close the run's ``log`` (streamed into ``out_dir``), check the mission's tolerances
    into ``metrics`` (``log.result``), write the other files (the plots if ``plots``), print
    the summary;
    returns the failures (empty when all hold). An incomplete flight (``complete`` false) is
    not checked: ``check.status`` says "not checked" and ``failures`` is null, never an empty
    list that would read as a pass."""
    c = mission.check
    checked = metrics.get("complete", True)
    failures = check_tolerances(metrics, c.axes, c.rms_fraction, c.max_fraction) \
        if checked else []
    status = CHECK_NOT_CHECKED if not checked else "failed" if failures else "passed"
    metrics["check"] = {"axes": list(c.axes), "rms_fraction": c.rms_fraction,
                        "max_fraction": c.max_fraction, "status": status,
                        "failures": failures if checked else None}
    print(summary(metrics), flush=True)  # the result first, then the files
    timeseries = log.close()
    assert timeseries is not None, "a reported run's log is written to a directory"
    paths = write_results(out_dir, timeseries, log.plot_columns(), metrics, title=mission.name,
                          others=others, workers=workers, plots=plots)
    print_outcome(metrics, paths, failures)
    return failures


def report_log(mission: Any, log: RunLog, out_dir: str | Path, *,
               wall_time_s: float | None = None, extra: dict[str, Any] | None = None,
               others: Mapping[str, Mapping[str, np.ndarray]] | None = None,
               flight_end_s: float | None = None,
               workers: PlotWorkers | None = None, plots: bool = True) -> list[str] | None:
    """``report_run`` of a streamed ``log``: closed, its metrics (``extra`` fields), every
    file; None (nothing written, nothing printed) when it holds no row. With
    ``flight_end_s`` (``time.monotonic()`` when the flight ended) it prints how long after
    the flight the files were complete."""
    log.close()
    if not log.rows:
        return None
    metrics = log.result(wall_time_s=wall_time_s, extra=extra)
    failures = report_run(mission, log, metrics, out_dir, others=others, workers=workers,
                          plots=plots)
    if flight_end_s is not None:
        print(f"{FINISHED_TEXT} {time.monotonic() - flight_end_s:.2f} s after the flight")
    return failures
