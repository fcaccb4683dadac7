"""Live terminal monitor of the vehicles heard on ``qfsitl/**``.

The zenoh callback decodes the payload (a sample or a batch), keeps the latest sample and
counts samples per key (events are kept in full); :meth:`MonitorModel.tick` takes the latest
samples and computes rates, and
:func:`render` is a pure function of the model, so the view is testable without a terminal.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import zenoh

from qfsitl.telemetry import lifecycle, session, topics
from qfsitl.telemetry.codec import decode_samples

EVENTS_KEPT = 5
STALE_AFTER_S = 2.0


@dataclass
class VehicleView:
    """What the monitor knows of one vehicle. Rates [Hz] per topic, latest payloads."""

    name: str
    counts: dict[str, int] = field(default_factory=dict)
    rates_hz: dict[str, float] = field(default_factory=dict)
    latest: dict[str, dict[str, Any]] = field(default_factory=dict)
    events: deque[dict[str, Any]] = field(default_factory=lambda: deque(maxlen=EVENTS_KEPT))
    last_heard_wall_s: float = 0.0


@dataclass
class MonitorModel:
    """State of the monitor; fed by :meth:`on_sample`, refreshed by :meth:`tick`."""

    vehicle: str | None = None
    vehicles: dict[str, VehicleView] = field(default_factory=dict)
    now_wall_s: float = 0.0
    invalid: int = 0
    _raw: dict[tuple[str, str], Any] = field(default_factory=dict)
    _counts_at_tick: dict[tuple[str, str], int] = field(default_factory=dict)
    _tick_wall_s: float | None = None
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def on_sample(self, key_expr: str, data: bytes, now_wall_s: float) -> None:
        """Account one received payload (one sample or a batch of them)."""
        try:
            veh, topic = topics.parse_key(key_expr)
        except ValueError:
            return
        if self.vehicle is not None and veh != self.vehicle:
            return
        with self._lock:
            view = self.vehicles.get(veh)
            if view is None:
                view = self.vehicles[veh] = VehicleView(veh)
            try:
                samples = decode_samples(data)
            except ValueError:
                self.invalid += 1
                return
            view.counts[topic] = view.counts.get(topic, 0) + len(samples)
            view.last_heard_wall_s = now_wall_s
            self._raw[(veh, topic)] = samples[-1]
            if topic == "events":
                view.events.extend(samples)

    def tick(self, now_wall_s: float) -> None:
        """Decode the latest samples and update rates over the time since the last tick."""
        with self._lock:
            dt = None if self._tick_wall_s is None else now_wall_s - self._tick_wall_s
            for (veh, topic), latest in self._raw.items():
                view = self.vehicles[veh]
                view.latest[topic] = latest
                n = view.counts.get(topic, 0)
                if dt is not None and dt > 0:
                    view.rates_hz[topic] = (n - self._counts_at_tick.get((veh, topic), 0)) / dt
                self._counts_at_tick[(veh, topic)] = n
            self._raw.clear()
            self._tick_wall_s = now_wall_s
            self.now_wall_s = now_wall_s


def _fmt_vec(values: Any, scale: float = 1.0, width: int = 8, digits: int = 2) -> str:
    if not isinstance(values, list):
        return "-"
    return " ".join(
        f"{v * scale:{width}.{digits}f}" if isinstance(v, int | float) else f"{'nan':>{width}}"
        for v in values
    )


def _error(state: dict[str, Any] | None, ideal: dict[str, Any] | None) -> str:
    if state is None or ideal is None:
        return "-"
    try:
        err = [a - b for a, b in zip(state["pos_m"], ideal["pos_m"], strict=True)]
    except (TypeError, KeyError, ValueError):
        return "-"
    return f"{_fmt_vec(err)}   |e| {math.sqrt(sum(e * e for e in err)):.3f} m"


def render(model: MonitorModel) -> str:
    """Render the model as plain text (no escape codes); a pure function of ``model``."""
    title = "qfsitl monitor" + (f" — vehicle {model.vehicle}" if model.vehicle else "")
    lines = [title, ""]
    if not model.vehicles:
        lines.append("waiting for telemetry on " + topics.subscription(model.vehicle) + " ...")
    for name in sorted(model.vehicles):
        v = model.vehicles[name]
        age = model.now_wall_s - v.last_heard_wall_s
        stale = f"  (silent for {age:.1f} s)" if age > STALE_AFTER_S else ""
        state = v.latest.get("state")
        t_sim = state.get("t_sim_s") if state else None
        t_txt = f"{t_sim:.3f} s" if isinstance(t_sim, int | float) else "-"
        lines.append(f"vehicle {name}   t_sim {t_txt}{stale}")
        lines.append(f"  pos  [m]      {_fmt_vec(state.get('pos_m') if state else None)}")
        euler = state.get("euler_rad") if state else None
        lines.append(f"  att  [deg]    {_fmt_vec(euler, 180.0 / math.pi, digits=1)}")
        ideal = v.latest.get("ideal")
        lines.append(f"  err vs ideal  {_error(state, ideal)}")
        rates = "  ".join(f"{t} {v.rates_hz.get(t, 0.0):.0f}" for t in sorted(v.counts))
        lines.append(f"  rates [Hz]    {rates}")
        for ev in v.events:
            t_ev = ev.get("t_sim_s")
            t_ev_txt = f"{t_ev:9.3f}" if isinstance(t_ev, int | float) else f"{'-':>9}"
            lines.append(f"  {t_ev_txt}  {ev.get('kind', '?'):<14} {ev.get('text', '')}")
        lines.append("")
    return "\n".join(lines)


def _frame(text: str) -> str:
    """Text as an in-place terminal frame: cursor home, clear each line and the rest."""
    return "\x1b[H" + "".join(line + "\x1b[K\n" for line in text.splitlines()) + "\x1b[J"


def run_monitor(
    zsession: zenoh.Session,
    vehicle: str | None = None,
    *,
    period_s: float = 0.5,
    once_after_s: float | None = None,
    stop: threading.Event | None = None,
) -> MonitorModel:
    """Subscribe and refresh the view every ``period_s`` [s] until ``stop`` is set.

    With ``once_after_s``, print one plain frame after that many seconds and return.
    """
    model = MonitorModel(vehicle=vehicle)
    stop = stop or threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:
        model.on_sample(str(sample.key_expr), sample.payload.to_bytes(), time.time())

    sub = zsession.declare_subscriber(topics.subscription(vehicle), on_sample)
    try:
        if once_after_s is not None:
            half = once_after_s / 2
            lifecycle.wait(stop, half)
            model.tick(time.time())  # rates over the second half
            lifecycle.wait(stop, once_after_s - half)
            model.tick(time.time())
            print(render(model), flush=True)
            return model
        sys.stdout.write("\x1b[?25l\x1b[2J")  # hide cursor, clear screen
        try:
            while not stop.is_set():
                lifecycle.wait(stop, period_s)
                model.tick(time.time())
                sys.stdout.write(_frame(render(model)))
                sys.stdout.flush()
        finally:
            sys.stdout.write("\x1b[?25h\n")
            sys.stdout.flush()
        return model
    finally:
        sub.undeclare()


def cmd_monitor(args: argparse.Namespace) -> int:
    """``qfsitl monitor``: live view until Ctrl-C/SIGTERM (or one frame with --once-after)."""
    zsession = session.session_from_args(args, "tool")
    try:
        with lifecycle.stop_on_signals() as stop:
            run_monitor(
                zsession,
                args.vehicle,
                period_s=args.period,
                once_after_s=args.once_after,
                stop=stop,
            )
    finally:
        zsession.close()
    return 0


def add_monitor_args(parser: argparse.ArgumentParser) -> None:
    """Options of ``qfsitl monitor``."""
    parser.add_argument("--vehicle", default=None, help="show only this vehicle")
    parser.add_argument("--period", type=float, default=0.5, metavar="S", help="refresh period")
    parser.add_argument(
        "--once-after",
        type=float,
        default=None,
        metavar="S",
        help="print one frame after S seconds and exit (for scripts and tests)",
    )
    session.add_zenoh_args(parser)
