"""Where the suite's CPU goes: ``QFSITL_TEST_CPU=FILE scripts/test`` appends, for every test,
its node id, the CPU seconds of the pytest process (user + system) and of the processes it
started and reaped (``RUSAGE_CHILDREN``: every descendant waited for, a launcher's children
included), the wall seconds, setup and teardown included (a module's fixture is counted to
the test that set it up or tore it down), the xdist worker (``gw0`` ..., ``main`` in a
serial run) and the Unix time the test ended (so each lane's timeline can be drawn),
tab-separated. Each worker appends its own lines. Off (nothing measured) without the
variable."""

from __future__ import annotations

import contextlib
import os
import resource
import time
from collections.abc import Iterator

ENV = "QFSITL_TEST_CPU"


def _cpu_s(who: int) -> float:
    r = resource.getrusage(who)
    return r.ru_utime + r.ru_stime


@contextlib.contextmanager
def measured(nodeid: str) -> Iterator[None]:
    """Around one test's protocol: its line appended to ``$QFSITL_TEST_CPU`` (if set)."""
    path = os.environ.get(ENV)
    if not path:
        yield
        return
    own, children = _cpu_s(resource.RUSAGE_SELF), _cpu_s(resource.RUSAGE_CHILDREN)
    wall = time.monotonic()
    try:
        yield
    finally:
        line = (f"{nodeid}\t{_cpu_s(resource.RUSAGE_SELF) - own:.3f}\t"
                f"{_cpu_s(resource.RUSAGE_CHILDREN) - children:.3f}\t"
                f"{time.monotonic() - wall:.3f}\t"
                f"{os.environ.get('PYTEST_XDIST_WORKER', 'main')}\t{time.time():.3f}\n")
        with open(path, "a", encoding="utf-8") as f:
            f.write(line)
