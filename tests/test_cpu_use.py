"""``tests/cpu_use.py``: each test's CPU (its own and its children's) and wall time, opt-in."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from tests.cpu_use import ENV, measured


@pytest.mark.sitl  # starts a process (tests/tiers.py)
def test_a_test_s_own_and_its_children_s_cpu_are_written(tmp_path, monkeypatch) -> None:
    out = tmp_path / "cpu.tsv"
    monkeypatch.setenv(ENV, str(out))
    with measured("t::busy"):
        end = time.process_time() + 0.05
        while time.process_time() < end:  # 50 ms of this process's CPU
            pass
        subprocess.run([sys.executable, "-c",
                        "import time\nend = time.process_time() + 0.05\n"
                        "while time.process_time() < end: pass"], check=True)
    monkeypatch.setenv("PYTEST_XDIST_WORKER", "gw7")
    before = time.time()
    with measured("t::second"):
        pass
    first, second = out.read_text().rstrip("\n").split("\n")
    name, own, children, wall, _worker, _ended = first.split("\t")
    assert name == "t::busy"
    assert float(own) >= 0.05 and float(children) >= 0.05
    assert float(wall) >= float(own)
    *_, worker, ended = second.split("\t")
    assert worker == "gw7" and before - 1e-3 <= float(ended) <= time.time() + 1e-3  # ms printed


def test_off_without_the_variable(tmp_path, monkeypatch) -> None:
    monkeypatch.delenv(ENV, raising=False)
    monkeypatch.chdir(tmp_path)
    with measured("t::idle"):
        pass
    assert list(tmp_path.iterdir()) == []
