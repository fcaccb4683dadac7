"""The test tiers: the fast tier starts no process, the marked tiers may."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.tiers import TIERS, UnmarkedProcessError


def test_the_three_tiers_are_registered() -> None:
    assert set(TIERS) == {"sitl", "stack", "slow"}


def test_an_unmarked_test_may_not_start_a_process() -> None:
    with pytest.raises(UnmarkedProcessError, match=r"test_tiers\.py::test_an_unmarked"):
        subprocess.run([sys.executable, "-c", "pass"], check=True)


@pytest.mark.slow
def test_a_marked_test_may() -> None:
    done = subprocess.run([sys.executable, "-c", "print(6 * 7)"], check=True,
                          capture_output=True, text=True)
    assert done.stdout.strip() == "42"
