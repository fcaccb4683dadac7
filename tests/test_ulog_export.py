"""``qfsitl export --ulog``: a recorded lockstep flight as PX4 ULog, read back with pyulog
(PX4's own ULog library)."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
from pyulog import ULog

from qfsitl.analysis.timeseries import read_csv
from qfsitl.runtime import flightstacks
from qfsitl.telemetry import px4_msgs
from qfsitl.telemetry.recorder import read_recording
from tests.sitl import MISSIONS, NO_PLOTS, qfsitl
from tests.telemetry_flight import Flight, fly

#: tier (see pyproject.toml): a recorded flight of real processes, exported
pytestmark = pytest.mark.sitl

#: float32 of ULog against the CSV's 9 significant digits, positions of a few metres
FLOAT32_TOL_M = 1e-5


@pytest.fixture(scope="module")
def flight(tmp_path_factory) -> Flight:
    return fly(tmp_path_factory.mktemp("ulog"))


def export(src: Path | str, out: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(qfsitl("export", str(src), "--ulog", str(out), *extra),
                          capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def ulog(flight) -> ULog:
    out = flight.tmp / "flight.ulg"
    done = export(flight.mcap, out)
    assert done.returncode == 0, done.stderr
    assert "incomplete" not in done.stdout + done.stderr
    return ULog(str(out))


def mission_start_us(flight: Flight) -> int:
    events = read_recording(str(flight.mcap), flight.name)["events"]
    return round(next(e for e in events if e["kind"] == "mission_start")["t_sim_s"] * 1e6)


def test_vehicle_local_position_matches_the_runs_csv(flight, ulog):
    """pyulog reads the file; its vehicle_local_position (NED) is the CSV's true position
    (NWU, t from the mission's start) at every control period."""
    csv = read_csv(flight.out / "timeseries.csv")
    lp = ulog.get_dataset("vehicle_local_position").data
    t_us = np.round(csv["t"] * 1e6).astype(np.int64) + mission_start_us(flight)
    idx = np.searchsorted(lp["timestamp"], t_us)
    assert np.all(lp["timestamp"][idx] == t_us)  # a sample at every control period
    np.testing.assert_allclose(lp["x"][idx], csv["x"], atol=FLOAT32_TOL_M)
    np.testing.assert_allclose(lp["y"][idx], -csv["y"], atol=FLOAT32_TOL_M)
    np.testing.assert_allclose(lp["z"][idx], -csv["z"], atol=FLOAT32_TOL_M)
    np.testing.assert_allclose(lp["vz"][idx], -csv["vz"], atol=FLOAT32_TOL_M)
    np.testing.assert_allclose(lp["heading"][idx], -csv["psi"], atol=1e-5)
    assert len(csv["t"]) == 5000 and csv["z"].max() > 1.9  # the whole flight, step to 2 m
    att = ulog.get_dataset("vehicle_attitude").data
    q = np.column_stack([att[f"q[{i}]"][idx] for i in range(4)])
    yaw_ned = np.arctan2(2 * (q[:, 0] * q[:, 3] + q[:, 1] * q[:, 2]),
                         1 - 2 * (q[:, 2] ** 2 + q[:, 3] ** 2))
    np.testing.assert_allclose(np.angle(np.exp(1j * (yaw_ned + csv["psi"]))), 0, atol=1e-5)


def test_every_topic_has_pxs_fields_in_pxs_order(ulog):
    """Each topic's format is its PX4 .msg definition, fields in the order PX4's logger writes
    them (timestamp first, then by type size), with data; parameters and events are there."""
    names = {d.name for d in ulog.data_list}
    assert names == set(px4_msgs.TOPIC_MESSAGES)
    for d in ulog.data_list:
        fields = [f.field_name for f in d.field_data]
        expected = []
        for f in px4_msgs.ulog_fields(px4_msgs.TOPIC_MESSAGES[d.name]):
            expected += ([f.name] if f.length is None
                         else [f"{f.name}[{i}]" for i in range(f.length)])
        assert fields == expected, d.name
        assert fields[0] == "timestamp" and len(d.data["timestamp"]) > 0, d.name
        assert np.all(np.diff(d.data["timestamp"].astype(np.int64)) >= 0), d.name
    assert ulog.initial_parameters["SIM_MASS"] == pytest.approx(0.5)
    assert ulog.initial_parameters["SIM_ARM_L"] == pytest.approx(0.25)
    texts = [m.message for m in ulog.logged_messages]
    assert any("[mission_start] fig2-steps-short" in t for t in texts), texts
    status = ulog.get_dataset("vehicle_status").data
    assert px4_msgs.NAVIGATION_STATE_OFFBOARD in status["nav_state"]
    assert px4_msgs.ARMING_STATE_ARMED in status["arming_state"]
    sp = ulog.get_dataset("vehicle_local_position_setpoint").data
    assert sp["z"].min() == pytest.approx(-2.0, abs=1e-6)  # the reference's 2 m, NED


def test_a_recording_cut_short_exports_what_it_holds_and_says_so(flight, tmp_path):
    data = flight.mcap.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    done = export(cut, tmp_path / "cut.ulg")
    assert done.returncode == 0, done.stderr
    assert "incomplete" in done.stderr and "exported what it holds" in done.stderr
    n_full = len(read_recording(str(flight.mcap), flight.name)["state"])
    n_cut = len(ULog(str(tmp_path / "cut.ulg")).get_dataset("vehicle_local_position")
                .data["timestamp"])
    assert 0 < n_cut < n_full


def test_a_runs_output_folder_exports_its_recording(flight, tmp_path):
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "flight.mcap").write_bytes(flight.mcap.read_bytes())
    done = export(folder, tmp_path / "run.ulg")
    assert done.returncode == 0, done.stderr
    assert ULog(str(tmp_path / "run.ulg")).get_dataset("vehicle_attitude")
    empty = tmp_path / "empty"
    empty.mkdir()
    done = export(empty, tmp_path / "none.ulg")
    assert done.returncode == 2 and "one recording (*.mcap) expected" in done.stderr


def test_exported_topics_carry_the_fields_of_px4s_own_log(tmp_path):
    """A bridged PX4 SITL flight: PX4's logger writes its ULog, ``qfsitl export`` the
    recording of the same flight; every exported topic has the fields (names and types) of
    the same topic in PX4's log."""
    reason = flightstacks.missing("px4")
    if reason:
        pytest.skip(f"no PX4 SITL build to compare against: {reason}")
    out = tmp_path / "px4run"
    mcap = tmp_path / "px4.mcap"
    run = subprocess.run(qfsitl("run", "--stack", "px4", "--mission",
                                str(MISSIONS / "steps_short.yaml"), "--out", str(out),
                                *NO_PLOTS, "--record", str(mcap)),
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout + run.stderr
    px4_logs = sorted(out.glob("px4/**/*.ulg"))
    assert px4_logs, f"PX4 wrote no ULog under {out}/px4"
    done = export(mcap, tmp_path / "ours.ulg")
    assert done.returncode == 0, done.stderr
    ours = ULog(str(tmp_path / "ours.ulg"))
    theirs = ULog(str(px4_logs[-1]))
    compared = set(ours.message_formats) & set(theirs.message_formats)
    # PX4's default logger profile (logged_topics.cpp) logs every exported topic but the
    # ground truth ones (those only with a simulator of its own)
    assert {t for t in ours.message_formats if not t.endswith("_groundtruth")} <= compared
    for name in sorted(compared):
        fmt = ours.message_formats[name]
        mine = [(f[0], f[2]) for f in fmt.fields if not f[2].startswith("_padding")]
        px4 = [(f[0], f[2]) for f in theirs.message_formats[name].fields
               if not f[2].startswith("_padding")]
        assert mine == px4, name


def test_bad_inputs_are_one_line_and_exit_2(tmp_path):
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"not a recording at all")
    bad_params = tmp_path / "bad.yaml"
    bad_params.write_text("mass_kg: [1\n")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    for args, named in (((garbage, tmp_path / "a.ulg"), garbage),
                        ((empty, tmp_path / "b.ulg"), empty),
                        ((tmp_path / "missing.mcap", tmp_path / "c.ulg"), "missing.mcap")):
        done = export(*args)
        assert done.returncode == 2, done.stderr
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ") and str(named) in lines[0]
    done = export(garbage, tmp_path / "d.ulg", "--params", str(bad_params))
    assert done.returncode == 2 and str(bad_params) in done.stderr
