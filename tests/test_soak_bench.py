"""``bench/soak.py --smoke`` runs (a 20 s mission through ``simulate`` and ``run``) and
prints its figures for every process. Only that it runs and what it prints: no figure is
judged here (a shared machine's times and memory are not a test's business)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.sitl import ROOT

#: tier (see pyproject.toml): the soak bench, processes and all, at its smoke size
pytestmark = pytest.mark.sitl


def test_the_soak_bench_smoke_runs_and_prints_its_figures():
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "soak.py"), "--smoke"],
                       capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    out = r.stdout
    for row in ("simulate / simulate", "run / launcher", "run / vehicle", "run / offboard"):
        line = next((ln for ln in out.splitlines() if ln.startswith(row)), None)
        assert line is not None, (row, out)
        assert float(line[len(row):].split()[0]) > 0  # its peak RSS, MB
    assert "slope MB/sim h" in out
    assert "simulate end to end:" in out and "run files after the flight:" in out
    assert "[run] wall" in out  # the samples printed at intervals
