"""Test tiers: which tests may start processes, and the guard that keeps the fast tier fast.

The tier markers are registered, with their meaning, in pyproject.toml
(``[tool.pytest.ini_options] markers``); ``TIERS`` is read from there, the one list.
``scripts/test --fast`` (``pytest --fast``, tests/conftest.py) runs the tests that carry
none of them: in process, no child process, no flight stack. A module that starts
processes says so with ``pytestmark = pytest.mark.sitl`` (or ``stack``, ``slow``); while an
unmarked test is set up, run or torn down, starting a process raises
:class:`UnmarkedProcessError`, so the fast tier can never silently grow a SITL flight.
"""

from __future__ import annotations

import contextlib
import subprocess
import tomllib
from collections.abc import Iterator
from pathlib import Path

import pytest

_PYPROJECT = Path(__file__).resolve().parents[1] / "pyproject.toml"
TIERS: tuple[str, ...] = tuple(
    line.split(":", 1)[0].strip()
    for line in tomllib.loads(_PYPROJECT.read_text())["tool"]["pytest"]["ini_options"]["markers"])


class UnmarkedProcessError(RuntimeError):
    """A test of the fast tier (no tier marker) tried to start a child process."""


def tier_of(item: pytest.Item) -> str | None:
    """The first tier marker of ``item`` (its own, its class's or its module's), or None."""
    return next((tier for tier in TIERS if item.get_closest_marker(tier)), None)


@contextlib.contextmanager
def refuse_processes_unless_tiered(item: pytest.Item) -> Iterator[None]:
    """While ``item`` carries no tier marker, ``subprocess.Popen`` refuses to start."""
    if tier_of(item):
        yield
        return

    def refuse(self: subprocess.Popen, *args: object, **kwargs: object) -> None:
        raise UnmarkedProcessError(
            f"{item.nodeid} starts a process but is not marked {' / '.join(TIERS)} "
            "(add pytestmark = pytest.mark.sitl to its module: tests/tiers.py)")

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(subprocess.Popen, "__init__", refuse)
        yield
