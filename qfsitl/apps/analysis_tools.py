"""``qfsitl plot``, ``report``, ``recover`` and ``export``: figures, metrics, repair and
PX4 ULog export of a recording.

Plot and report use the metric and plot code of ``simulate`` and ``offboard`` (one
implementation). All three read a recording cut short (recorder killed) as far as it goes;
plot and report also read a run's output directory (its streamed ``timeseries.csv`` or
``.parquet``, up to its last complete row when the run was killed). A file they cannot use
gets one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import yaml

from qfsitl.analysis.log_file import read_timeseries
from qfsitl.analysis.metrics import compute_metrics, summary
from qfsitl.analysis.plots import plot_run
from qfsitl.analysis.recording import columns_from_recording
from qfsitl.runtime.exit_codes import EXIT_BAD_INPUT, EXIT_OK
from qfsitl.telemetry import ulog_export
from qfsitl.telemetry.recording_file import RecordingError, recover
from sim_vehicle.params import load_params, param_table

# what reading a file that is not a usable recording may raise (a sample lacking a field
# is a KeyError, one of the wrong type a TypeError): all end in one line and exit 2
_UNUSABLE = (OSError, ValueError, KeyError, TypeError, IndexError)


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``plot`` and ``report`` subcommands."""
    p = sub.add_parser("plot")
    p.add_argument("recording", help="MCAP file written by qfsitl record")
    p.add_argument("--out", default=None, help="output directory (default: beside the file)")
    p.add_argument("--vehicle", default=None, help="vehicle name (default: the only one)")
    p.set_defaults(func=run_plot)
    p = sub.add_parser("report")
    p.add_argument("recording", help="MCAP file written by qfsitl record, or an output "
                                     "directory (or its timeseries.csv / .parquet)")
    p.add_argument("--vehicle", default=None, help="vehicle name (default: the only one)")
    p.add_argument("--json", action="store_true", help="print metrics.json-style JSON")
    p.set_defaults(func=run_report)
    p = sub.add_parser("recover")
    p.add_argument("recording", help="MCAP file written by qfsitl record (complete or not)")
    p.add_argument("out", help="the complete MCAP file to write")
    p.set_defaults(func=run_recover)
    p = sub.add_parser("export")
    p.add_argument("recording", help="MCAP file written by qfsitl record, or a run's output "
                   "folder holding one")
    p.add_argument("--ulog", required=True, metavar="OUT.ulg", help="the ULog file to write")
    p.add_argument("--vehicle", default=None, help="vehicle name (default: the only one)")
    p.add_argument("--params", default=None, metavar="FILE.yaml",
                   help="the vehicle's parameter file, if the flight used one (its values "
                        "become the log's parameters)")
    p.set_defaults(func=run_export)


def _error(path: str, exc: BaseException) -> None:
    """One line on stderr: the file and why it cannot be used."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    if not text.startswith(str(path)):
        text = f"{path}: {text}"
    print(f"error: {text}", file=sys.stderr)


def _run_name(path: Path) -> str:
    """The mission of an output directory (its metrics.json, else the directory's name)."""
    d = path if path.is_dir() else path.parent
    try:
        return str(json.loads((d / "metrics.json").read_text())["mission"])
    except (OSError, ValueError, KeyError, TypeError):
        return d.name


def _load(args: argparse.Namespace) -> tuple[dict, str] | None:
    path = Path(args.recording)
    try:
        if path.is_dir() or path.suffix in (".csv", ".parquet"):
            cols = read_timeseries(path)
            if not len(cols.get("t", ())):
                raise ValueError(f"{path}: the timeseries holds no row")
            return cols, _run_name(path)
        return columns_from_recording(args.recording, args.vehicle)
    except _UNUSABLE as exc:
        _error(args.recording, exc)
        return None


def run_plot(args: argparse.Namespace) -> int:
    """Write x.png, y.png, z.png, psi.png and overview.png from the recording."""
    loaded = _load(args)
    if loaded is None:
        return EXIT_BAD_INPUT
    cols, name = loaded
    out = Path(args.out) if args.out else Path(args.recording).with_suffix("")
    paths = plot_run(cols, out, title=name or Path(args.recording).stem)
    print(f"wrote {out}/: " + ", ".join(p.name for p in paths))
    return EXIT_OK


def run_report(args: argparse.Namespace) -> int:
    """Print the metrics of the recorded flight."""
    loaded = _load(args)
    if loaded is None:
        return EXIT_BAD_INPUT
    cols, name = loaded
    metrics = compute_metrics(cols, extra={"mission": name, "recording": str(args.recording)})
    if args.json:
        print(json.dumps(metrics, indent=2, sort_keys=True))
    else:
        print(f"mission {name or '?'} from {args.recording}")
        print(summary(metrics))
    return EXIT_OK


def run_recover(args: argparse.Namespace) -> int:
    """Write what the recording holds (journal included) as a complete MCAP file."""
    if Path(args.out).resolve() == Path(args.recording).resolve():
        print(f"error: {args.out}: the output must be another file", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        found = recover(args.recording, args.out)
    except (RecordingError, OSError) as exc:
        _error(args.recording, exc)
        return EXIT_BAD_INPUT
    print(found.describe())
    print(f"wrote {args.out}: {len(found.messages)} messages, complete")
    return EXIT_OK


def recording_in(path: str) -> str:
    """The MCAP file ``path`` names: itself, or the only ``*.mcap`` in a run's folder."""
    folder = Path(path)
    if not folder.is_dir():
        return path
    found = sorted(folder.glob("*.mcap"))
    if len(found) != 1:
        raise ValueError(f"{path}: a run's folder with one recording (*.mcap) expected, found "
                         f"{[p.name for p in found] or 'none'} (run with --record "
                         f"{folder}/flight.mcap)")
    return str(found[0])


def run_export(args: argparse.Namespace) -> int:
    """Write the recording as ULog (PX4 topics, parameters, logged events)."""
    try:
        recording = recording_in(args.recording)
        params = load_params(args.params)
        names = {p.name: p.param for p in param_table()}
        info = ulog_export.VehicleInfo(
            parameters={names[k]: v for k, v in vars(params).items() if k in names},
            gravity_m_s2=params.gravity_m_s2, max_thrust_n=params.u1_max_n,
            omega_max_rad_s=params.omega_max_rad_s)
        done = ulog_export.export_recording(recording, args.ulog, info, args.vehicle)
    except yaml.YAMLError as exc:
        _error(args.params, exc)
        return EXIT_BAD_INPUT
    except _UNUSABLE as exc:  # the output it cannot write is named, else the recording
        _error(getattr(exc, "filename", None) or args.recording, exc)
        return EXIT_BAD_INPUT
    print(done.describe(), file=sys.stderr if not done.found.complete else sys.stdout)
    print(f"wrote {args.ulog}")
    return EXIT_OK
