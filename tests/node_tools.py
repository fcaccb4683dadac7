"""Foxglove's npm packages for the tests, installed into the repository's gitignored
``.node/`` folder (skips with the reason when npm or node is absent). The install holds a
lock on ``.node/.install.lock``: tests on parallel workers (tests/parallel.py) install one
after the other into the one folder, and the later ones find the packages there; npm runs in
the host's network (a worker's own has no way out)."""

from __future__ import annotations

import fcntl
import json
import shutil
import subprocess
from collections.abc import Mapping
from pathlib import Path

import pytest

from tests.parallel import in_host_network

ROOT = Path(__file__).resolve().parents[1]
NODE_DIR = ROOT / ".node"
SCRIPTS = ROOT / "tests" / "node"
PACKAGES = {"@foxglove/ws-protocol": "0.8.0", "@foxglove/schemas": "2.1.0",
            "protobufjs": "7.6.6", "ws": "8.23.4"}
#: the browser driver of tests/node/lichtblick_watch.cjs (drives the system's Chromium: this
#: package downloads no browser)
BROWSER_PACKAGES = {"puppeteer-core": "24.43.1"}


def _installed(packages: Mapping[str, str]) -> bool:
    for name, version in packages.items():
        manifest = NODE_DIR / "node_modules" / name / "package.json"
        if not manifest.exists() or json.loads(manifest.read_text())["version"] != version:
            return False
    return True


def install_node_packages(packages: Mapping[str, str] = PACKAGES) -> str:
    """Install ``packages`` (name: exact version) if needed; the NODE_PATH that lets node
    find them."""
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None or npm is None:
        pytest.skip("node and npm are needed to run Foxglove's own protocol client "
                    "(@foxglove/ws-protocol); install nodejs and npm")
    if not _installed(packages):
        NODE_DIR.mkdir(exist_ok=True)
        with open(NODE_DIR / ".install.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
            if not _installed(packages):  # not installed meanwhile by another worker
                manifest = NODE_DIR / "package.json"
                if not manifest.exists():
                    manifest.write_text('{"name": "qfsitl-test-node", "private": true}\n')
                argv, fds = in_host_network(
                    [npm, "install", "--no-audit", "--no-fund", "--save-exact",
                     *(f"{n}@{v}" for n, v in packages.items())])
                subprocess.run(argv, pass_fds=fds, cwd=NODE_DIR, check=True,
                               capture_output=True, timeout=600)
    return str(NODE_DIR / "node_modules")


def node_command(script: str, *args: str) -> list[str]:
    """``node tests/node/SCRIPT ARGS``."""
    return [shutil.which("node") or "node", str(SCRIPTS / script), *args]
