"""Lichtblick's web app (the open-source fork of Foxglove) watching a live
``qfsitl run --foxglove`` flight, the way a user does, inside a loopback-only network
namespace (Chromium otherwise calls Google's services; the caller starts this module as
``netns_prefix() + [python, -m, tests.lichtblick_scenario, ...]``).

The built web app and the shipped layout are served by ``python -m http.server`` on
127.0.0.1; headless Chromium (``tests/node/lichtblick_watch.cjs``) opens the app at
``/?ds=foxglove-websocket&ds.url=ws://127.0.0.1:8765&layoutUrl=.../foxglove-layout.json``
(Lichtblick's own URL parameters: ``parseAppURLState`` in ``suite-base/src/util/
appURLState.ts``; the layout is fetched and imported as the layout menu's import does,
``Workspace.tsx``'s ``fetchLayoutFromUrl``). Once the layout's panels are up (the app retries
the WebSocket every 3 s until the server is there), ``qfsitl run --mission M --realtime --speed F
--foxglove`` flies; ``--watch-s`` after the mission started, the browser (told by a file) takes
the screenshot, then the page is read (its Topics list counts what came, up to then).

    python -m tests.lichtblick_scenario --app DIR --workdir DIR [--watch-s S] [--speed F]

prints ``RESULT_PREFIX`` + a JSON object: ``ok``, ``error``, ``url``, ``page`` (what the page
showed: its text, panel ids, the Alerts tab's text, console lines), ``png``, ``run_returncode``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any
from urllib.parse import urlencode

from qfsitl.mavlink.ports import FOXGLOVE_PORT, LOOPBACK, ws_url
from qfsitl.runtime.flightstacks import in_loopback_netns
from qfsitl.runtime.ports import free_tcp_ports
from tests.node_tools import node_command
from tests.sitl import MISSIONS, ROOT, process, qfsitl, stop, wait_for_text

RESULT_PREFIX = "LICHTBLICK_RESULT "
LAYOUT = ROOT / "docs" / "foxglove-layout.json"
#: the name the layout is served under (Lichtblick names the imported layout after the file)
LAYOUT_NAME = "foxglove-layout.json"
#: the page's first load (a ~30 MB bundle, WebGL in software) on a busy 2-core machine
APP_READY_TIMEOUT_S = 240.0


def site(app: Path, layout: Path, root: Path) -> Path:
    """A folder to serve: the web app's files (links) and the layout beside them."""
    root.mkdir(parents=True, exist_ok=True)
    for entry in app.iterdir():
        link = root / entry.name
        if not link.exists():
            link.symlink_to(entry.resolve())
    shutil.copyfile(layout, root / LAYOUT_NAME)
    return root


def app_url(http_port: int, foxglove_port: int) -> str:
    """The URL a user opens: the app, the Foxglove WebSocket source, the layout to import."""
    base = f"http://{LOOPBACK}:{http_port}/"
    query = urlencode({"ds": "foxglove-websocket", "ds.url": ws_url(foxglove_port),
                       "layoutUrl": base + LAYOUT_NAME})
    return f"{base}?{query}"


def chromium() -> str | None:
    """The Chromium binary (``$QFSITL_CHROMIUM``, else ``chromium`` on PATH), or None."""
    return os.environ.get("QFSITL_CHROMIUM") or shutil.which("chromium")


def watch(app: Path, workdir: Path, watch_s: float, mission: Path, speed: float = 1.0
          ) -> dict[str, Any]:
    """Serve the app, open it in Chromium, fly ``mission`` at ``speed`` x real time; what
    was seen."""
    (http_port,) = free_tcp_ports(1)
    root = site(app, LAYOUT, workdir / "site")
    url = app_url(http_port, FOXGLOVE_PORT)
    page_json, png = workdir / "page.json", workdir / "lichtblick.png"
    result: dict[str, Any] = {"ok": False, "url": url, "png": str(png), "error": None}
    server = [sys.executable, "-m", "http.server", "--bind", LOOPBACK, str(http_port),
              "--directory", str(root)]
    shoot = workdir / "shoot"
    driver = node_command("lichtblick_watch.cjs", url, str(page_json), str(png), str(shoot),
                          chromium() or "chromium")
    run = qfsitl("run", "--mission", str(mission), "--realtime", "--speed", f"{speed:g}",
                 "--foxglove",
                 str(FOXGLOVE_PORT), "--out", str(workdir / "run"), "--quiet")
    with contextlib.ExitStack() as stack:
        stack.enter_context(process(server, workdir / "http.log", ready="Serving HTTP"))
        viewer = stack.enter_context(process(driver, workdir / "chromium.log",
                                             ready="app ready",
                                             ready_timeout_s=APP_READY_TIMEOUT_S,
                                             stop_timeout_s=20.0, group=True))
        flight = stack.enter_context(process(run, workdir / "run.log", stop_timeout_s=20.0))
        wait_for_text(workdir / "run.log", ": t = 0", 120.0, flight)  # the mission is on
        time.sleep(watch_s)  # a person watching
        shoot.touch()
        try:
            viewer.wait(APP_READY_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            result["error"] = "the browser did not finish"
        stop(flight, signal.SIGINT, 30.0)  # the flight need not run to its end
        result["run_returncode"] = flight.returncode
        result["viewer_returncode"] = viewer.returncode
    if page_json.exists():
        result["page"] = json.loads(page_json.read_text())
        result["ok"] = result["error"] is None and viewer.returncode == 0
    else:
        err = page_json.with_name(page_json.name + ".error")
        result["error"] = (err.read_text() if err.exists() else "no page state") + "\n" + \
            (workdir / "chromium.log").read_text(errors="replace")[-3000:]
    return result


def main() -> int:
    """Run the scenario; print its result line."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--app", required=True, type=Path, help="the built web app (index.html)")
    p.add_argument("--workdir", required=True, type=Path)
    p.add_argument("--watch-s", type=float, default=20.0,
                   help="wall seconds the page watches the flight before it is read")
    p.add_argument("--mission", type=Path, default=MISSIONS / "steps.yaml")
    p.add_argument("--speed", type=float, default=1.0, help="the flight's real-time factor")
    args = p.parse_args()
    if not in_loopback_netns():
        print("refused: run inside a loopback-only network namespace (netns_prefix())")
        return 2
    try:
        result = watch(args.app, args.workdir, args.watch_s, args.mission, args.speed)
    except Exception as exc:  # reported as the result: the caller asserts on it
        result = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
    print(RESULT_PREFIX + json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
