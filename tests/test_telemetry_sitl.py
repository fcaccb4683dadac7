"""Telemetry of a real lockstep flight: recorded end to end, nothing lost, same metrics.

Vehicle, offboard and recorder are separate processes on explicit tcp/127.0.0.1 ports
(no scouting); each is stopped by its pid at the end.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess

import jsonschema_rs
import pytest

from qfsitl.analysis.metrics import compute_metrics
from qfsitl.analysis.recording import columns_from_recording
from qfsitl.runtime.ports import free_tcp_ports
from qfsitl.telemetry import topics
from qfsitl.telemetry.recorder import read_recording
from tests.sitl import (
    METRIC_KEYS,
    MISSIONS,
    NO_PLOTS,
    assert_same_metrics,
    free_instance,
    process,
    qfsitl,
    stop,
)

#: tier (see pyproject.toml): real processes publishing on zenoh
pytestmark = pytest.mark.sitl

# the recording carries the truth as float64 JSON, the offboard's log as float32 ODOMETRY
RECORDING_METRIC_TOLERANCE_M = 1e-5
#: how long the vehicle may take to end once stopped: its telemetry flushes for up to 5 s
#: (``AppTelemetry.close``) before it closes its session and prints what it published
#: (ci68: killed at 5 s beside a stalled subscriber, it had printed nothing)
VEHICLE_STOP_S = 30.0




def published(log_text: str, source: str) -> dict[str, int]:
    m = re.search(rf"^telemetry {source}: (.*)$", log_text, re.MULTILINE)
    assert m, f"no telemetry report from {source}:\n{log_text}"
    report = json.loads(m.group(1))
    assert sum(report["dropped"].values()) == 0, report
    return report["published"]


def fly_recorded(tmp_path, extra_subscriber: list[str] | None = None):
    """Recorder first, then vehicle and offboard; returns (counts, recording, out dir)."""
    n = free_instance()
    rec_port, veh_port, off_port, sub_port = free_tcp_ports(4)
    name = f"t{n}"
    mcap = tmp_path / "run.mcap"
    z = ["--name", name]
    vehicle_args = qfsitl("vehicle", "--instance", str(n), "--lockstep", "--mission",
                          str(MISSIONS / "steps.yaml"), *z, "--zenoh-listen", str(veh_port),
                          "--zenoh-connect", f"{rec_port},{off_port},{sub_port}")
    offboard_args = qfsitl("offboard", "--instance", str(n), "--mission",
                           str(MISSIONS / "steps.yaml"), "--out", str(tmp_path / "out"),
                           "--quiet", *NO_PLOTS, *z, "--zenoh-listen", str(off_port),
                           "--zenoh-connect", f"{rec_port},{veh_port},{sub_port}")
    record_args = qfsitl("record", "--out", str(mcap), "--vehicle", name,
                         "--zenoh-listen", str(rec_port), "--zenoh-connect", "")
    with process(record_args, tmp_path / "record.log", ready="recording") as rec:
        extra = (process([*extra_subscriber, str(sub_port)], tmp_path / "sub.log", ready="ready")
                 if extra_subscriber else None)
        try:
            if extra:
                extra.__enter__()
            with process(vehicle_args, tmp_path / "vehicle.log", ready="qfsitl vehicle") as veh:
                with process(offboard_args, tmp_path / "offboard.log") as off:
                    assert off.wait(120) == 0, (tmp_path / "offboard.log").read_text()
                stop(veh, timeout_s=VEHICLE_STOP_S)
        finally:
            if extra:
                extra.__exit__(None, None, None)
        stop(rec, signal.SIGINT, 30)
        assert rec.returncode == 0, (tmp_path / "record.log").read_text()
    counts = {}
    for src in ("vehicle", "offboard"):
        for topic, c in published((tmp_path / f"{src}.log").read_text(), src).items():
            counts[topic] = counts.get(topic, 0) + c
    return counts, mcap, tmp_path / "out", name


@pytest.fixture(scope="module")
def recorded_flight(tmp_path_factory):
    """One recorded lockstep flight of steps.yaml, shared by the tests that only read it."""
    return fly_recorded(tmp_path_factory.mktemp("recorded"))


def test_recorded_lockstep_flight_loses_nothing_and_reports_the_same_metrics(recorded_flight):
    counts, mcap, out, name = recorded_flight
    tmp_path = mcap.parent
    samples = read_recording(str(mcap), name)
    for topic, n in counts.items():
        if n:
            assert len(samples.get(topic, [])) == n, topic
    assert counts["state"] > 15000 and counts["reference"] == 15000
    # the report from the recording agrees with the run's own metrics.json
    cols, mission = columns_from_recording(mcap, name)
    assert mission == "fig2-steps"
    rec_metrics = compute_metrics(cols)
    run_metrics = json.loads((out / "metrics.json").read_text())
    assert_same_metrics(rec_metrics, run_metrics, RECORDING_METRIC_TOLERANCE_M,
                        (*METRIC_KEYS, "amplitude_m"))
    report = subprocess.run(qfsitl("report", str(mcap), "--json"), capture_output=True,
                            text=True, timeout=120, check=True)
    assert json.loads(report.stdout)["axes"]["x"]["rms_m"] == pytest.approx(
        rec_metrics["axes"]["x"]["rms_m"])
    plot = subprocess.run(qfsitl("plot", str(mcap), "--out", str(tmp_path / "plots")),
                          capture_output=True, text=True, timeout=120, check=True)
    assert "overview.png" in plot.stdout
    for png in ("x", "y", "z", "psi", "overview"):
        assert (tmp_path / "plots" / f"{png}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_apps_real_payloads_validate_against_their_topic_schemas(recorded_flight):
    """What the vehicle and offboard processes really publish, every sample of every topic,
    against the JSON Schema of ``qfsitl.telemetry.topics`` (the one the recording carries),
    by jsonschema-rs (draft 2020-12, as ``jsonschema`` in tests/test_telemetry_units.py:
    ≈ 50 000 samples, 14 s of jsonschema's CPU)."""
    _, mcap, _, name = recorded_flight
    samples = read_recording(str(mcap), name)
    assert set(samples) == set(topics.TOPICS)  # every topic was published and recorded
    for topic, payloads in samples.items():
        validator = jsonschema_rs.Draft202012Validator(topics.json_schema(topic))
        assert not validator.is_valid({**payloads[0], "seq": "not a number"})  # it judges
        sources = set()
        for p in payloads:
            errors = [e.message for e in validator.iter_errors(p)]
            assert not errors, (topic, errors[:3], p)
            sources.add(p["source"])
        expected = {"vehicle", "offboard"} if topic in ("events", "status") else None
        if expected:
            assert sources == expected, (topic, sources)


STALLED_SUBSCRIBER = r"""
import sys, time, zenoh
from qfsitl.telemetry.session import loopback_config
s = zenoh.open(loopback_config(int(sys.argv[1]), []))
def slow(sample):
    time.sleep(0.05)  # a subscriber that cannot keep up
sub = s.declare_subscriber("qfsitl/**", slow)
print("ready", flush=True)
while True:
    time.sleep(1)
"""


def test_a_stalled_subscriber_does_not_disturb_the_lockstep_loop(tmp_path):
    import sys

    counts, _, out, _ = fly_recorded(tmp_path, [sys.executable, "-c", STALLED_SUBSCRIBER])
    # the flight is the same as without any subscriber: the Fig. 2 result, complete
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["complete"] and metrics["check"]["failures"] == []
    from tests.conftest import flown
    ref = flown("steps").metrics
    assert_same_metrics(metrics, ref)
    assert counts["reference"] == 15000
