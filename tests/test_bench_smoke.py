"""Benchmarks that cannot rot (issue 17): every ``bench/*.py`` runs at its tiny size
(``--smoke``) and prints its figures. Nothing here looks at a time: a figure is only required
to be printed, whatever its value."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

#: tier (see pyproject.toml): every bench, processes and all, at its smoke size
pytestmark = pytest.mark.sitl

ROOT = Path(__file__).resolve().parents[1]
#: benches whose smoke run a test of their own makes and judges more closely (run once)
OWN_TEST = {"soak.py": "tests/test_soak_bench.py"}
BENCHES = sorted(p.name for p in (ROOT / "bench").glob("*.py") if p.name not in OWN_TEST)
#: a line of each bench's figures (a bench not listed must print some number)
FIGURES = {
    "bridge.py": "companion cpu/sim s",
    "bridge_peer.py": "round trips/s with a fake peer",
    "campaign.py": "throughput ratio:",
    "closed_loop.py": "simulate steps.yaml, x real time",
    "codec.py": "HIL_ACTUATOR_CONTROLS",
    "foxglove_guard.py": "through the guard",
    "fuzz.py": "vehicle survived:",
    "impaired.py": "same metrics",
    "sitl_lockstep.py": "as the two processes noted it",
    "startup.py": "total / target",
    "telemetry.py": "recorder CPU per sample",
}
SMOKE_TIMEOUT_S = 900.0


def test_every_bench_is_listed() -> None:
    assert set(FIGURES) <= set(BENCHES)  # a bench renamed or gone: update the list
    for bench, test in OWN_TEST.items():  # and each left out here runs in its own test
        assert (ROOT / "bench" / bench).exists() and f"bench\" / \"{bench}\"" in (
            ROOT / test).read_text(), (bench, test)


@pytest.mark.parametrize("bench", BENCHES)
def test_bench_runs_at_its_smoke_size(bench: str) -> None:
    p = subprocess.run([sys.executable, str(ROOT / "bench" / bench), "--smoke"], cwd=ROOT,
                       capture_output=True, text=True, timeout=SMOKE_TIMEOUT_S)
    assert p.returncode == 0, f"{bench} --smoke: exit {p.returncode}\n{p.stdout[-3000:]}\n" \
                              f"{p.stderr[-3000:]}"
    assert re.search(r"\d", p.stdout), f"{bench} printed no figure:\n{p.stdout}"
    if bench in FIGURES:
        assert FIGURES[bench] in p.stdout, f"{bench}: no '{FIGURES[bench]}':\n{p.stdout}"
