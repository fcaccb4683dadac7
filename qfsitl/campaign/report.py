"""The end of a campaign: ``summary.json`` and the plots, from the joined tables.

``report_workers()``, forked before the cluster starts (no thread yet), imports matplotlib
and the plots while the runs fly, then draws the bands and the sensitivity side by side, a
child each, when ``write_report`` hands them the tables; without them, or if they fail, the
figures are drawn here."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from qfsitl.campaign.plots import (
    BANDS_FILE,
    SENSITIVITY_FILE,
    plot_bands,
    plot_sensitivity,
    sensitivity_fields,
)
from qfsitl.campaign.store import SUMMARY_FILE
from qfsitl.campaign.summary import summarize
from qfsitl.runtime.plot_workers import PlotWorkers, import_pyplot

#: What ``write_report`` hands its workers: runs, trajectories, varied fields, out, title.
_Payload = tuple[pd.DataFrame, pd.DataFrame, Sequence[str], str, str]


def _bands(payload: _Payload) -> None:
    runs, trajectories, _, out, title = payload
    plot_bands(trajectories, runs, Path(out), title)


def _sensitivity(payload: _Payload) -> None:
    runs, _, varied, out, title = payload
    plot_sensitivity(runs, varied, Path(out), title)


def report_workers() -> PlotWorkers:
    """The campaign's two plot drawers, forked now (before any thread: the Dask client)."""
    return PlotWorkers(drawers=(_bands, _sensitivity), prepare=import_pyplot)


def write_report(out: Path, runs: pd.DataFrame, trajectories: pd.DataFrame,
                 varied: Sequence[str], title: str, workers: PlotWorkers | None = None
                 ) -> tuple[dict[str, Any], list[Path]]:
    """Write ``summary.json``, ``bands.png`` and ``sensitivity.png`` (drawn by ``workers``
    when given); the summary and paths."""
    payload = (runs, trajectories, list(varied), str(out), title)
    handed = workers is not None and workers.hand(payload)
    summary = summarize(runs, varied)
    path = out / SUMMARY_FILE
    path.write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
    if not (handed and workers is not None and workers.join()):
        _bands(payload)
        _sensitivity(payload)
    paths = [path, out / BANDS_FILE]
    if sensitivity_fields(runs, varied):
        paths.append(out / SENSITIVITY_FILE)
    return summary, paths
