"""MAVProxy loads a waypoint plan (QGC WPL 110, ``wp load``) into ``qfsitl vehicle`` and
flies it as a user types it: ``wp load``, ``wp list``, ``arm throttle``, ``long
MISSION_START``; the plan ends with a land. (The autopilot's waypoint plan, not a qfsitl
mission YAML file.)

Three parties on 127.0.0.1, as ``tests/test_sitl_mavproxy.py`` (its ``Watcher`` and
``mavproxy`` helpers), the vehicle at ``--speed 2``. Waypoints passed: the track
(GLOBAL_POSITION_INT from MAVProxy's ``--out``) within the navigator's design tolerance of
each (``tests/test_mission_flight.pass_tol_m``) plus the reporting resolution; every
waypoint holds 1 s (param1), so the samples see the vehicle there.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from qfsitl.mavlink.frames import DEFAULT_HOME, geodetic_to_nwu
from qfsitl.mavlink.px4_modes import AutoSubMode, MainMode
from tests.flight_tolerances import REPORTED_TOL_M
from tests.sitl import free_instance, vehicle, wait_for_text
from tests.test_mission_flight import pass_tol_m
from tests.test_navigator import Flight
from tests.test_sitl_mavproxy import MAVPROXY, Watcher, mavproxy

#: tier (see pyproject.toml): real processes on loopback
pytestmark = pytest.mark.sitl

PLAN = Path(__file__).with_name("plans") / "box.waypoints"


def plan_points() -> list[tuple[float, float, float]]:
    out = []
    for line in PLAN.read_text().splitlines()[1:]:
        f = line.split("\t")
        x, y, _ = geodetic_to_nwu(float(f[8]), float(f[9]), DEFAULT_HOME.alt_amsl_m)
        out.append((x, y, float(f[10])))
    return out


def test_mavproxy_wp_load_and_fly_to_the_landing(tmp_path: Path) -> None:
    assert MAVPROXY.exists(), f"{MAVPROXY}: pip install MAVProxy"
    n = free_instance()
    watcher = Watcher()
    tol = pass_tol_m(Flight()) + REPORTED_TOL_M
    try:
        with (vehicle(tmp_path, n, "--speed", "2", mission=None, lockstep=False),
              mavproxy(tmp_path, n, watcher.port) as type_):
            wait_for_text(type_.log, " parameters", 60.0)
            type_(f"wp load {PLAN}", "Loaded 4 waypoints in")
            watcher.until("MISSION_CURRENT of 4", lambda w: w.last["MISSION_CURRENT"].total == 4)
            type_("wp list", "Requesting 4 waypoints")
            wait_for_text(type_.log, "21 3 47.39774", 20.0)  # the download's last item: land
            type_("arm throttle", "COMPONENT_ARM_DISARM: ACCEPTED")
            type_("long MISSION_START", "MISSION_START: ACCEPTED")
            watcher.until("AUTO.MISSION",
                          lambda w: w.mode() == (MainMode.AUTO, AutoSubMode.MISSION))
            rows = []
            reached = set()

            def flown(w: Watcher) -> bool:
                rows.append(w.position_nwu_m())
                if "MISSION_ITEM_REACHED" in w.last:
                    reached.add(w.last["MISSION_ITEM_REACHED"].seq)
                return not w.armed()

            watcher.until("landed and disarmed", flown)
            points = plan_points()
            for wp in points[:3]:
                d = min(math.dist(p, wp) for p in rows)
                assert d <= tol, (wp, d)
            final = rows[-1]
            land = points[3]
            assert math.hypot(final[0] - land[0], final[1] - land[1]) <= tol, final
            assert abs(final[2]) <= REPORTED_TOL_M
            assert 3 in reached
            assert watcher.mode() == (MainMode.AUTO, AutoSubMode.MISSION)
    finally:
        watcher.close()
