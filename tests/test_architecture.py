"""The import contract (pyproject.toml, [tool.importlinter]) holds on the tree, and it does
catch a forbidden import: the same check on a copy of the tree with one added fails."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

#: tier (see pyproject.toml): import-linter runs as a subprocess
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
LINT = [sys.executable, "-c", "import sys; from importlinter.cli import lint_imports_command; "
        "sys.exit(lint_imports_command())", "--no-cache"]


def lint(cwd: Path) -> subprocess.CompletedProcess[str]:
    """``lint-imports`` with the project's contracts, importing the packages found in cwd."""
    return subprocess.run([*LINT, str(cwd / "pyproject.toml")], cwd=cwd, capture_output=True,
                          text=True, timeout=120, env={"PYTHONPATH": str(cwd), "PATH": ""})


def test_the_tree_keeps_every_contract() -> None:
    r = lint(ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 broken" in r.stdout and "5 kept" in r.stdout


@pytest.mark.parametrize(("module", "line", "contract"), [
    ("sim_vehicle/vehicle.py", "import qfsitl.control.controller", "Vehicle core:"),
    ("qfsitl/control/mixer.py", "import sim_vehicle.params", "Controller:"),
    ("qfsitl/mavlink/frames.py", "import qfsitl.compose.blocks", "Layers"),
    ("qfsitl/apps/run.py", "import qfsitl.apps.offboard.app", "No app imports another"),
    # a link knows the process only as its VehiclePort: not even a type-checking import
    ("sim_vehicle/links/offboard.py",
     "import typing\nif typing.TYPE_CHECKING:\n    from sim_vehicle.process import VehicleProcess",
     "Links:"),
    ("sim_vehicle/links/gcs.py", "import sim_vehicle.process", "Links:"),
    ("sim_vehicle/bridge/px4_hil.py", "from sim_vehicle.process import VehicleProcess",
     "Links:"),
])
def test_a_forbidden_import_breaks_its_contract(tmp_path: Path, module: str, line: str,
                                                contract: str) -> None:
    for pkg in ("qfsitl", "sim_vehicle"):
        shutil.copytree(ROOT / pkg, tmp_path / pkg,
                        ignore=shutil.ignore_patterns("__pycache__", "data"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    target = tmp_path / module
    target.write_text(target.read_text() + f"\n{line}  # noqa\n")
    r = lint(tmp_path)
    assert r.returncode != 0
    broken = [ln for ln in r.stdout.splitlines() if ln.endswith("BROKEN")]
    assert any(ln.startswith(contract) for ln in broken), r.stdout
