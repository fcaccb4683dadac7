"""The lanes (tests/lanes.py): the real xdist scheduler driven with stand-in workers."""

from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace

from tests.lanes import (
    COMPUTE_NICE,
    WALL_GROUPS,
    LaneScheduling,
    make_scheduler,
    nice_compute_worker,
    wall_worker_id,
)

#: a collection as xdist's loadgroup sees it: grouped tests carry "@group"
COLLECTION = [
    "tests/test_a.py::test_1@stacks",
    "tests/test_a.py::test_2@stacks",
    "tests/test_gs.py::test_mavproxy@ground-stations",
    "tests/test_gs.py::test_mavsdk@ground-stations",
    "tests/test_rt.py::test_offboard@realtime",
    "tests/test_fs.py::test_timeout@failsafe",
    "tests/test_b.py::test_1",
    "tests/test_b.py::test_2",
    "tests/test_b.py::test_3",
    "tests/test_b.py::test_4",
]


@dataclass(eq=False)
class Worker:
    """A stand-in for xdist's WorkerController: what the scheduler sends it."""

    id: str
    sent: list[str] = field(default_factory=list)
    done: int = 0
    shutdown_calls: int = 0

    @property
    def gateway(self) -> SimpleNamespace:
        return SimpleNamespace(id=self.id)

    @property
    def shutting_down(self) -> bool:
        return self.shutdown_calls > 0

    def send_runtest_some(self, indices: list[int]) -> None:
        self.sent += [COLLECTION[i] for i in indices]

    def shutdown(self) -> None:
        self.shutdown_calls += 1


def config(workers: int = 3, dist: str = "loadgroup") -> SimpleNamespace:
    values = {"tx": [f"{workers}*popen"], "dist": dist}
    return SimpleNamespace(getvalue=values.__getitem__,
                           option=SimpleNamespace(loadscopereorder=False, numprocesses=workers))


def started(workers: int = 3) -> tuple[LaneScheduling, list[Worker]]:
    sched = LaneScheduling(config(workers), None, workers)  # type: ignore[arg-type]
    nodes = [Worker(f"gw{i}") for i in range(workers)]
    for node in nodes:
        sched.add_node(node)  # type: ignore[arg-type]
        sched.add_node_collection(node, COLLECTION)  # type: ignore[arg-type]
    sched.schedule()
    return sched, nodes


def finish_all(sched: LaneScheduling, node: Worker) -> None:
    """``node`` runs everything it was sent so far (and whatever that brings)."""
    while node.done < len(node.sent):
        sched.mark_test_complete(node, COLLECTION.index(node.sent[node.done]))  # type: ignore[arg-type]
        node.done += 1


def group(nodeid: str) -> str | None:
    return nodeid.rsplit("@", 1)[1] if "@" in nodeid else None


def test_the_wall_lane_flies_only_the_wall_clock_groups_and_then_leaves() -> None:
    sched, nodes = started()
    wall = nodes[-1]
    assert wall.id == wall_worker_id(3)
    finish_all(sched, wall)
    assert wall.sent and {group(n) for n in wall.sent} == set(WALL_GROUPS)
    assert wall.shutdown_calls >= 1  # none left for it: it leaves
    for node in nodes[:-1]:
        assert not any(group(n) in WALL_GROUPS for n in node.sent)
    while not sched.tests_finished:
        for node in nodes[:-1]:
            finish_all(sched, node)
    everything = [n for node in nodes for n in node.sent]
    assert sorted(everything) == sorted(COLLECTION)  # each test once


def test_the_compute_lanes_take_the_wall_lanes_leftovers_when_nothing_else_is_left() -> None:
    sched, nodes = started()
    sched.remove_node(nodes[-1])  # the wall lane crashed before it ran anything: requeued
    while not sched.tests_finished:
        for node in nodes[:-1]:
            finish_all(sched, node)
    ran = [n for node in nodes[:-1] for n in node.sent]
    assert sorted(ran) == sorted(COLLECTION)  # the wall-clock groups too, each test once
    for node in nodes[:-1]:  # each lane took its own kind first
        kinds = [group(n) in WALL_GROUPS for n in node.sent]
        assert kinds == sorted(kinds)


def test_no_lanes_below_three_workers_or_without_loadgroup() -> None:
    assert make_scheduler(config(2), None) is None  # type: ignore[arg-type]
    assert make_scheduler(config(3, "load"), None) is None  # type: ignore[arg-type]
    assert isinstance(make_scheduler(config(3), None), LaneScheduling)  # type: ignore[arg-type]


def test_only_the_compute_lanes_are_niced(monkeypatch) -> None:
    asked: list[int] = []
    monkeypatch.setattr("os.nice", asked.append)
    for workerid in ("gw0", "gw1", "gw2"):
        nice_compute_worker(SimpleNamespace(workerinput={"workerid": workerid, "workercount": 3}))
    nice_compute_worker(SimpleNamespace(workerinput={"workerid": "gw0", "workercount": 2}))
    nice_compute_worker(SimpleNamespace())  # the controller, or no xdist
    assert asked == [COMPUTE_NICE, COMPUTE_NICE]
