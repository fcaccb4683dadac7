"""The autopilot's waypoint plans (mission, geofence, rally): items and their feasibility.

These are the vehicle's *plans* as a ground station uploads them with the MAVLink mission
protocol (``missions.py``), not qfsitl's mission YAML files (``qfsitl/mission``).

A ``PlanItem`` is one stored item, normalised from MISSION_ITEM_INT (x/y degE7) or the legacy
MISSION_ITEM (x/y float degrees): for the global frames ``x``/``y`` are latitude/longitude
[deg] and ``z`` the altitude [m] (AMSL for GLOBAL, above home for GLOBAL_RELATIVE_ALT); for
MAV_FRAME_MISSION they are the raw params 5-7. ``check_item`` / ``check_plan`` are the
feasibility checks done at upload (PX4: ``parse_mavlink_mission_item`` answers
MAV_MISSION_UNSUPPORTED for an unknown command, MAV_MISSION_UNSUPPORTED_FRAME for an unknown
frame, and its feasibility checker refuses what cannot be flown): the answer is the
MAV_MISSION_RESULT and a reason naming the item's seq (MISSION_ACK has no seq field, so the
seq goes out in a STATUSTEXT).
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.frames import Home, geodetic_to_nwu
from qfsitl.mavlink.message import MAVLinkMessage

m = mavlink

MISSION = m.MAV_MISSION_TYPE_MISSION
FENCE = m.MAV_MISSION_TYPE_FENCE
RALLY = m.MAV_MISSION_TYPE_RALLY
PLAN_TYPES = (MISSION, FENCE, RALLY)

#: Items each plan type stores (ours; PX4's dataman holds a few hundred mission items, 64
#: fence points and 8 rally points on its default boards).
CAPACITY: dict[int, int] = {MISSION: 500, FENCE: 64, RALLY: 8}

#: From home: farther items and go-to targets are refused (the local frame is flat)
MAX_DISTANCE_M = 10_000.0
#: Above home: higher items and go-to targets are refused
MAX_ALTITUDE_M = 1_000.0
#: MPC_XY_VEL_MAX: DO_CHANGE_SPEED above this is refused; a reposition's param1 above it takes
#: the cruise speed (``navigator``), MPC_XY_CRUISE's upper bound
MAX_SPEED_M_S = 12.0
FLOAT32_MAX = float(struct.unpack("<f", b"\xff\xff\x7f\x7f")[0])  # params and z on the wire

GLOBAL_FRAMES = frozenset({m.MAV_FRAME_GLOBAL, m.MAV_FRAME_GLOBAL_INT})
RELATIVE_FRAMES = frozenset({m.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                             m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
INT_FRAMES = frozenset({m.MAV_FRAME_GLOBAL_INT, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
POSITION_FRAMES = GLOBAL_FRAMES | RELATIVE_FRAMES

#: Mission commands the navigator flies: those with a position, those without.
NAV_POSITION_COMMANDS = frozenset({m.MAV_CMD_NAV_WAYPOINT, m.MAV_CMD_NAV_TAKEOFF,
                                   m.MAV_CMD_NAV_LAND, m.MAV_CMD_NAV_LOITER_TIME,
                                   m.MAV_CMD_NAV_LOITER_UNLIM})
COMMAND_ONLY = frozenset({m.MAV_CMD_NAV_RETURN_TO_LAUNCH, m.MAV_CMD_NAV_DELAY,
                          m.MAV_CMD_DO_CHANGE_SPEED, m.MAV_CMD_DO_JUMP})
POLYGON_COMMANDS = frozenset({m.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                              m.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION})
CIRCLE_COMMANDS = frozenset({m.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
                             m.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION})
ACCEPTED_COMMANDS: dict[int, frozenset[int]] = {
    MISSION: NAV_POSITION_COMMANDS | COMMAND_ONLY,
    FENCE: POLYGON_COMMANDS | CIRCLE_COMMANDS,
    RALLY: frozenset({m.MAV_CMD_NAV_RALLY_POINT}),
}

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class PlanItem:
    """One stored item (see the module docstring for x/y/z)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: float
    y: float
    z: float
    mission_type: int = MISSION

    @classmethod
    def from_message(cls, msg: MAVLinkMessage) -> PlanItem:
        """From MISSION_ITEM_INT or MISSION_ITEM (fields as decoded)."""
        x, y = float(msg.x), float(msg.y)
        if msg.get_type() == "MISSION_ITEM_INT" and int(msg.frame) in POSITION_FRAMES:
            x, y = x * 1e-7, y * 1e-7
        return cls(int(msg.seq), int(msg.frame), int(msg.command), int(msg.current),
                   int(msg.autocontinue), float(msg.param1), float(msg.param2),
                   float(msg.param3), float(msg.param4), x, y, float(msg.z),
                   int(getattr(msg, "mission_type", MISSION)))

    def message(self, target: tuple[int, int], as_int: bool, current_seq: int
                ) -> MAVLinkMessage:
        """MISSION_ITEM_INT (``as_int``) or MISSION_ITEM for a download."""
        frame, x, y = self.frame, self.x, self.y
        cur = int(self.seq == current_seq and self.mission_type == MISSION)
        args = (self.seq, frame, self.command, cur, self.autocontinue, self.param1,
                self.param2, self.param3, self.param4)
        if as_int:
            if frame in POSITION_FRAMES:
                xi, yi = round(x * 1e7), round(y * 1e7)
            else:
                xi, yi = _i32(x), _i32(y)
            return m.MAVLink_mission_item_int_message(*target, *args, xi, yi, self.z,
                                                      self.mission_type)
        return m.MAVLink_mission_item_message(*target, *args, x, y, self.z, self.mission_type)

    def alt_above_home_m(self, home: Home) -> float:
        """The altitude [m] above home (global frames)."""
        return self.z - home.alt_amsl_m if self.frame in GLOBAL_FRAMES else self.z

    def has_position(self) -> bool:
        """A position item whose lat/lon is given (0/0 or NaN: "where the vehicle is")."""
        return (self.frame in POSITION_FRAMES and math.isfinite(self.x)
                and math.isfinite(self.y) and not (self.x == 0.0 and self.y == 0.0))

    def position_nwu_m(self, home: Home) -> Vec3:
        """The item's position in the paper frame (z above home)."""
        px, py, _ = geodetic_to_nwu(self.x, self.y, home.alt_amsl_m, home)
        return (px, py, self.alt_above_home_m(home))


def _i32(v: float) -> int:
    if not math.isfinite(v):
        return 0
    return max(-(2**31), min(2**31 - 1, round(v)))


def plan_crc(items: Sequence[PlanItem]) -> int:
    """The plan's id (PX4: a CRC32 over the items' fields), 0 for an empty plan."""
    crc = 0
    for it in items:
        crc = zlib.crc32(struct.pack("<HHBffffddf", it.seq, it.command, it.frame,
                                     it.param1, it.param2, it.param3, it.param4,
                                     it.x, it.y, it.z), crc)
    return crc


Refusal = tuple[int, str]  # (MAV_MISSION_RESULT, reason)


def check_item(item: PlanItem, mission_type: int, home: Home) -> Refusal | None:
    """None if the navigator can take ``item`` into a plan of ``mission_type``."""
    seq, cmd = item.seq, item.command
    if cmd not in ACCEPTED_COMMANDS.get(mission_type, frozenset()):
        return m.MAV_MISSION_UNSUPPORTED, f"item {seq}: command {cmd} not supported"
    wire = _check_wire(item)
    if wire is not None:
        return wire
    if cmd in COMMAND_ONLY:
        return _check_command_only(item)
    if item.frame not in POSITION_FRAMES:
        return m.MAV_MISSION_UNSUPPORTED_FRAME, f"item {seq}: frame {item.frame} not supported"
    params = (item.param1, item.param2, item.param3, item.param4)
    if any(math.isinf(p) for p in params):
        return m.MAV_MISSION_INVALID_PARAM1, f"item {seq}: infinite parameter"
    if not (math.isfinite(item.x) and -90.0 <= item.x <= 90.0):
        return m.MAV_MISSION_INVALID_PARAM5_X, f"item {seq}: latitude {item.x} invalid"
    if not (math.isfinite(item.y) and -180.0 <= item.y <= 180.0):
        return m.MAV_MISSION_INVALID_PARAM6_Y, f"item {seq}: longitude {item.y} invalid"
    if item.has_position():
        px, py, _ = item.position_nwu_m(home)
        if math.hypot(px, py) > MAX_DISTANCE_M:
            return m.MAV_MISSION_INVALID_PARAM5_X, f"item {seq}: farther than 10 km from home"
    alt = item.alt_above_home_m(home)
    needs_alt = mission_type == MISSION and cmd != m.MAV_CMD_NAV_LAND
    if needs_alt and not (math.isfinite(alt) and 0.0 <= alt <= MAX_ALTITUDE_M):
        return m.MAV_MISSION_INVALID_PARAM7, f"item {seq}: altitude {item.z} out of range"
    if not needs_alt and not math.isfinite(item.z):
        return m.MAV_MISSION_INVALID_PARAM7, f"item {seq}: altitude {item.z} invalid"
    return _check_params(item)

def _check_wire(item: PlanItem) -> Refusal | None:
    """What does not fit MISSION_ITEM(_INT)'s fields (a .plan file's numbers can be any
    size): frame uint8, params 1-4 and z float32, x/y of a frame without a position float32
    (MISSION_ITEM); a stored item must go back out in a download."""
    seq = item.seq
    if not 0 <= item.frame <= 255:
        return m.MAV_MISSION_UNSUPPORTED_FRAME, f"item {seq}: frame {item.frame} not supported"
    values = (item.param1, item.param2, item.param3, item.param4, item.x, item.y, item.z)
    codes = (m.MAV_MISSION_INVALID_PARAM1, m.MAV_MISSION_INVALID_PARAM2,
             m.MAV_MISSION_INVALID_PARAM3, m.MAV_MISSION_INVALID_PARAM4,
             m.MAV_MISSION_INVALID_PARAM5_X, m.MAV_MISSION_INVALID_PARAM6_Y,
             m.MAV_MISSION_INVALID_PARAM7)
    for k, (value, code) in enumerate(zip(values, codes, strict=True)):
        if math.isfinite(value) and abs(value) > FLOAT32_MAX:
            return code, f"item {seq}: param{k + 1} {value:g} beyond float32"
    return None


def _check_params(item: PlanItem) -> Refusal | None:
    seq, cmd, p1, p2 = item.seq, item.command, item.param1, item.param2
    if cmd in (m.MAV_CMD_NAV_WAYPOINT, m.MAV_CMD_NAV_LOITER_TIME) and not (
            math.isnan(p1) or 0.0 <= p1 <= 3600.0):
        return m.MAV_MISSION_INVALID_PARAM1, f"item {seq}: hold time {p1} s invalid"
    if cmd == m.MAV_CMD_NAV_WAYPOINT and not (math.isnan(p2) or 0.0 <= p2 <= 1000.0):
        return m.MAV_MISSION_INVALID_PARAM2, f"item {seq}: acceptance radius {p2} m invalid"
    if cmd in POLYGON_COMMANDS and not (math.isfinite(p1) and round(p1) >= 3):
        return m.MAV_MISSION_INVALID_PARAM1, f"item {seq}: a polygon needs 3 vertices"
    if cmd in CIRCLE_COMMANDS and not (math.isfinite(p1) and 0.0 < p1 <= MAX_DISTANCE_M):
        return m.MAV_MISSION_INVALID_PARAM1, f"item {seq}: circle radius {p1} m invalid"
    return None


def _check_command_only(item: PlanItem) -> Refusal | None:
    seq, cmd, p1, p2 = item.seq, item.command, item.param1, item.param2
    if cmd == m.MAV_CMD_NAV_DELAY and not (math.isfinite(p1) and 0.0 <= p1 <= 3600.0):
        return m.MAV_MISSION_INVALID_PARAM1, f"item {seq}: delay {p1} s invalid"
    if cmd == m.MAV_CMD_DO_CHANGE_SPEED and not (
            math.isfinite(p2) and (p2 == -1.0 or 0.0 < p2 <= MAX_SPEED_M_S)):
        return m.MAV_MISSION_INVALID_PARAM2, f"item {seq}: speed {p2} m/s invalid"
    if cmd == m.MAV_CMD_DO_JUMP:
        if not (math.isfinite(p1) and p1 == int(p1) and 0 <= p1 != seq):
            return m.MAV_MISSION_INVALID_PARAM1, f"item {seq}: jump target {p1} invalid"
        if not (math.isfinite(p2) and p2 == int(p2) and -1 <= p2 <= 1000):
            return m.MAV_MISSION_INVALID_PARAM2, f"item {seq}: repeat count {p2} invalid"
    return None


def check_plan(items: Sequence[PlanItem], mission_type: int) -> Refusal | None:
    """Checks across items: a DO_JUMP's target is in the plan; a fence polygon's vertices
    come as one run of ``param1`` items of the same command (PX4's ``Geofence`` reads them
    so)."""
    if mission_type == MISSION:
        for it in items:
            if it.command == m.MAV_CMD_DO_JUMP and it.param1 >= len(items):
                return m.MAV_MISSION_INVALID_PARAM1, (
                    f"item {it.seq}: jump target {it.param1:g} not in the plan")
    if mission_type != FENCE:
        return None
    for run in fence_shapes(items):
        it = run[0]
        if it.command not in POLYGON_COMMANDS:
            continue
        n = round(it.param1)
        if len(run) < n or any(r.command != it.command or round(r.param1) != n for r in run):
            return m.MAV_MISSION_INVALID_PARAM1, (
                f"item {it.seq}: polygon of {n} vertices incomplete")
    return None


def fence_shapes(items: Sequence[PlanItem]) -> Iterator[Sequence[PlanItem]]:
    """A fence plan's shapes in order: a polygon as its run of ``param1`` vertex items (fewer
    where the plan ends first), any other item alone (a circle, or an item to skip)."""
    i = 0
    while i < len(items):
        n = round(items[i].param1) if items[i].command in POLYGON_COMMANDS else 1
        yield items[i:i + max(n, 1)]
        i += max(n, 1)
