"""``qfsitl plot`` and ``qfsitl report``: the paper-style figures and the metrics of a recording.

Both use the metric and plot code of ``simulate`` and ``offboard`` (one implementation).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from qfsitl.analysis.metrics import compute_metrics, summary
from qfsitl.analysis.plots import plot_run
from qfsitl.analysis.recording import columns_from_recording


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``plot`` and ``report`` subcommands."""
    p = sub.add_parser("plot", help="PNG plots (Figs. 2-5 style) from an MCAP recording")
    p.add_argument("recording", help="MCAP file written by qfsitl record")
    p.add_argument("--out", default=None, help="output directory (default: beside the file)")
    p.add_argument("--vehicle", default=None, help="vehicle name (default: the only one)")
    p.set_defaults(func=run_plot)
    p = sub.add_parser("report", help="the metrics table of an MCAP recording")
    p.add_argument("recording", help="MCAP file written by qfsitl record")
    p.add_argument("--vehicle", default=None, help="vehicle name (default: the only one)")
    p.add_argument("--json", action="store_true", help="print metrics.json-style JSON")
    p.set_defaults(func=run_report)


def _load(args: argparse.Namespace) -> tuple[dict, str] | None:
    try:
        return columns_from_recording(args.recording, args.vehicle)
    except (OSError, ValueError) as exc:
        print(f"error: {args.recording}: {exc}")
        return None


def run_plot(args: argparse.Namespace) -> int:
    """Write x.png, y.png, z.png, psi.png and overview.png from the recording."""
    loaded = _load(args)
    if loaded is None:
        return 2
    cols, name = loaded
    out = Path(args.out) if args.out else Path(args.recording).with_suffix("")
    paths = plot_run(cols, out, title=name or Path(args.recording).stem)
    print(f"wrote {out}/: " + ", ".join(p.name for p in paths))
    return 0


def run_report(args: argparse.Namespace) -> int:
    """Print the metrics of the recorded flight."""
    loaded = _load(args)
    if loaded is None:
        return 2
    cols, name = loaded
    metrics = compute_metrics(cols, extra={"mission": name, "recording": str(args.recording)})
    if args.json:
        print(json.dumps(metrics, indent=2, sort_keys=True))
    else:
        print(f"mission {name or '?'} from {args.recording}")
        print(summary(metrics))
    return 0
