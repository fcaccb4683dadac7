"""The formats the run log can be written in (no import: the command lines list them)."""

from __future__ import annotations

#: ``--format`` of ``simulate``, ``offboard`` and ``run``; the first is the default.
LOG_FORMATS: tuple[str, ...] = ("csv", "parquet")
