"""QGroundControl .plan files for ``qfsitl vehicle --plan`` (the autopilot's waypoint plans,
not qfsitl's mission YAML files): loading, the errors that name file/line/field, and the
shipped example flown in process to its end (RTL to the nearest rally point)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.frames import DEFAULT_HOME, geodetic_to_nwu
from qfsitl.mavlink.px4_modes import AutoSubMode, MainMode
from sim_vehicle.flightstack.qgc_plan import PlanFileError, load_plan
from tests.flight_tolerances import GOTO_TOL_M
from tests.sitl import free_instance, one_line_error
from tests.test_mission_flight import closest, pass_tol_m
from tests.test_navigator import Flight, command_long

M = mavlink
EXAMPLE = Path(__file__).resolve().parents[1] / "missions" / "plans" / "square.plan"


def nwu(lat: float, lon: float, alt: float) -> tuple[float, float, float]:
    x, y, _ = geodetic_to_nwu(lat, lon, DEFAULT_HOME.alt_amsl_m, DEFAULT_HOME)
    return (x, y, alt)


def test_example_loads_mission_fence_and_rally() -> None:
    plans = load_plan(EXAMPLE, DEFAULT_HOME)
    assert [i.command for i in plans[0]] == [22, 16, 16, 16, 20]
    assert [i.command for i in plans[1]] == [5001] * 4 and plans[1][0].param1 == 4.0
    assert [i.command for i in plans[2]] == [5100, 5100]
    assert math.isnan(plans[0][0].param4)  # null -> NaN


def broken(tmp_path: Path, edit) -> Path:
    doc = json.loads(EXAMPLE.read_text())
    edit(doc)
    path = tmp_path / "bad.plan"
    path.write_text(json.dumps(doc, indent=4))
    return path


def line_of(path: Path, needle: str, nth: int = 0) -> int:
    lines = [k + 1 for k, text in enumerate(path.read_text().splitlines()) if needle in text]
    return lines[nth]


def test_bad_latitude_names_file_line_and_field(tmp_path: Path) -> None:
    def edit(doc):
        doc["mission"]["items"][2]["params"][4] = 95.0
    path = broken(tmp_path, edit)
    with pytest.raises(PlanFileError) as err:
        load_plan(path, DEFAULT_HOME)
    msg = str(err.value)
    line = line_of(path, '"params"', 2)
    assert msg.startswith(f"{path}:{line}: mission.items[2].params:"), msg
    assert "latitude 95.0 invalid" in msg


@pytest.mark.parametrize(("edit", "field", "why"), [
    (lambda d: d["mission"]["items"][1].update(command=31999), "mission.items[1].params",
     "command 31999 not supported"),
    (lambda d: d["mission"]["items"][1].update(type="ComplexItem"), "mission.items[1].type",
     "ComplexItem not supported"),
    (lambda d: d["mission"]["items"][0].pop("frame"), "mission.items[0].frame", "missing"),
    (lambda d: d["mission"]["items"][0].update(params=[0, 0]), "mission.items[0].params",
     "expected 7 params"),
    (lambda d: d["geoFence"]["polygons"][0].update(polygon=[[47.4, 8.5]]),
     "geoFence.polygons[0].polygon", "3 vertices"),
    (lambda d: d["rallyPoints"]["points"][0].__setitem__(2, "high"),
     "rallyPoints.points[0][2]", "expected a number or null"),
    (lambda d: d.update(fileType="Mission"), "fileType", "not a QGroundControl plan"),
])
def test_bad_fields_are_named(tmp_path: Path, edit, field: str, why: str) -> None:
    with pytest.raises(PlanFileError) as err:
        load_plan(broken(tmp_path, edit), DEFAULT_HOME)
    msg = str(err.value)
    assert f": {field}: " in msg and why in msg and ".plan:" in msg, msg


def test_json_syntax_error_has_its_line(tmp_path: Path) -> None:
    path = tmp_path / "bad.plan"
    path.write_text('{\n  "fileType": "Plan",\n  "mission": {,\n}\n')
    with pytest.raises(PlanFileError, match=r"bad\.plan:3: JSON syntax error"):
        load_plan(path, DEFAULT_HOME)


def test_vehicle_refuses_a_bad_plan_with_one_line(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    path = broken(tmp_path, lambda d: d["mission"]["items"][3]["params"].__setitem__(6, 5000))
    text = one_line_error(capsys, "vehicle", "--instance", str(free_instance()),
                          "--no-telemetry", "--plan", str(path))
    assert "bad.plan:" in text and "mission.items[3].params" in text and "altitude" in text


def test_example_flies_to_its_end_and_returns_to_the_nearest_rally_point() -> None:
    plans = load_plan(EXAMPLE, DEFAULT_HOME)
    f = Flight()
    f.stack.missions.load(plans)
    assert f.stack.params.set("RTL_RETURN_ALT", 8.0)
    assert f.send(command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)).result == 0
    assert f.send(command_long(M.MAV_CMD_DO_SET_MODE, 1.0, MainMode.AUTO,
                               AutoSubMode.MISSION)).result == 0
    rows = f.run(70.0)
    tol = pass_tol_m(f)
    for it in plans[0][:4]:
        wp = nwu(it.x, it.y, it.z)
        assert closest(rows, wp) <= tol, (wp, closest(rows, wp))
    assert f.stack.fence.breaches == 0  # the square stays inside the inclusion fence
    rally = nwu(plans[2][0].x, plans[2][0].y, 0.0)  # (5 m N, 25 m E): nearer than home
    final = rows[-1][1]
    assert not f.stack.commander.armed
    assert math.hypot(final[0] - rally[0], final[1] - rally[1]) <= GOTO_TOL_M, final
    assert "RTL: returning to rally point" in f.texts
