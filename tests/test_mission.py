"""Mission files: schema, located errors, and the missions shipped in missions/."""

from __future__ import annotations

import itertools
import json
import pickle
import textwrap
from pathlib import Path

import pytest

from qfsitl.mission import Mission, MissionError, load_mission, parse_mission

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = sorted((ROOT / "missions").glob("*.yaml"))

# A small valid mission; line numbers below refer to this text (line 1 = "name: t").
GOOD = """\
name: t
duration_s: 20
reference:
  kind: steps
  start: {x: 0, y: 0, z: 1, psi_deg: 0}
  steps:
    - {t_s: 2, psi_deg: 60}
    - {t_s: 10, x: 1}
controller:
  rate_hz: 250
  position:
    natural_frequency_hz: 0.27
    damping: 0.86
vehicle:
  physics_rate_hz: 1000
  overrides:
    mass_kg: 0.55
"""


def write(tmp_path: Path, text: str, name: str = "bad.yaml") -> Path:
    """Write ``text`` (dedented) to ``tmp_path / name`` and return the path."""
    path = tmp_path / name
    path.write_text(textwrap.dedent(text), encoding="utf-8")
    return path


def error_of(path: Path) -> MissionError:
    """The MissionError raised by loading ``path`` (fails the test if none)."""
    with pytest.raises(MissionError) as info:
        load_mission(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{path}:")
    return info.value


def replaced(old: str, new: str) -> str:
    """GOOD with one exact substring replaced."""
    assert old in GOOD
    return GOOD.replace(old, new)


# --------------------------------------------------------------------------- shipped missions


@pytest.mark.parametrize("path", MISSIONS, ids=[p.name for p in MISSIONS])
def test_every_shipped_mission_loads(path: Path) -> None:
    mission = load_mission(path)
    assert mission.source_path == path
    assert mission.name
    assert mission.vehicle.start is not None
    assert mission.vehicle.start.z == pytest.approx(1.0)  # all start hovering at 1 m
    assert mission.reference.start.z == pytest.approx(1.0)
    assert mission.physics_steps_per_control >= 1
    assert path.read_text(encoding="utf-8").startswith("#")  # comment header


def test_expected_missions_are_there() -> None:
    names = {p.stem for p in MISSIONS}
    assert {
        "steps",
        "steps_no_yaw_compensation",
        "steps_small",
        "steps_large",
        "inertia_x3",
        "mass_low_pd",
        "mass_low_pid",
        "figure8",
    } <= names
    assert len({load_mission(p).name for p in MISSIONS}) == len(MISSIONS)


def _step_times(mission: Mission) -> list[float]:
    assert mission.reference.steps is not None
    return [s.t_s for s in mission.reference.steps]


@pytest.mark.parametrize(
    ("stem", "amplitude"), [("steps", 1.0), ("steps_small", 0.5), ("steps_large", 5.0)]
)
def test_step_missions_follow_the_design_rules(stem: str, amplitude: float) -> None:
    mission = load_mission(ROOT / "missions" / f"{stem}.yaml")
    steps = mission.reference.steps
    assert steps is not None
    times = _step_times(mission)
    # Fig. 3 missions have no z step down (a 5 m one asks for more than free fall)
    fig3 = stem != "steps"
    assert times == [2, 10, 18, 26, 34, 42] + ([] if fig3 else [50])
    assert all(b - a >= 8 for a, b in itertools.pairwise(times))
    assert mission.duration_s >= times[-1] + 8
    assert steps[0].psi_deg == 60 and steps[0].x is None  # yaw first, while hovering
    for step in steps[1:]:
        assert step.psi_deg is None  # horizontal steps at 60 deg
    tail = [] if fig3 else [None]
    assert [s.x for s in steps[1:]] == [amplitude, None, None, 0, None, *tail]
    assert [s.y for s in steps[1:]] == [None, amplitude, None, None, 0, *tail]
    assert [s.z for s in steps[1:]] == [None, None, 1 + amplitude, None, None] + (
        [] if fig3 else [1])
    assert mission.controller.yaw_compensation
    assert not any(vars(mission.controller.integral).values())


def test_figure_variants_differ_from_steps_only_where_intended() -> None:
    base = load_mission(ROOT / "missions" / "steps.yaml")
    no_comp = load_mission(ROOT / "missions" / "steps_no_yaw_compensation.yaml")
    inertia = load_mission(ROOT / "missions" / "inertia_x3.yaml")
    assert base.check.rms_fraction == 0.02 and base.check.max_fraction == 0.08
    assert not no_comp.controller.yaw_compensation
    assert no_comp.reference == base.reference
    assert inertia.reference == base.reference
    assert inertia.controller.estimates.inertia_scale == 3.0
    assert inertia.check.rms_fraction == 0.04
    ignore = {"controller", "name", "description", "check"}
    assert no_comp.model_dump(exclude=ignore) == base.model_dump(exclude=ignore)
    assert inertia.model_dump(exclude=ignore) == base.model_dump(exclude=ignore)


def test_mass_missions() -> None:
    pd = load_mission(ROOT / "missions" / "mass_low_pd.yaml")
    pid = load_mission(ROOT / "missions" / "mass_low_pid.yaml")
    for mission in (pd, pid):
        assert mission.duration_s == 40
        assert mission.controller.estimates.mass_scale == 0.8
        assert _step_times(mission) == [2]
        assert mission.reference.steps is not None
        assert mission.reference.steps[0].z == 2
    assert not pd.controller.integral.z and pid.controller.integral.z
    assert "z" not in pd.check.axes


def test_figure8() -> None:
    mission = load_mission(ROOT / "missions" / "figure8.yaml")
    wps = mission.reference.waypoints
    assert mission.reference.kind == "spline" and wps is not None
    assert mission.duration_s == wps[-1].t_s + 5
    first, last = wps[0], wps[-1]
    assert (first.x, first.y, first.z, first.psi_deg) == (last.x, last.y, last.z, last.psi_deg)
    assert max(w.x for w in wps) - min(w.x for w in wps) == pytest.approx(2.0, abs=0.1)
    assert {w.z for w in wps[3:-3]} == {2.0}
    assert len({w.psi_deg for w in wps}) > 3  # yaw changes along the path
    gaps = [b.t_s - a.t_s for a, b in itertools.pairwise(wps)]
    assert all(g == 2.5 for g in gaps)


# --------------------------------------------------------------------------- located errors


def test_good_mission_parses() -> None:
    mission = parse_mission(GOOD)
    assert mission.source_path is None
    assert mission.duration_s == 20.0 and isinstance(mission.duration_s, float)  # int ok
    assert mission.vehicle.overrides == {"mass_kg": 0.55}
    assert mission.controller.attitude.natural_frequency_hz == 4.24  # defaults
    assert mission.controller.estimates.inertia_scale_xyz == (1.0, 1.0, 1.0)
    assert mission.vehicle.start == mission.reference.start
    assert mission.physics_steps_per_control == 4
    assert mission.wind is None


def test_unknown_field(tmp_path: Path) -> None:
    path = write(tmp_path, replaced("    damping: 0.86", "    dampin: 0.86"))
    err = error_of(path)
    assert str(err).startswith(f"{path}:13: controller.position.dampin: unknown field")
    assert "did you mean 'damping'" in str(err)
    assert (err.source, err.line, err.field) == (str(path), 13, "controller.position.dampin")


def test_wrong_type(tmp_path: Path) -> None:
    path = write(tmp_path, replaced("damping: 0.86", "damping: high"))
    assert str(error_of(path)) == (
        f"{path}:13: controller.position.damping: Input should be a valid number, got 'high'"
    )


def test_bool_is_not_a_number(tmp_path: Path) -> None:
    path = write(tmp_path, replaced("{t_s: 10, x: 1}", "{t_s: 10, x: true}"))
    err = error_of(path)
    assert str(err) == f"{path}:8: reference.steps[1].x: Input should be a valid number, got True"


def test_string_number_in_list_item(tmp_path: Path) -> None:
    path = write(tmp_path, replaced("{t_s: 10, x: 1}", "{t_s: '10', x: 1}"))
    assert f"{path}:8: reference.steps[1].t_s: Input should be a valid number" in str(
        error_of(path)
    )


def test_missing_required_value(tmp_path: Path) -> None:
    path = write(tmp_path, replaced("  kind: steps\n", ""))
    # A missing field points at the mapping that lacks it: "reference:" on line 3.
    assert str(error_of(path)) == f"{path}:3: reference.kind: Field required"


def test_missing_top_level_value(tmp_path: Path) -> None:
    path = write(tmp_path, "# header\n\n" + replaced("duration_s: 20\n", ""))
    assert str(error_of(path)) == f"{path}:3: duration_s: Field required"


def test_bad_override_key(tmp_path: Path) -> None:
    path = write(tmp_path, GOOD + "    mas_kg: 0.5\n")
    err = error_of(path)
    assert str(err).startswith(f"{path}:18: vehicle.overrides.mas_kg: unknown vehicle parameter")
    assert "mass_kg" in str(err)


def test_physics_rate_not_a_multiple_of_control_rate(tmp_path: Path) -> None:
    path = write(tmp_path, replaced("physics_rate_hz: 1000", "physics_rate_hz: 900"))
    err = error_of(path)
    assert str(err).startswith(f"{path}:15: vehicle.physics_rate_hz: must be an integer multiple")
    path = write(tmp_path, replaced("physics_rate_hz: 1000", "physics_rate_hz: 125"))
    assert error_of(path).line == 15  # slower than the controller is not a multiple either
    path = write(tmp_path, replaced("rate_hz: 250\n", "rate_hz: 200\n"))
    assert load_mission(path).physics_steps_per_control == 5


def test_yaml_syntax_error_names_the_line(tmp_path: Path) -> None:
    path = write(tmp_path, replaced("duration_s: 20", "duration_s 20"))
    assert str(error_of(path)).startswith(f"{path}:2: YAML syntax error:")
    path = write(tmp_path, replaced("{t_s: 10, x: 1}", "{t_s: 10, x: 1"))
    assert error_of(path).line == 9
    path = write(tmp_path, replaced("    damping: 0.86", "\tdamping: 0.86"))
    assert error_of(path).line == 13


def test_duplicate_key(tmp_path: Path) -> None:
    path = write(tmp_path, replaced("  rate_hz: 250\n", "  rate_hz: 250\n  rate_hz: 500\n"))
    assert str(error_of(path)) == (
        f"{path}:11: controller.rate_hz: duplicate key (first given on line 10)"
    )


def test_steps_must_increase(tmp_path: Path) -> None:
    path = write(tmp_path, replaced("{t_s: 10, x: 1}", "{t_s: 2, x: 1}"))
    err = error_of(path)
    assert (err.line, err.field) == (8, "reference.steps[1].t_s")


def test_step_after_the_end_of_the_mission(tmp_path: Path) -> None:
    path = write(tmp_path, replaced("{t_s: 10, x: 1}", "{t_s: 500, x: 1}"))
    err = error_of(path)
    assert (err.line, err.field) == (8, "reference.steps[1].t_s")
    assert "500 s is after the end of the mission (duration_s 20 s)" in err.detail
    load_mission(write(tmp_path, replaced("{t_s: 10, x: 1}", "{t_s: 20, x: 1}"), "ok.yaml"))


def test_waypoint_after_the_end_of_the_mission(tmp_path: Path) -> None:
    text = replaced("""  kind: steps
  start: {x: 0, y: 0, z: 1, psi_deg: 0}
  steps:
    - {t_s: 2, psi_deg: 60}
    - {t_s: 10, x: 1}
""", """  kind: spline
  start: {x: 0, y: 0, z: 1, psi_deg: 0}
  waypoints:
    - {t_s: 0, x: 0, y: 0, z: 1, psi_deg: 0}
    - {t_s: 21, x: 1, y: 0, z: 1, psi_deg: 0}
""")
    err = error_of(write(tmp_path, text))
    assert (err.line, err.field) == (8, "reference.waypoints[1].t_s")


def test_empty_step(tmp_path: Path) -> None:
    path = write(tmp_path, replaced("{t_s: 10, x: 1}", "{t_s: 10}"))
    err = error_of(path)
    assert (err.line, err.field) == (8, "reference.steps[1]")
    assert "at least one of x, y, z, psi_deg" in err.detail


def test_steps_and_waypoints_must_match_kind(tmp_path: Path) -> None:
    path = write(tmp_path, replaced("kind: steps", "kind: spline"))
    err = error_of(path)
    assert (err.line, err.field) == (6, "reference.steps")
    waypoints = "  waypoints:\n    - {t_s: 0, x: 0, y: 0, z: 1, psi_deg: 0}\n"
    path = write(tmp_path, replaced("controller:\n", waypoints + "controller:\n"))
    err = error_of(path)
    assert (err.line, err.field) == (9, "reference.waypoints")
    text = replaced("kind: steps", "kind: min_jerk").replace(
        "  steps:\n    - {t_s: 2, psi_deg: 60}\n    - {t_s: 10, x: 1}\n", waypoints
    )
    err = error_of(write(tmp_path, text))
    assert (err.line, err.field) == (6, "reference.waypoints")
    assert "at least 2 waypoints" in err.detail
    text = text.replace(
        "  waypoints:\n", "  waypoints:\n    - {t_s: -1, x: 0, y: 0, z: 1, psi_deg: 0}\n"
    )
    err = error_of(write(tmp_path, text))
    assert (err.line, err.field) == (7, "reference.waypoints[0].t_s")


def test_inertia_scale_forms(tmp_path: Path) -> None:
    extra = "  estimates:\n    inertia_scale: {}\n"
    ok = load_mission(
        write(tmp_path, replaced("vehicle:\n", extra.format("[1, 2, 3]") + "vehicle:\n"))
    )
    assert ok.controller.estimates.inertia_scale_xyz == (1.0, 2.0, 3.0)
    err = error_of(write(tmp_path, replaced("vehicle:\n", extra.format("[1, 2]") + "vehicle:\n")))
    assert (err.line, err.field) == (15, "controller.estimates.inertia_scale")
    err = error_of(
        write(tmp_path, replaced("vehicle:\n", extra.format("[1, 0, 3]") + "vehicle:\n"))
    )
    assert err.field == "controller.estimates.inertia_scale[1]"


def test_exponent_floats_and_anchors() -> None:
    text = replaced("damping: 0.86", "damping: 8.6e-1") + "wind:\n  velocity_m_s: &v [1, 0, 0]\n"
    mission = parse_mission(text + "  gust_amplitude_m_s: *v\n")
    assert mission.controller.position.damping == 0.86
    assert mission.wind is not None and mission.wind.gust_amplitude_m_s == [1.0, 0.0, 0.0]


def test_parse_mission_names_its_source() -> None:
    with pytest.raises(MissionError, match=r"^<string>:2: duration_s: "):
        parse_mission(replaced("duration_s: 20", "duration_s: -1"))
    with pytest.raises(MissionError, match=r"^inline:1: "):
        parse_mission("- not a mapping\n", source="inline")
    with pytest.raises(MissionError, match=r"^inline:1: empty mission"):
        parse_mission("# nothing\n", source="inline")


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(MissionError, match="cannot read mission"):
        load_mission(tmp_path / "nope.yaml")


def test_mission_error_pickles() -> None:
    err = MissionError("m.yaml", 3, "a.b", "bad")
    copy = pickle.loads(pickle.dumps(err))
    assert str(copy) == str(err) == "m.yaml:3: a.b: bad"
    assert isinstance(copy, ValueError)


# --------------------------------------------------------------------------- params file


def test_params_file_resolves_relative_to_the_mission_file(tmp_path: Path) -> None:
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "heavy.yaml").write_text("mass_kg: 0.7\n", encoding="utf-8")
    path = write(tmp_path / "sub", GOOD + "  params_file: heavy.yaml\n", name="m.yaml")
    mission = load_mission(path)
    assert mission.resolved_params_file() == tmp_path / "sub" / "heavy.yaml"
    assert parse_mission(GOOD).resolved_params_file() is None
    absolute = tmp_path / "sub" / "heavy.yaml"
    path = write(tmp_path, GOOD + f"  params_file: {absolute}\n", name="abs.yaml")
    assert load_mission(path).resolved_params_file() == absolute


def test_missing_or_bad_params_file_fails_at_load(tmp_path: Path) -> None:
    path = write(tmp_path, GOOD + "  params_file: nope.yaml\n")
    err = error_of(path)
    assert (err.line, err.field) == (18, "vehicle.params_file")
    assert "No such file" in err.detail
    (tmp_path / "p.yaml").write_text("mass: 0.7\n", encoding="utf-8")
    err = error_of(write(tmp_path, GOOD + "  params_file: p.yaml\n"))
    assert (err.line, err.field) == (18, "vehicle.params_file")
    assert "unknown vehicle parameter 'mass'" in err.detail


# --------------------------------------------------------------------------- schema


def test_json_schema() -> None:
    schema = Mission.model_json_schema()
    assert set(schema["required"]) == {"name", "duration_s", "reference"}
    assert "source_path" not in schema["properties"]
    json.dumps(schema)
