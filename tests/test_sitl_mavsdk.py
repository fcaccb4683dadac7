"""MAVSDK flies the vehicle as a ground-station user does, no offboard: connect, telemetry,
parameters, mission list, arm, takeoff, hold, go to, return to launch, land, disarm.

Two real parties on 127.0.0.1: ``qfsitl vehicle`` (a process, stopped by its pid at the end
whatever happens) and MAVSDK (PyPI ``mavsdk`` >= 4: the native library in this process, no
mavsdk_server; its asyncio API), listening on the vehicle's ground-station port ``gcs_port(N)``.
MAVSDK works on the wall clock, so the vehicle runs in real time (``--speed`` 1) and each
test flies tens of seconds. Every wait has a wall-clock limit that only fails a hung test;
the numbers asserted are the flight's (tolerances: ``tests/flight_tolerances.py``).

MAVSDK's PX4 paths (MAVSDK ``action_impl.cpp``): takeoff() sends NAV_TAKEOFF with no params
(the altitude is MIS_TAKEOFF_ALT, which set_takeoff_altitude() writes); hold() and
return_to_launch() set AUTO.LOITER / AUTO.RTL with DO_SET_MODE; goto_location() sets Hold,
then DO_REPOSITION as COMMAND_INT (GLOBAL_INT, degE7, AMSL, yaw in radians); land() sends
NAV_LAND; set_return_to_launch_altitude() writes RTL_RETURN_ALT.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from pathlib import Path
from typing import Any

import pytest
from mavsdk import ComponentType, Configuration
from mavsdk.asyncio import Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.geofence import GeofenceAsync
from mavsdk.asyncio.plugins.mission import MissionAsync
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync

from qfsitl.mavlink.frames import DEFAULT_HOME, geodetic_to_nwu
from qfsitl.mavlink.ports import LOOPBACK, gcs_port
from tests.flight_tolerances import GOTO_TOL_M, HOLD_TOL_M, REPORTED_TOL_M
from tests.sitl import free_instance, vehicle

#: tier (see pyproject.toml): real processes on loopback
pytestmark = pytest.mark.sitl

CONNECT_S = 30.0  # wall-clock limits: only a hung test reaches them
FLIGHT_S = 60.0
POLL_S = 0.1
SETTLED_WINDOW_S = 2.0  # a settled value is watched this long (wall time, real time)


class Drone:
    """A MAVSDK user's handles on the one system it found."""

    def __init__(self, system: Any) -> None:
        self.action = ActionAsync(system)
        self.telemetry = TelemetryAsync(system)
        self.param = ParamAsync(system)
        self.mission = MissionRawAsync(system)
        self.plan = MissionAsync(system)  # the mission plugin (tests/test_sitl_plans_mavsdk.py)
        self.geofence = GeofenceAsync(system)

    async def until(self, what: str, probe: Callable[[], Awaitable[Any]],
                    ok: Callable[[Any], bool], timeout_s: float = FLIGHT_S) -> Any:
        """Poll ``probe`` until ``ok`` holds; its value. AssertionError after ``timeout_s``."""
        limit = time.monotonic() + timeout_s
        last = None
        while time.monotonic() < limit:
            last = await probe()
            if ok(last):
                return last
            await asyncio.sleep(POLL_S)
        raise AssertionError(f"{what}: not within {timeout_s} s (last: {last})")

    async def watch(self, probe: Callable[[], Awaitable[Any]], duration_s: float) -> list[Any]:
        """Every value of ``probe`` over ``duration_s``."""
        out = []
        limit = time.monotonic() + duration_s
        while time.monotonic() < limit:
            out.append(await probe())
            await asyncio.sleep(POLL_S)
        return out

    async def mode(self, mode: FlightMode) -> None:
        await self.until(f"flight mode {mode.name}", self.telemetry.flight_mode,
                         lambda m: m == mode)

    async def position_nwu_m(self) -> tuple[float, float, float]:
        """GLOBAL_POSITION_INT as MAVSDK reports it, in the paper's frame (z: above home)."""
        p = await self.telemetry.position()
        x, y, _ = geodetic_to_nwu(p.latitude_deg, p.longitude_deg, DEFAULT_HOME.alt_amsl_m)
        return (x, y, p.relative_altitude_m)

    async def takeoff(self, alt_m: float) -> None:
        """set_takeoff_altitude, arm, takeoff; back when Hold is reported."""
        await self.action.set_takeoff_altitude(alt_m)
        await self.action.arm()
        await self.action.takeoff()
        await self.mode(FlightMode.TAKEOFF)
        await self.mode(FlightMode.HOLD)  # PX4: the takeoff ends in Hold


@contextlib.asynccontextmanager
async def connected(instance: int) -> AsyncIterator[Drone]:
    """MAVSDK as a ground station on udp ``gcs_port(N)`` on the loopback, with the vehicle
    found and its position known; destroyed at the end."""
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpin://{LOOPBACK}:{gcs_port(instance)}")
        system = await sdk.first_autopilot(timeout_s=CONNECT_S)
        assert system is not None, "MAVSDK found no autopilot"
        drone = Drone(system)
        await drone.until("a home position", drone.telemetry.home,
                          lambda h: math.isfinite(h.latitude_deg), CONNECT_S)
        yield drone


def _run(coro: Awaitable[Any]) -> Any:
    return asyncio.run(asyncio.wait_for(coro, timeout=4 * FLIGHT_S))  # type: ignore[arg-type]


def test_mavsdk_connects_reads_parameters_takes_off_holds_goes_to_and_returns(
        tmp_path: Path) -> None:
    n = free_instance()

    async def fly() -> None:
        async with connected(n) as d:
            home = await d.telemetry.home()
            assert home.latitude_deg == pytest.approx(DEFAULT_HOME.lat_deg, abs=1e-7)
            assert home.longitude_deg == pytest.approx(DEFAULT_HOME.lon_deg, abs=1e-7)
            assert home.absolute_altitude_m == pytest.approx(DEFAULT_HOME.alt_amsl_m, abs=1e-3)
            assert not await d.telemetry.armed()
            assert await d.telemetry.flight_mode() == FlightMode.HOLD
            # parameters: the whole table, one read, one write
            names = {p.name for p in (await d.param.get_all_params()).float_params}
            assert {"MIS_TAKEOFF_ALT", "RTL_RETURN_ALT", "SIM_MASS"} <= names
            assert await d.param.get_param_float("SIM_MASS") == pytest.approx(0.5)
            await d.action.set_return_to_launch_altitude(8.0)
            assert await d.action.get_return_to_launch_altitude() == pytest.approx(8.0)
            assert await d.mission.download_mission() == []  # the mission list: empty
            # takeoff to 5 m: Hold there
            await d.takeoff(5.0)
            assert await d.action.get_takeoff_altitude() == pytest.approx(5.0)
            assert await d.telemetry.armed() and await d.telemetry.in_air()
            await asyncio.sleep(3.0)  # settle (tests/flight_tolerances.py: SETTLE_S)
            alts = [p.relative_altitude_m for p in
                    await d.watch(d.telemetry.position, SETTLED_WINDOW_S)]
            assert max(abs(a - 5.0) for a in alts) <= HOLD_TOL_M + REPORTED_TOL_M, alts
            # hold (already Hold: accepted, stays)
            await d.action.hold()
            # go to 10 m north, 5 m east, 6 m up, heading 90 deg
            lat = DEFAULT_HOME.lat_deg + math.degrees(10.0 / 6_371_000.0)
            lon = DEFAULT_HOME.lon_deg + math.degrees(
                5.0 / (6_371_000.0 * math.cos(math.radians(DEFAULT_HOME.lat_deg))))
            await d.action.goto_location(lat, lon, DEFAULT_HOME.alt_amsl_m + 6.0, 90.0)
            target = (10.0, -5.0, 6.0)
            await d.until("at the go-to target", d.position_nwu_m,
                          lambda p: math.dist(p, target) < 0.05)
            await asyncio.sleep(3.0)
            seen = await d.watch(d.position_nwu_m, SETTLED_WINDOW_S)
            tol = GOTO_TOL_M + REPORTED_TOL_M
            assert max(math.dist(p, target) for p in seen) <= tol, seen
            heading = (await d.telemetry.heading()).heading_deg
            assert heading == pytest.approx(90.0, abs=0.5)
            # return to launch: climb to 8 m, fly home, land, disarm
            await d.action.return_to_launch()
            await d.mode(FlightMode.RETURN_TO_LAUNCH)
            peak = await d.until("at the return altitude", d.position_nwu_m,
                                 lambda p: p[2] > 7.9)
            assert math.hypot(peak[0] - 10.0, peak[1] + 5.0) < 0.2  # climbed first
            await d.until("landing", d.telemetry.landed_state,
                          lambda s: s == LandedState.LANDING)
            await d.until("disarmed", d.telemetry.armed, lambda a: not a)
            final = await d.position_nwu_m()
            assert math.hypot(final[0], final[1]) <= GOTO_TOL_M + REPORTED_TOL_M, final
            assert final[2] == pytest.approx(0.0, abs=REPORTED_TOL_M)
            assert await d.telemetry.landed_state() == LandedState.ON_GROUND

    with vehicle(tmp_path, n, mission=None, lockstep=False):
        _run(fly())


def test_mavsdk_takes_off_and_lands(tmp_path: Path) -> None:
    n = free_instance()

    async def fly() -> None:
        async with connected(n) as d:
            await d.takeoff(3.0)
            await d.until("at 3 m", d.telemetry.position,
                          lambda p: abs(p.relative_altitude_m - 3.0) < 0.02)
            await d.action.land()
            await d.mode(FlightMode.LAND)
            await d.until("disarmed", d.telemetry.armed, lambda a: not a)
            assert (await d.telemetry.position()).relative_altitude_m == pytest.approx(
                0.0, abs=REPORTED_TOL_M)
            assert await d.telemetry.landed_state() == LandedState.ON_GROUND

    with vehicle(tmp_path, n, mission=None, lockstep=False):
        _run(fly())
