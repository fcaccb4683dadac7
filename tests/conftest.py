"""Shared fixtures: missions flown once per test session."""

from __future__ import annotations

import functools
from pathlib import Path

import pytest

from qfsitl.compose.closed_loop import RunResult, simulate
from qfsitl.mission import load_mission

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "missions"


@functools.cache
def flown(name: str) -> RunResult:
    """The in-process run of ``missions/<name>.yaml`` (cached for the session)."""
    return simulate(load_mission(MISSIONS / f"{name}.yaml"), progress=False)


@pytest.fixture
def fly():
    """Fly a mission by name; repeated names are flown once."""
    return flown
