"""The cyclic garbage collector around start-up (``qfsitl.runtime.collector``): a process of
its own imports its app with the collector paused and keeps what it loaded out of every
later collection; plot workers, which draw once and exit, never collect."""

from __future__ import annotations

import gc
import json
import subprocess
import sys
from pathlib import Path

import pytest

from qfsitl.runtime.collector import collector_paused
from qfsitl.runtime.plot_workers import PlotWorkers

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def thawed():
    yield
    gc.unfreeze()


def test_the_block_runs_without_collections_and_what_it_made_is_frozen(thawed):
    # what earlier tests on this worker froze (the vehicle loop freezes, and not all thaw)
    # may be freed while this runs, which lowers the count: count from none frozen
    gc.unfreeze()
    before = gc.get_freeze_count()
    with collector_paused():
        assert not gc.isenabled()
        made = [{"i": i} for i in range(20_000)]  # tracked objects: the list and its dicts
    assert gc.isenabled()
    assert gc.get_freeze_count() >= before + len(made)
    gc.collect()
    assert gc.get_freeze_count() >= before + len(made)  # a collection leaves them frozen


def test_a_paused_block_that_raises_still_freezes_and_turns_the_collector_back_on(thawed):
    with pytest.raises(SystemExit), collector_paused():
        raise SystemExit(0)  # as argparse's --help does
    assert gc.isenabled()
    assert gc.get_freeze_count() > 0


def test_a_disabled_collector_stays_disabled(thawed):
    gc.disable()
    try:
        with collector_paused():
            pass
        assert not gc.isenabled()
    finally:
        gc.enable()


@pytest.mark.sitl  # a process of its own
def test_the_console_script_freezes_everything_its_app_imported():
    """``qfsitl simulate --help`` as the console script runs it: after it, every object that
    was alive before the command ran, and what the app's imports added, is frozen."""
    probe = (
        "import atexit, gc, json, sys\n"
        "from qfsitl import cli\n"
        "alive = len(gc.get_objects())\n"
        "atexit.register(lambda: print(json.dumps({'alive_before': alive,"
        " 'frozen': gc.get_freeze_count(), 'enabled': gc.isenabled(),"
        " 'numpy': 'numpy' in sys.modules})))\n"
        "sys.argv = ['qfsitl', 'simulate', '--help']\n"
        "cli.console()\n")
    r = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True,
                       text=True, timeout=120, check=True)
    seen = json.loads(r.stdout.strip().splitlines()[-1])
    assert seen["enabled"]
    assert seen["frozen"] >= seen["alive_before"]


def test_plot_workers_draw_with_the_collector_off(tmp_path):
    out = tmp_path / "seen.json"
    workers = PlotWorkers(drawers=(_report_collector,), prepare=lambda: None)
    assert workers.started
    assert workers.hand(str(out))
    assert workers.join()
    assert json.loads(out.read_text()) == {"enabled": False}


def _report_collector(path: str) -> None:
    Path(path).write_text(json.dumps({"enabled": gc.isenabled()}))
