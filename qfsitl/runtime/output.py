"""Write a run's results: timeseries.csv, metrics.json, PNG plots and a printed summary.

Shared by ``simulate`` and ``offboard`` so both produce the same files.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from qfsitl.analysis.metrics import check_tolerances, summary
from qfsitl.analysis.plots import plot_run
from qfsitl.analysis.timeseries import write_csv
from qfsitl.runtime.background import Forked

#: ``metrics.json`` ``check.status`` of a flight that did not complete.
CHECK_NOT_CHECKED = "not checked"


def write_results(out_dir: str | Path, columns: Mapping[str, np.ndarray],
                  metrics: Mapping[str, Any], *, title: str,
                  others: Mapping[str, Mapping[str, np.ndarray]] | None = None) -> list[Path]:
    """Write every output file of a run; returns the paths written. The overview plot is
    drawn by a forked child while this process writes the rest (two cores, half the wait)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    overview = Forked(lambda: plot_run(columns, out, title=title, others=others,
                                       per_axis=False))
    write_csv(columns, out / "timeseries.csv")
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    plots = plot_run(columns, out, title=title, others=others, overview=False)
    overview.join()
    return [out / "timeseries.csv", out / "metrics.json", *plots, out / "overview.png"]


def print_outcome(metrics: Mapping[str, Any], paths: list[Path], failures: list[str]) -> None:
    """What follows the metrics' summary at the end of a run: the files, the check."""
    print(f"wrote {paths[0].parent}/: " + ", ".join(p.name for p in paths))
    if not metrics.get("complete", True):
        print("flight incomplete: the tolerances were not checked")
    elif failures:
        print("CHECK FAILED: " + "; ".join(failures))
    elif "check" in metrics:
        print("check passed")


def report_run(mission: Any, columns: Mapping[str, np.ndarray], metrics: dict[str, Any],
               out_dir: str | Path, *,
               others: Mapping[str, Mapping[str, np.ndarray]] | None = None) -> list[str]:
    """Check the mission's tolerances into ``metrics``, write every file, print the summary;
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
    paths = write_results(out_dir, columns, metrics, title=mission.name, others=others)
    print_outcome(metrics, paths, failures)
    return failures
