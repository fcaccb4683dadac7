"""The shipped layout (docs/foxglove-layout.json) in a real Foxglove-compatible app: Lichtblick's
web app, in headless Chromium, watching a live ``qfsitl run --foxglove`` flight the way a user
does (``tests.lichtblick_scenario``, inside a loopback-only network namespace).

Needs a built Lichtblick web app at ``$QFSITL_LICHTBLICK_WEB`` (the folder with its
``index.html``: ``yarn web:build:prod`` writes ``web/.webpack``), Chromium (``chromium`` on
PATH or ``$QFSITL_CHROMIUM``), node and npm (puppeteer-core, which downloads no browser, is
installed into ``.node/``) and a network namespace; skipped with the reason otherwise.

What is asserted comes from the page the app shows (its DOM text): every panel of the layout
is open under the layout's own title (the titles and plot labels exist only in the layout
file), the app is connected to qfsitl's server (the data source is ``ws://127.0.0.1:8765``
and the Topics list holds the topics qfsitl's server advertises, which exist nowhere else),
and messages arrived (the Topics list counts them on the topics the panels show).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from qfsitl.mavlink.ports import FOXGLOVE_PORT, ws_url
from qfsitl.runtime.flightstacks import netns_prefix
from qfsitl.telemetry import topics
from tests.lichtblick_scenario import LAYOUT, RESULT_PREFIX, chromium
from tests.node_tools import BROWSER_PACKAGES, install_node_packages
from tests.sitl import ROOT

#: tier (see pyproject.toml): starts a flight, a web server and a browser
pytestmark = pytest.mark.sitl

APP_ENV = "QFSITL_LICHTBLICK_WEB"
#: the flight at half real time: on a busy 2-core machine, with WebGL in software, the page
#: keeps up with half the rates (at full speed a screenshot waits ~90 s for a frame)
SPEED = 0.5
WATCH_S = 40.0  # wall seconds the page watches the flight: its first steps (t = 2, 10, 18 s)
VEHICLE = "quad0"  # the layout's vehicle: qfsitl run's default name (instance 0)
#: the scenario's own limits (app load, flight stop) are inside; this only ends a hung one
SCENARIO_TIMEOUT_S = 900.0


def _skip_reason() -> str | None:
    app = os.environ.get(APP_ENV)
    if not app:
        return (f"${APP_ENV} is not set: point it at a built Lichtblick web app (its "
                "web/.webpack after 'yarn web:build:prod')")
    if not (Path(app) / "index.html").exists():
        return f"${APP_ENV}={app} holds no index.html (not a built web app)"
    if chromium() is None:
        return "no Chromium (chromium on PATH, or $QFSITL_CHROMIUM)"
    if netns_prefix() is None:
        return ("cannot create a loopback-only network namespace (needs root or unprivileged "
                "user namespaces, 'unshare' and 'ip'): Chromium is run only inside one")
    return None


@pytest.fixture(scope="module")
def page(tmp_path_factory) -> dict:
    reason = _skip_reason()
    if reason:
        pytest.skip(reason)
    node_path = install_node_packages(BROWSER_PACKAGES)
    work = tmp_path_factory.mktemp("lichtblick")
    argv = [*(netns_prefix() or []), sys.executable, "-m", "tests.lichtblick_scenario",
            "--app", os.environ[APP_ENV], "--workdir", str(work), "--watch-s", f"{WATCH_S:g}",
            "--speed", f"{SPEED:g}"]
    out = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True,
                         timeout=SCENARIO_TIMEOUT_S, env={**os.environ, "NODE_PATH": node_path},
                         check=False)
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith(RESULT_PREFIX)]
    assert lines, f"no result:\n{out.stdout[-3000:]}\n{out.stderr[-3000:]}"
    result = json.loads(lines[-1][len(RESULT_PREFIX):])
    assert result["ok"], json.dumps(result, indent=1)[-6000:]
    return result["page"]


def _layout() -> dict:
    return json.loads(LAYOUT.read_text())


def _titles() -> list[str]:
    return [c["lichtblickPanelTitle"] for c in _layout()["configById"].values()
            if "lichtblickPanelTitle" in c]


def _layout_topics() -> set[str]:
    """Every topic the layout names: the 3D panel's, the plots' paths, the log panel's."""
    topics: set[str] = set()
    for cfg in _layout()["configById"].values():
        topics |= set(cfg.get("topics", {}))
        topics |= {p["value"].split('"')[1] for p in cfg.get("paths", [])}
        if "topicToRender" in cfg:
            topics.add(cfg["topicToRender"])
    return topics


def test_every_panel_of_the_layout_is_open_under_its_title(page) -> None:
    assert _titles(), "the layout names no panel titles"
    missing = [t for t in _titles() if t not in page["text"]]
    assert not missing, f"panel titles not on the page: {missing}\n{page['text'][:3000]}"
    labels = [p["label"] for c in _layout()["configById"].values() for p in c.get("paths", [])]
    missing = [lb for lb in labels if lb not in page["text"]]
    assert not missing, f"plot labels not on the page: {missing}\n{page['text'][:3000]}"


def _listed(text: str) -> dict[str, tuple[str, int]]:
    """The Topics sidebar as shown: topic -> (schema name, messages received so far); a row
    is four lines, topic, schema, rate, count ("—" while none came)."""
    lines = [ln.strip() for ln in text.splitlines()]
    rows = {}
    for i, line in enumerate(lines[:-3]):
        if line.startswith("qfsitl/"):
            count = lines[i + 3].replace(",", "")
            rows[line] = (lines[i + 1], int(count) if count.isdigit() else 0)
    return rows


def test_the_app_is_connected_to_the_flight_and_lists_its_topics(page) -> None:
    # the app bar names the data source (its text may wrap inside the URL)
    assert ws_url(FOXGLOVE_PORT) in "".join(page["text"].split()), page["text"][:3000]
    listed = _listed(page["text"])
    missing = sorted(_layout_topics() - set(listed))
    assert not missing, f"topics of the layout not listed: {missing}\n{page['text'][:3000]}"
    for topic in topics.TOPICS:  # every channel of the vehicle, each with its schema
        key = topics.key(VEHICLE, topic)
        assert listed.get(key, ("not listed",))[0] == topics.TOPICS[topic].schema, key
    assert "Failed to parse channel schema" not in page["alertsText"], page["alertsText"]


def test_the_panels_topics_received_the_flight(page) -> None:
    """The plots' and the 3D panel's topics got messages (the events panel's topic is left
    out: a flight's first events come as the channels are advertised, before the app has
    subscribed, and the mission's next one only at its end)."""
    listed = _listed(page["text"])
    shown = _layout_topics() - {c["topicToRender"] for c in _layout()["configById"].values()
                                if "topicToRender" in c}
    assert shown
    silent = sorted(t for t in shown if listed.get(t, ("", 0))[1] == 0)
    assert not silent, f"no message on {silent}:\n{page['text'][:3000]}"
