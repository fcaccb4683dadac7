"""A small progress display for long runs (stderr; one line updated in place on a terminal)."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """``update(done)`` is cheap to call often: it redraws at most every ``period_s``."""

    def __init__(self, total: float, label: str, *, unit: str = "s", enabled: bool = True,
                 stream: TextIO | None = None, period_s: float = 0.5) -> None:
        self.total = total
        self.label = label
        self.unit = unit
        self.enabled = enabled
        self.stream = stream or sys.stderr
        self.period_s = period_s
        self._tty = self.stream.isatty()
        if not self._tty:
            self.period_s = max(period_s, 5.0)
        self._start = time.monotonic()
        self._last = self._start

    def update(self, done: float) -> None:
        """Report progress ``done`` out of ``total``."""
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._last < self.period_s:
            return
        self._last = now
        self._draw(done, now)

    def _draw(self, done: float, now: float) -> None:
        frac = min(done / self.total, 1.0) if self.total > 0 else 1.0
        bar = "#" * int(30 * frac)
        elapsed = now - self._start
        rate = done / elapsed if elapsed > 0 else 0.0
        text = (f"{self.label} [{bar:<30}] {frac * 100:5.1f}% {done:.1f}/{self.total:.1f} "
                f"{self.unit} ({rate:.1f} {self.unit}/s)")
        end = "\r" if self._tty else "\n"
        self.stream.write(text + end)
        self.stream.flush()

    def close(self, done: float | None = None) -> None:
        """Draw the final state and end the line."""
        if not self.enabled:
            return
        self._draw(self.total if done is None else done, time.monotonic())
        if self._tty:
            self.stream.write("\n")
        self.stream.flush()
