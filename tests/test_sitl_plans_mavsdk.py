"""MAVSDK flies waypoint plans on ``qfsitl vehicle`` as a ground-station user does: the
mission plugin (upload, download, start, progress to the end, pause/resume, set current
item, clear), MissionRaw importing the shipped QGroundControl .plan (mission, geofence and
rally points; it ends with a return that lands at the nearest rally point), the geofence
plugin with a breach and its action. (The autopilot's waypoint plans, not qfsitl's mission
YAML files.)

Real parties on 127.0.0.1 (the vehicle process, stopped by its pid; MAVSDK's native library
in this process). MAVSDK works on the wall clock and the vehicle runs at ``--speed 2``.
Waypoints passed: the track (GLOBAL_POSITION_INT as MAVSDK reports it, sampled at 20 Hz of
wall time) comes within the navigator's design tolerance of each waypoint
(``tests/test_mission_flight.pass_tol_m``) plus the reporting resolution; every waypoint
holds 1 s, so the samples see the vehicle there.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import AsyncIterator
from pathlib import Path

import pytest
from mavsdk.asyncio.plugins.geofence import Circle, FenceType, GeofenceData, Point, Polygon
from mavsdk.asyncio.plugins.mission import MissionItem, MissionPlan
from mavsdk.asyncio.plugins.telemetry import FlightMode

from qfsitl.mavlink.frames import DEFAULT_HOME, nwu_to_geodetic
from tests.flight_tolerances import GOTO_TOL_M, REPORTED_TOL_M, stop_overshoot_m, stop_residual_m
from tests.sitl import free_instance, vehicle
from tests.test_mission_flight import pass_tol_m
from tests.test_navigator import Flight
from tests.test_qgc_plan import EXAMPLE, nwu
from tests.test_sitl_mavsdk import Drone, _run, connected

#: tier (see pyproject.toml): real processes on loopback
pytestmark = pytest.mark.sitl

SPEED = "2"
NAN = math.nan
TOL_M = pass_tol_m(Flight()) + REPORTED_TOL_M


def latlon(north_m: float, east_m: float) -> tuple[float, float]:
    lat, lon, _ = nwu_to_geodetic((north_m, -east_m, 0.0), DEFAULT_HOME)
    return lat, lon


def waypoint(north_m: float, east_m: float, alt_m: float,
             action: MissionItem.VehicleAction = MissionItem.VehicleAction.NONE) -> MissionItem:
    lat, lon = latlon(north_m, east_m)
    return MissionItem(lat, lon, alt_m, NAN, False, NAN, NAN, MissionItem.CameraAction.NONE,
                       1.0, NAN, 0.5, NAN, NAN, action)


@contextlib.asynccontextmanager
async def track(d: Drone) -> AsyncIterator[list[tuple[float, float, float]]]:
    """The positions MAVSDK reports, sampled at 20 Hz while the block runs (from the first
    it knows: MAVSDK answers NaN until its first LOCAL_POSITION_NED has come)."""
    rows: list[tuple[float, float, float]] = []

    async def sample() -> None:
        while True:
            p = await d.position_nwu_m()
            if all(map(math.isfinite, p)):
                rows.append(p)
            await asyncio.sleep(0.05)

    task = asyncio.create_task(sample())
    try:
        yield rows
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


def closest(rows, target) -> float:
    return min(math.dist(p, target) for p in rows)


WPS = [(0.0, 0.0, 4.0), (15.0, 0.0, 4.0), (15.0, 10.0, 5.0), (0.0, 10.0, 4.0)]


def test_mission_plugin_upload_download_fly_pause_resume_set_current_clear(
        tmp_path: Path) -> None:
    n = free_instance()

    async def fly() -> None:
        async with connected(n) as d:
            items = [waypoint(*WPS[0], MissionItem.VehicleAction.TAKEOFF),
                     waypoint(*WPS[1]), waypoint(*WPS[2]),
                     waypoint(*WPS[3], MissionItem.VehicleAction.LAND)]
            await d.plan.upload_mission(MissionPlan(items))
            got = (await d.plan.download_mission()).mission_items
            assert len(got) == 4
            for a, b in zip(got, items, strict=True):
                assert abs(a.latitude_deg - b.latitude_deg) < 1e-7
                assert abs(a.longitude_deg - b.longitude_deg) < 1e-7
                assert abs(a.relative_altitude_m - b.relative_altitude_m) < 1e-3
            async with track(d) as rows:
                await d.action.arm()
                await d.plan.start_mission()
                await d.mode(FlightMode.MISSION)
                await d.until("item 1 done", d.plan.mission_progress, lambda p: p.current >= 2)
                await d.plan.pause_mission()
                await d.mode(FlightMode.HOLD)
                await asyncio.sleep(1.5)  # Hold stops the reference at once; 3 s simulated
                held = await d.watch(d.position_nwu_m, 1.0)
                # still: what is left of the stop's transient from cruise speed after 3 s
                # (both ends of the window), plus the pass tolerance
                cruise_m_s = Flight().stack.navigator.config.cruise_speed_m_s
                drift_m = 2 * stop_residual_m(cruise_m_s, 1.5 * float(SPEED))
                assert max(math.dist(p, held[0]) for p in held) <= drift_m + TOL_M, held
                await d.plan.set_current_mission_item(3)  # skip item 2
                await d.plan.start_mission()
                await d.until("mission finished", d.plan.is_mission_finished, bool)
                await d.until("disarmed", d.telemetry.armed, lambda a: not a)
            for wp in (WPS[0], WPS[1]):
                assert closest(rows, wp) <= TOL_M, (wp, closest(rows, wp))
            assert closest(rows, WPS[2]) > 3.0  # skipped
            final = rows[-1]
            assert math.hypot(final[0] - WPS[3][0], final[1] + WPS[3][1]) <= TOL_M, final
            progress = await d.plan.mission_progress()
            assert (progress.current, progress.total) == (4, 4)
            await d.plan.clear_mission()
            assert (await d.plan.download_mission()).mission_items == []

    with vehicle(tmp_path, n, "--speed", SPEED, mission=None, lockstep=False):
        _run(fly())


def test_mission_raw_imports_the_qgc_plan_flies_it_and_returns_to_the_nearest_rally_point(
        tmp_path: Path) -> None:
    n = free_instance()

    async def fly() -> None:
        async with connected(n) as d:
            data = await d.mission.import_qgroundcontrol_mission(str(EXAMPLE))
            assert len(data.mission_items) == 5 and len(data.rally_items) == 2
            assert len(data.geofence_items) == 4
            await d.mission.upload_mission(data.mission_items)
            await d.mission.upload_geofence(data.geofence_items)
            await d.mission.upload_rally_points(data.rally_items)
            assert len(await d.mission.download_geofence()) == 4
            assert len(await d.mission.download_rallypoints()) == 2
            await d.action.set_return_to_launch_altitude(8.0)
            async with track(d) as rows:
                await d.action.arm()
                await d.mission.start_mission()
                await d.mode(FlightMode.MISSION)
                await d.mode(FlightMode.RETURN_TO_LAUNCH)  # the plan's last item
                await d.until("disarmed", d.telemetry.armed, lambda a: not a)
            for it in data.mission_items[:4]:
                wp = nwu(it.x * 1e-7, it.y * 1e-7, it.z)
                assert closest(rows, wp) <= TOL_M, (wp, closest(rows, wp))
            r = data.rally_items[0]
            rally = nwu(r.x * 1e-7, r.y * 1e-7, 0.0)
            final = rows[-1]
            assert math.hypot(final[0] - rally[0], final[1] - rally[1]) <= (
                GOTO_TOL_M + REPORTED_TOL_M), (final, rally)

    with vehicle(tmp_path, n, "--speed", SPEED, mission=None, lockstep=False):
        _run(fly())


def test_geofence_plugin_breach_triggers_return(tmp_path: Path) -> None:
    n = free_instance()

    async def fly() -> None:
        async with connected(n) as d:
            square = [Point(*latlon(nn, e)) for nn, e in
                      ((-12.0, -12.0), (12.0, -12.0), (12.0, 12.0), (-12.0, 12.0))]
            keep_out = Circle(Point(*latlon(-30.0, 0.0)), 5.0, FenceType.EXCLUSION)
            await d.geofence.upload_geofence(GeofenceData(
                [Polygon(square, FenceType.INCLUSION)], [keep_out]))
            assert len(await d.mission.download_geofence()) == 5
            await d.param.set_param_int("GF_ACTION", 3)  # Return
            await d.action.set_return_to_launch_altitude(6.0)
            await d.takeoff(4.0)
            lat, lon = latlon(30.0, 0.0)
            async with track(d) as rows:
                await d.action.goto_location(lat, lon, DEFAULT_HOME.alt_amsl_m + 4.0, NAN)
                await d.mode(FlightMode.RETURN_TO_LAUNCH)
                await d.until("disarmed", d.telemetry.armed, lambda a: not a)
            # RTL climbs over the point of the breach (12 m north, seen within three control
            # periods: tests/test_mission_flight.py); the vehicle, at 5 m/s, goes past it by
            # the position loop's overshoot from that speed at most
            late_m = 3 * 5.0 / Flight().setup.control_rate_hz
            far = max(p[0] for p in rows)
            assert 12.0 <= far <= 12.0 + late_m + stop_overshoot_m(5.0) + TOL_M, far
            final = rows[-1]
            assert math.hypot(final[0], final[1]) <= GOTO_TOL_M + REPORTED_TOL_M
            await d.geofence.clear_geofence()
            assert await d.mission.download_geofence() == []

    with vehicle(tmp_path, n, "--speed", SPEED, mission=None, lockstep=False):
        _run(fly())
