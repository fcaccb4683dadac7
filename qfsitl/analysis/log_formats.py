"""What a run writes: the formats its log can be written in, and whether it draws its plots
(no import beyond argparse: the command lines list them)."""

from __future__ import annotations

import argparse

#: ``--format`` of ``simulate``, ``offboard`` and ``run``; the first is the default.
LOG_FORMATS: tuple[str, ...] = ("csv", "parquet")


def add_plots_arg(p: argparse.ArgumentParser) -> None:
    """``--no-plots``: the run's timeseries and metrics.json only (``simulate``, ``offboard``,
    ``run``); dest ``plots``."""
    p.add_argument("--no-plots", dest="plots", action="store_false",
                   help="write the timeseries and metrics.json only, no PNG plots (batches of "
                        "runs, scripts that read the numbers)")
