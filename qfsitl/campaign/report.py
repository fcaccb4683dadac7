"""The end of a campaign: ``summary.json`` and the plots, from the joined tables."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from qfsitl.campaign.plots import plot_bands, plot_sensitivity
from qfsitl.campaign.store import SUMMARY_FILE
from qfsitl.campaign.summary import summarize


def write_report(out: Path, runs: pd.DataFrame, trajectories: pd.DataFrame,
                 varied: Sequence[str], title: str) -> tuple[dict[str, Any], list[Path]]:
    """Write ``summary.json``, ``bands.png`` and ``sensitivity.png``; the summary and paths."""
    summary = summarize(runs, varied)
    path = out / SUMMARY_FILE
    path.write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
    paths = [path, plot_bands(trajectories, runs, out, title)]
    sensitivity = plot_sensitivity(runs, varied, out, title)
    if sensitivity is not None:
        paths.append(sensitivity)
    return summary, paths
