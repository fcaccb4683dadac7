"""Shared fixtures: missions flown once per test session."""

from __future__ import annotations

import functools

import pytest

from qfsitl.compose.closed_loop import RunResult, simulate
from qfsitl.mission import load_mission
from tests.cpu_use import measured
from tests.lanes import make_scheduler, nice_compute_worker
from tests.parallel import honour_groups, isolate_worker, order_for_workers, tell_worker
from tests.sitl import MISSIONS, ROOT
from tests.tiers import TIERS, refuse_processes_unless_tiered, tier_of

__all__ = ["MISSIONS", "ROOT", "flown"]


@functools.cache
def flown(name: str) -> RunResult:
    """The in-process run of ``missions/<name>.yaml`` (cached for the session)."""
    return simulate(load_mission(MISSIONS / f"{name}.yaml"), progress=False)


@pytest.fixture
def fly():
    """Fly a mission by name; repeated names are flown once."""
    return flown


# --- Test tiers (tests/tiers.py): `scripts/test --fast`, and the guard of the fast tier ----
def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--fast", action="store_true",
                     help="only the fast tier: tests marked none of " + ", ".join(TIERS))


# --- The suite in parallel (tests/parallel.py): a network per worker, the groups ----------
def pytest_configure(config: pytest.Config) -> None:
    honour_groups(config)
    isolate_worker(config)
    nice_compute_worker(config)


@pytest.hookimpl(optionalhook=True)  # pytest-xdist's hook: in the controller, per worker
def pytest_configure_node(node: object) -> None:
    tell_worker(node)


@pytest.hookimpl(optionalhook=True)  # pytest-xdist's hook: the lanes (tests/lanes.py)
def pytest_xdist_make_scheduler(config: pytest.Config, log: object) -> object:
    return make_scheduler(config, log)


# first: the groups are marked before pytest-xdist reads them
@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if config.getoption("--fast"):
        config.hook.pytest_deselected(items=[item for item in items if tier_of(item)])
        items[:] = [item for item in items if not tier_of(item)]
    order_for_workers(config, items)


# --- Where the suite's CPU goes (tests/cpu_use.py, opt-in QFSITL_TEST_CPU) ----------------
@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> object:
    with measured(item.nodeid):
        return (yield)


# module- and session-scoped fixtures are set up in the setup phase of the first test that
# needs them, so the guard covers setup and teardown as well as the call
@pytest.hookimpl(wrapper=True)
def pytest_runtest_setup(item: pytest.Item) -> object:
    with refuse_processes_unless_tiered(item):
        return (yield)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item: pytest.Item) -> object:
    with refuse_processes_unless_tiered(item):
        return (yield)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_teardown(item: pytest.Item, nextitem: pytest.Item | None) -> object:
    with refuse_processes_unless_tiered(item):
        return (yield)
