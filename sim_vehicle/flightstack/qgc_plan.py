"""QGroundControl ``.plan`` files: the vehicle's waypoint plans (mission, geofence, rally)
loaded at start (``qfsitl vehicle --plan FILE.plan``). Not qfsitl's mission YAML files.

The format is QGroundControl's (JSON; ``fileType`` "Plan"): ``mission.items`` of
``SimpleItem`` (``command``, ``frame``, ``params`` [7, null = NaN], ``autoContinue``,
``doJumpId``), ``geoFence.polygons`` ({``inclusion``, ``polygon`` [[lat, lon], ...]}) and
``geoFence.circles`` ({``inclusion``, ``circle`` {``center`` [lat, lon], ``radius``}}),
``rallyPoints.points`` ([[lat, lon, alt above home], ...]). A DO_JUMP's param1 is the
target's ``doJumpId`` in the file, its seq on the wire (QGroundControl converts it so on
upload; so does this loader). ``ComplexItem`` (survey, corridor scan) is refused;
``plannedHomePosition`` is not read (home is the vehicle's, ``--home``). Every item
goes through the same feasibility checks as an upload (``plan_items.check_item``).

A bad file is a ``PlanFileError`` naming file, line and field ("square.plan:14: mission.
items[2].params[4]: latitude 95.0 invalid"); nothing else is raised.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import yaml
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.frames import Home
from sim_vehicle.flightstack.plan_items import (
    CAPACITY,
    FENCE,
    MISSION,
    RALLY,
    PlanItem,
    check_item,
    check_plan,
)

m = mavlink
Plans = dict[int, tuple[PlanItem, ...]]
_TYPE_NAMES = {MISSION: "mission.items", FENCE: "geoFence", RALLY: "rallyPoints.points"}


class PlanFileError(ValueError):
    """A .plan file that cannot be loaded: file, line, field and why."""


class _Lines:
    """Line numbers of the JSON values by path, from PyYAML's node marks (JSON is YAML)."""

    def __init__(self, text: str) -> None:
        self.lines: dict[tuple[Any, ...], int] = {}
        try:
            node = yaml.compose(text)
            if node is not None:  # None: no document (an empty file)
                self._walk(node, ())
        except yaml.YAMLError:
            pass  # valid JSON PyYAML cannot read (tabs): lines unknown

    def _walk(self, node: yaml.Node, path: tuple[Any, ...]) -> None:
        self.lines[path] = node.start_mark.line + 1
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                self._walk(v, (*path, k.value))
        elif isinstance(node, yaml.SequenceNode):
            for i, v in enumerate(node.value):
                self._walk(v, (*path, i))

    def of(self, path: tuple[Any, ...]) -> int | None:
        while path and path not in self.lines:
            path = path[:-1]
        return self.lines.get(path)


def _field(path: tuple[Any, ...]) -> str:
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


class _Reader:
    def __init__(self, path: Path, text: str, home: Home) -> None:
        self.path, self.home = path, home
        self.lines = _Lines(text)

    def error(self, where: tuple[Any, ...], why: str) -> PlanFileError:
        line = self.lines.of(where)
        at = f"{self.path}:{line}" if line is not None else str(self.path)
        return PlanFileError(f"{at}: {_field(where) or 'file'}: {why}")

    def get(self, obj: Any, key: str | int, where: tuple[Any, ...], kind: type | tuple,
            default: Any = ...) -> Any:
        here = (*where, key)
        try:
            value = obj[key]
        except (KeyError, IndexError, TypeError):
            if default is not ...:
                return default
            raise self.error(here, "missing") from None
        if isinstance(value, bool) and kind is not bool:
            raise self.error(here, f"expected {_kind(kind)}, got {value!r}")
        if not isinstance(value, kind):
            raise self.error(here, f"expected {_kind(kind)}, got {type(value).__name__}")
        return value

    def number(self, obj: Any, key: str | int, where: tuple[Any, ...]) -> float:
        value = self.get(obj, key, where, (int, float, type(None)))
        return math.nan if value is None else float(value)

    def check(self, item: PlanItem, mission_type: int, where: tuple[Any, ...]) -> None:
        refusal = check_item(item, mission_type, self.home)
        if refusal is not None:
            raise self.error(where, refusal[1])


def _kind(kind: type | tuple) -> str:
    names = {dict: "an object", list: "a list", str: "a string", bool: "true/false",
             int: "a number", float: "a number", type(None): "null"}
    kinds = kind if isinstance(kind, tuple) else (kind,)
    return " or ".join(dict.fromkeys(names[k] for k in kinds))


def load_plan(path: str | Path, home: Home) -> Plans:
    """The plans of a QGroundControl .plan file, by MAV_MISSION_TYPE; PlanFileError if bad."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise PlanFileError(f"{path}: cannot read: {exc}") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PlanFileError(f"{path}:{exc.lineno}: JSON syntax error: {exc.msg}") from None
    r = _Reader(path, text, home)
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise r.error(("fileType",), 'not a QGroundControl plan (fileType "Plan")')
    plans = {MISSION: _mission(r, doc), FENCE: _fence(r, doc), RALLY: _rally(r, doc)}
    for t, items in plans.items():
        if len(items) > CAPACITY[t]:
            raise r.error((_TYPE_NAMES[t],), f"{len(items)} items, capacity {CAPACITY[t]}")
        refusal = check_plan(items, t)
        if refusal is not None:
            raise r.error((_TYPE_NAMES[t],), refusal[1])
    return plans


def _mission(r: _Reader, doc: dict) -> tuple[PlanItem, ...]:
    mission = r.get(doc, "mission", (), dict, {})
    raw = r.get(mission, "items", ("mission",), list, [])
    where0 = ("mission", "items")
    jump_ids: dict[int, int] = {}
    parsed: list[tuple[PlanItem, tuple[Any, ...]]] = []
    for k, obj in enumerate(raw):
        where = (*where0, k)
        if not isinstance(obj, dict):
            raise r.error(where, "expected an object")
        kind = r.get(obj, "type", where, str)
        if kind != "SimpleItem":
            raise r.error((*where, "type"), f"{kind} not supported (only SimpleItem)")
        params = r.get(obj, "params", where, list)
        if len(params) != 7:
            raise r.error((*where, "params"), f"expected 7 params, got {len(params)}")
        p = [r.number(params, i, (*where, "params")) for i in range(7)]
        jid = r.get(obj, "doJumpId", where, int, None)
        if jid is not None:
            jump_ids[jid] = k
        item = PlanItem(k, r.get(obj, "frame", where, int), r.get(obj, "command", where, int),
                        int(k == 0), int(r.get(obj, "autoContinue", where, bool, True)),
                        p[0], p[1], p[2], p[3], p[4], p[5], p[6], MISSION)
        parsed.append((item, where))
    out: list[PlanItem] = []
    for item, where in parsed:
        if item.command == m.MAV_CMD_DO_JUMP:
            target = jump_ids.get(round(item.param1)) if math.isfinite(item.param1) else None
            if target is None:
                raise r.error((*where, "params", 0), f"no item has doJumpId {item.param1:g}")
            item = PlanItem(item.seq, item.frame, item.command, item.current,
                            item.autocontinue, float(target), item.param2, item.param3,
                            item.param4, item.x, item.y, item.z, MISSION)
        r.check(item, MISSION, (*where, "params"))
        out.append(item)
    return tuple(out)


def _point(r: _Reader, pt: Any, where: tuple[Any, ...], n: int) -> list[float]:
    if not isinstance(pt, list) or len(pt) != n:
        raise r.error(where, f"expected [{', '.join(['lat', 'lon', 'alt'][:n])}]")
    return [r.number(pt, i, where) for i in range(n)]


def _fence(r: _Reader, doc: dict) -> tuple[PlanItem, ...]:
    fence = r.get(doc, "geoFence", (), dict, {})
    out: list[PlanItem] = []
    rel = m.MAV_FRAME_GLOBAL_RELATIVE_ALT
    for k, poly in enumerate(r.get(fence, "polygons", ("geoFence",), list, [])):
        where = ("geoFence", "polygons", k)
        incl = r.get(poly, "inclusion", where, bool, True)
        cmd = (m.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION if incl
               else m.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION)
        vertices = r.get(poly, "polygon", where, list)
        if len(vertices) < 3:
            raise r.error((*where, "polygon"), "a polygon needs 3 vertices")
        for j, v in enumerate(vertices):
            lat, lon = _point(r, v, (*where, "polygon", j), 2)
            item = PlanItem(len(out), rel, cmd, 0, 1, float(len(vertices)), 0.0, 0.0, 0.0,
                            lat, lon, 0.0, FENCE)
            r.check(item, FENCE, (*where, "polygon", j))
            out.append(item)
    for k, circ in enumerate(r.get(fence, "circles", ("geoFence",), list, [])):
        where = ("geoFence", "circles", k)
        incl = r.get(circ, "inclusion", where, bool, True)
        cmd = (m.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION if incl
               else m.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION)
        c = r.get(circ, "circle", where, dict)
        lat, lon = _point(r, r.get(c, "center", (*where, "circle"), list),
                          (*where, "circle", "center"), 2)
        radius = r.number(c, "radius", (*where, "circle"))
        item = PlanItem(len(out), rel, cmd, 0, 1, radius, 0.0, 0.0, 0.0, lat, lon, 0.0, FENCE)
        r.check(item, FENCE, (*where, "circle"))
        out.append(item)
    return tuple(out)


def _rally(r: _Reader, doc: dict) -> tuple[PlanItem, ...]:
    rally = r.get(doc, "rallyPoints", (), dict, {})
    out: list[PlanItem] = []
    for k, pt in enumerate(r.get(rally, "points", ("rallyPoints",), list, [])):
        where = ("rallyPoints", "points", k)
        lat, lon, alt = _point(r, pt, where, 3)
        item = PlanItem(k, m.MAV_FRAME_GLOBAL_RELATIVE_ALT, m.MAV_CMD_NAV_RALLY_POINT, 0, 1,
                        0.0, 0.0, 0.0, 0.0, lat, lon, alt, RALLY)
        r.check(item, RALLY, where)
        out.append(item)
    return tuple(out)
