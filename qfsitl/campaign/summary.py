"""The summary of a campaign: failure rate and percentiles of every metric (``summary.json``).

A run *fails* when it did not fly to its end with finite metrics, or when the mission's
``check`` tolerances did not hold (column ``failed`` of ``runs.parquet``). Percentiles are
over the runs that flew (``ok``), so one lost vehicle does not hide the spread of the rest.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from qfsitl.campaign.table import CHECK_PASSED, FAILED, METRIC_COLUMNS, OK

PERCENTILES = (5, 25, 50, 75, 95)
HEADLINE_METRICS = ("x.rms_fraction", "y.rms_fraction", "z.rms_fraction", "x.max_fraction",
                    "y.max_fraction", "z.max_fraction", "z.steady_state_error_m")


def summarize(runs: pd.DataFrame, varied: Sequence[str]) -> dict[str, Any]:
    """Counts, failure rate, and per metric min, percentiles and max over the ok runs."""
    n = len(runs)
    ok = runs[runs[OK]]
    stats: dict[str, dict[str, float]] = {}
    for col in METRIC_COLUMNS:
        values = ok[col].to_numpy(dtype=float)
        values = values[np.isfinite(values)]
        if values.size == 0:
            continue
        entry = {"min": float(values.min()), "max": float(values.max()),
                 "mean": float(values.mean())}
        entry.update({f"p{p}": float(np.percentile(values, p)) for p in PERCENTILES})
        stats[col] = entry
    failed = int(runs[FAILED].sum())
    return {
        "runs": n,
        "ok": int(runs[OK].sum()),
        "lost": int(n - runs[OK].sum()),
        "check_failed": int((runs[OK] & ~runs[CHECK_PASSED]).sum()),
        "failed": failed,
        "failure_rate": failed / n if n else 0.0,
        "varied": list(varied),
        "metrics": stats,
    }


def summary_text(summary: dict[str, Any]) -> str:
    """The summary as the few lines a person reads at the end of a campaign."""
    lines = [f"{summary['runs']} runs: {summary['failed']} failed "
             f"({summary['failure_rate']:.1%}; {summary['lost']} lost, "
             f"{summary['check_failed']} outside the check tolerances)"]
    head = f"{'metric':<24}" + "".join(f"{'p' + str(p):>10}" for p in PERCENTILES) + f"{'max':>10}"
    lines.append(head)
    for col in HEADLINE_METRICS:
        s = summary["metrics"].get(col)
        if s is None:
            continue
        lines.append(f"{col:<24}" + "".join(f"{s[f'p{p}']:>10.4g}" for p in PERCENTILES)
                     + f"{s['max']:>10.4g}")
    return "\n".join(lines)
