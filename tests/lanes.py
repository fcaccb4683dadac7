"""Lanes: with three workers or more, the last one flies only the wall-clock groups.

Most of the suite is CPU-bound (lockstep flights, the real stacks, the benches): two cores,
two workers busy. The real-time and ground-station flights and the failsafe module's link
timeouts (``WALL_GROUPS``) are the other kind: they fly on the wall clock and use a fifth
of a core for minutes (MAVProxy's flights 48 s of wall time for 9 CPU-s, MAVSDK's 41 for
8). On one of the two workers they held it for a quarter of the run while the CPU-bound
tests waited. So ``scripts/test`` runs three workers, in two lanes:

- **the wall lane**, the last worker (``gw<N-1>``): it takes only the wall-clock groups,
  in ``GROUPS`` order, and shuts down when none is left; its processes keep the ordinary
  priority;
- **the compute lanes**, the others: they take the rest first and a wall-clock group only
  when nothing else is left (the wall lane gone, or behind); each runs at ``COMPUTE_NICE``,
  so that the wall lane's flights, which need little CPU but need it on time, get a core
  when they wake (Linux's CFS: a nice-10 process weighs 110 against a nice-0's 1024).

Below three workers there are no lanes (xdist's ``loadgroup`` as it is). The scheduler is
xdist's ``LoadGroupScheduling`` (a group is one work unit, its scope the group's name) with
one change: which unit a worker gets (``_assign_work_unit``).
"""

from __future__ import annotations

import os
from typing import Any

import pytest
from xdist.scheduler import LoadGroupScheduling

from tests.parallel import GROUPS

WALL_GROUPS: tuple[str, ...] = ("ground-stations", "realtime", "failsafe")
"""The groups flown on the wall clock (``tests/parallel.py``'s ``GROUPS``): the wall lane's."""
COMPUTE_NICE = 10
"""The niceness of the compute lanes' workers (and so of every process their tests start)."""
MIN_WORKERS = 3
"""With this many workers or more, the last is the wall lane."""

assert set(WALL_GROUPS) <= set(GROUPS), "a wall-clock group that tests/parallel.py lacks"


def lanes_on(workers: int) -> bool:
    """Lanes with ``workers`` xdist workers."""
    return workers >= MIN_WORKERS


def wall_worker_id(workers: int) -> str:
    """The gateway id of the wall lane's worker among ``workers`` (xdist's ``gw0`` ...)."""
    return f"gw{workers - 1}"


def is_wall_unit(scope: str) -> bool:
    """True for a work unit (its scope: a group's name, or a test's node id) of the wall lane."""
    return scope in WALL_GROUPS


class LaneScheduling(LoadGroupScheduling):
    """xdist's ``loadgroup`` with lanes: the wall lane's worker gets the wall-clock groups only
    (and shuts down when none is left), the others everything else first."""

    def __init__(self, config: pytest.Config, log: Any = None, workers: int = MIN_WORKERS) -> None:
        super().__init__(config, log)
        self.wall_id = wall_worker_id(workers)

    def _is_wall_node(self, node: Any) -> bool:
        return bool(node.gateway.id == self.wall_id)

    def _pick(self, node: Any) -> str | None:
        """The scope of the next unit for ``node``, or None (the wall lane has none left)."""
        wall_node = self._is_wall_node(node)
        for scope in self.workqueue:
            if is_wall_unit(scope) == wall_node:
                return scope
        if wall_node:
            return None
        return next(iter(self.workqueue))  # a compute lane: the wall lane's leftovers

    def _assign_work_unit(self, node: Any) -> None:
        scope = self._pick(node)
        if scope is None:
            node.shutdown()  # it runs what it has and leaves
            return
        self.workqueue.move_to_end(scope, last=False)  # the base takes the first unit
        super()._assign_work_unit(node)


def make_scheduler(config: pytest.Config, log: Any) -> LaneScheduling | None:
    """``pytest_xdist_make_scheduler``: the lanes with ``--dist loadgroup`` and three workers
    or more, else None (xdist's own)."""
    workers = getattr(config.option, "numprocesses", None)
    if config.getvalue("dist") != "loadgroup" or not isinstance(workers, int) \
            or not lanes_on(workers):
        return None
    return LaneScheduling(config, log, workers)


def nice_compute_worker(config: pytest.Config) -> None:
    """In a worker of a compute lane (lanes on): lower its priority to ``COMPUTE_NICE``."""
    info = getattr(config, "workerinput", None)
    if info is None or not lanes_on(info["workercount"]):
        return
    if info["workerid"] != wall_worker_id(info["workercount"]):
        os.nice(COMPUTE_NICE)
