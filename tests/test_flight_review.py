"""``qfsitl export --ulog`` read by Flight Review, PX4's own log viewer: its server
(``app/serve.py``) loads the exported file of a recorded lockstep flight and builds its plot
page, and the plots it draws for a multicopter from the exported topics hold data.

Flight Review is not on PyPI and its code is not part of qfsitl: the test runs a checkout of
github.com/PX4/flight_review named by ``$QFSITL_FLIGHT_REVIEW``, under the Python named by
``$QFSITL_FLIGHT_REVIEW_PYTHON`` (default: this one) that has its ``app/requirements.txt``
installed; it skips, saying which, when either is missing.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from qfsitl.mavlink.ports import LOOPBACK
from qfsitl.runtime.ports import free_tcp_ports
from tests.sitl import ROOT, process, qfsitl
from tests.telemetry_flight import fly

#: tier (see pyproject.toml): a recorded flight, exported, served by Flight Review
pytestmark = pytest.mark.sitl

#: what Flight Review's server needs to import (its app/requirements.txt, by module name)
MODULES = ("bokeh", "pyulog", "scipy", "pyfftw", "Crypto", "simplekml", "jinja2")
#: the plots Flight Review draws from the topics qfsitl exports (its
#: app/plot_app/configured_plots.py, ``generate_plots``): each must be there, with data
PLOTS = (
    "Local Position X", "Local Position Y", "Local Position Z", "Velocity",
    "Roll Angle", "Pitch Angle", "Yaw Angle",  # vehicle_attitude(+_setpoint)
    "Roll Angular Rate", "Pitch Angular Rate", "Yaw Angular Rate",  # vehicle_angular_velocity
    "Angular Velocity FFT", "Motor Outputs",  # actuator_motors
    "Raw Acceleration", "Raw Angular Speed (Gyroscope)",  # sensor_combined
)


def flight_review() -> tuple[Path, str]:
    """The checkout and the Python to run it with, or a skip saying what is missing."""
    where = os.environ.get("QFSITL_FLIGHT_REVIEW")
    if not where:
        pytest.skip("no Flight Review checkout: set QFSITL_FLIGHT_REVIEW to a checkout of "
                    "github.com/PX4/flight_review (not on PyPI)")
    checkout = Path(where)
    if not (checkout / "app" / "serve.py").is_file():
        pytest.skip(f"QFSITL_FLIGHT_REVIEW={where} holds no app/serve.py (not a Flight "
                    "Review checkout)")
    python = os.environ.get("QFSITL_FLIGHT_REVIEW_PYTHON", sys.executable)
    probe = subprocess.run([python, "-c", f"import {', '.join(MODULES)}"],
                           capture_output=True, text=True, timeout=120)
    if probe.returncode != 0:
        pytest.skip(f"{python} lacks Flight Review's requirements (app/requirements.txt; "
                    "set QFSITL_FLIGHT_REVIEW_PYTHON): "
                    + (probe.stderr.strip().splitlines() or ["?"])[-1])
    return checkout, python


def test_flight_review_plots_an_exported_flight(tmp_path, monkeypatch):
    checkout, python = flight_review()
    monkeypatch.setenv("BROWSER", "true")  # serve.py -f opens a browser on the page: none
    flight = fly(tmp_path)
    ulg = tmp_path / "flight.ulg"
    done = subprocess.run(qfsitl("export", str(flight.mcap), "--ulog", str(ulg)),
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    (port,) = free_tcp_ports(1)
    serve = [python, "serve.py", "-f", str(ulg), "--port", str(port), "--address", LOOPBACK]
    with process(serve, tmp_path / "flight_review.log", cwd=checkout / "app"):
        pulled = subprocess.run(
            [python, str(ROOT / "tests" / "flight_review_pull.py"), f"http://{LOOPBACK}:{port}",
             str(ulg)], capture_output=True, text=True, timeout=600)
    log = (tmp_path / "flight_review.log").read_text()
    assert pulled.returncode == 0, pulled.stderr + log
    page = json.loads(pulled.stdout)
    assert page["title"] == "Flight Review - Quadrotor", (page["title"], log)  # MAV_TYPE
    drawn = {p["title"]: p["points"] for p in page["plots"]}
    missing = [t for t in PLOTS if not drawn.get(t)]
    assert not missing, (missing, sorted(drawn), log)
    assert "Traceback" not in log, log
