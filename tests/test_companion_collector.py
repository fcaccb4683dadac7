"""The companion freezes what it has loaded before it flies (``hold_collector``): a full
garbage collection over everything alive, falling into a control period, held the stack on
an old setpoint for 44-300 ms (docs/flight-stacks.md)."""

from __future__ import annotations

import gc

import pytest

from qfsitl.compose import blocks as setup
from qfsitl.mission import load_mission
from qfsitl.runtime.collector import hold_collector
from tests.sitl import MISSIONS


@pytest.fixture
def frozen():
    yield
    gc.unfreeze()


def test_everything_alive_is_frozen_and_a_full_collection_scans_none_of_it(frozen):
    side = setup.build_control_side(load_mission(MISSIONS / "steps_large.yaml"))
    setup.warm_up(side)
    gc.collect()  # what is alive, not what a long test process has left for the collector
    alive = len(gc.get_objects())
    hold_collector()
    assert gc.get_freeze_count() >= alive * 0.9  # the collector's own bookkeeping aside
    # what a full collection still scans is only what was made since: the window at a
    # boundary (2500 periods) and its tuples, not the ~1e5 objects loaded before
    side.window_at(setup.WINDOW_PERIODS)
    assert len(gc.get_objects()) < alive / 2  # gc.get_objects: what a collection scans
    gc.collect()
    assert gc.get_freeze_count() >= alive * 0.9  # a collection does not thaw them
