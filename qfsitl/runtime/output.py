"""Write a run's results: timeseries.csv, metrics.json, PNG plots and a printed summary.

Shared by ``simulate`` and ``offboard`` so both produce the same files.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from qfsitl.analysis.metrics import summary
from qfsitl.analysis.plots import plot_run
from qfsitl.analysis.timeseries import write_csv


def write_results(out_dir: str | Path, columns: Mapping[str, np.ndarray],
                  metrics: Mapping[str, Any], *, title: str,
                  others: Mapping[str, Mapping[str, np.ndarray]] | None = None) -> list[Path]:
    """Write every output file of a run; returns the paths written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(columns, out / "timeseries.csv")
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    plots = plot_run(columns, out, title=title, others=others)
    return [out / "timeseries.csv", out / "metrics.json", *plots]


def print_summary(metrics: Mapping[str, Any], paths: list[Path], failures: list[str]) -> None:
    """The short summary a person reads at the end of a run."""
    print(summary(metrics))
    print(f"wrote {paths[0].parent}/: " + ", ".join(p.name for p in paths))
    if not metrics.get("complete", True):
        print("flight incomplete: the tolerances were not checked")
    elif failures:
        print("CHECK FAILED: " + "; ".join(failures))
    elif "check" in metrics:
        print("check passed")
