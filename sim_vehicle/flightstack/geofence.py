"""Geofence: the stored fence plan (inclusion/exclusion polygons and circles) and PX4's
maximum distance and height from home, checked every period; a breach triggers GF_ACTION.

As PX4's ``Geofence.cpp``: the vehicle is inside when it is within at least one inclusion
area (if there is any) and outside every exclusion area; GF_MAX_HOR_DIST / GF_MAX_VER_DIST
[m] (0: off) bound the horizontal distance and the height above home. GF_ACTION (PX4's
values): 0 none, 1 warning, 2 Hold (AUTO.LOITER), 3 Return (AUTO.RTL), 4 terminate (not
simulated: the vehicle lands, as 5), 5 Land (AUTO.LAND). PX4's default is 2.

The action is taken once, when the vehicle (armed, in the air) goes from inside to outside
(a breach); back inside, the next breach acts again. A breach is announced with a
STATUSTEXT ("Geofence breached: ...", severity CRITICAL) and shown in SYS_STATUS: the
MAV_SYS_STATUS_GEOFENCE bit is present and enabled while a fence is set, healthy while not
breached. Polygons and circles are taken in the local flat frame of home (the vehicle's
10 km world).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.frames import Home
from sim_vehicle.flightstack.missions import PlanStore
from sim_vehicle.flightstack.plan_items import (
    CIRCLE_COMMANDS,
    FENCE,
    MAX_ALTITUDE_M,
    MAX_DISTANCE_M,
    POLYGON_COMMANDS,
    fence_shapes,
)

m = mavlink
Vec3 = tuple[float, float, float]
XY = tuple[float, float]

GF_NONE, GF_WARN, GF_HOLD, GF_RTL, GF_TERMINATE, GF_LAND = range(6)


@dataclass
class FenceConfig:
    """Geofence settings, PX4's parameter names in brackets (PX4's defaults)."""

    action: float = GF_HOLD  # [GF_ACTION]
    max_hor_dist_m: float = 0.0  # [GF_MAX_HOR_DIST] 0: off
    max_ver_dist_m: float = 0.0  # [GF_MAX_VER_DIST] 0: off


#: Parameter name -> (FenceConfig field, unit, min, max, description).
FENCE_PARAMS: dict[str, tuple[str, str, float, float, str]] = {
    "GF_ACTION": ("action", "", 0.0, 5.0, "Geofence breach action"),
    "GF_MAX_HOR_DIST": ("max_hor_dist_m", "m", 0.0, MAX_DISTANCE_M, "Max horizontal distance"),
    "GF_MAX_VER_DIST": ("max_ver_dist_m", "m", 0.0, MAX_ALTITUDE_M, "Max vertical distance"),
}


@dataclass(frozen=True)
class Area:
    """A fence area in the local frame: a polygon (vertices) or a circle (centre, radius)."""

    inclusion: bool
    vertices: tuple[XY, ...] = ()
    centre: XY = (0.0, 0.0)
    radius_m: float = 0.0

    def contains(self, x: float, y: float) -> bool:
        if not self.vertices:
            return math.hypot(x - self.centre[0], y - self.centre[1]) <= self.radius_m
        inside = False  # even-odd ray casting
        v = self.vertices
        for (x1, y1), (x2, y2) in zip(v, v[1:] + v[:1], strict=True):
            if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
                inside = not inside
        return inside


class Geofence:
    """Breach detection and the action to take (see the module docstring)."""

    def __init__(self, store: PlanStore, home: Home, config: FenceConfig | None = None) -> None:
        self.store = store
        self.home = home
        self.config = config if config is not None else FenceConfig()
        self.breached = False
        self.breaches = 0
        self._version = -1
        self._areas: tuple[Area, ...] = ()

    def apply_param(self, name: str, value: float) -> bool:
        """Apply a GF_* parameter; False if the name is not ours."""
        spec = FENCE_PARAMS.get(name)
        if spec is None:
            return False
        self.config = dataclasses.replace(self.config, **{spec[0]: float(value)})
        return True

    @property
    def enabled(self) -> bool:
        """A fence plan or a distance limit is set."""
        c = self.config
        return bool(self.store.items[FENCE]) or c.max_hor_dist_m > 0 or c.max_ver_dist_m > 0

    def areas(self) -> tuple[Area, ...]:
        """The stored fence plan as areas (rebuilt when the plan changes)."""
        if self.store.version[FENCE] != self._version:
            self._version = self.store.version[FENCE]
            self._areas = tuple(self._build())
        return self._areas

    def _build(self) -> list[Area]:
        out: list[Area] = []
        for run in fence_shapes(self.store.items[FENCE]):
            it = run[0]
            if it.command in POLYGON_COMMANDS:
                out.append(Area(it.command == m.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                                tuple(r.position_nwu_m(self.home)[:2] for r in run)))
            elif it.command in CIRCLE_COMMANDS:
                out.append(Area(it.command == m.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
                                centre=it.position_nwu_m(self.home)[:2], radius_m=it.param1))
        return out

    def violation(self, pos_m: Vec3) -> str | None:
        """Why ``pos_m`` (paper frame, z above home) is outside the fence; None if inside."""
        x, y, z = pos_m
        c = self.config
        if c.max_hor_dist_m > 0 and math.hypot(x, y) > c.max_hor_dist_m:
            return f"{math.hypot(x, y):.0f} m from home (max {c.max_hor_dist_m:g})"
        if c.max_ver_dist_m > 0 and z > c.max_ver_dist_m:
            return f"{z:.0f} m above home (max {c.max_ver_dist_m:g})"
        areas = self.areas()
        if not areas:  # no fence plan (the usual case: this runs every period)
            return None
        inclusions = [a for a in areas if a.inclusion]
        if inclusions and not any(a.contains(x, y) for a in inclusions):
            return "outside the inclusion area"
        if any(a.contains(x, y) for a in areas if not a.inclusion):
            return "inside an exclusion area"
        return None

    def check(self, pos_m: Vec3, flying: bool) -> tuple[int, str] | None:
        """(GF_ACTION, reason) when a breach begins (armed, in the air); else None."""
        why = self.violation(pos_m) if flying else None
        was, self.breached = self.breached, why is not None
        if why is None or was:
            return None
        self.breaches += 1
        return round(self.config.action), why
