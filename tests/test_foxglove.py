"""``qfsitl foxglove`` watched by Foxglove's own protocol client (@foxglove/ws-protocol, run
with Node) during a lockstep flight: advertised channels, schemas, decoded messages."""

from __future__ import annotations

import json
import os
import re
import signal
import time

import numpy as np
import pytest

from qfsitl.analysis.timeseries import read_csv
from qfsitl.mavlink.ports import LOOPBACK, zenoh_tool_ports
from qfsitl.runtime.ports import free_tcp_ports
from qfsitl.telemetry import topics
from qfsitl.telemetry.foxglove_scene import ROTOR_POSITIONS
from qfsitl.telemetry.recorder import read_recording
from tests.node_tools import install_node_packages, node_command
from tests.sitl import NO_PLOTS, process
from tests.telemetry_flight import Flight, fly

#: tier (see pyproject.toml): a lockstep flight watched by Foxglove's client under Node
pytestmark = pytest.mark.sitl

ARM_LENGTH_M = 0.25  # the default vehicle's (sim_vehicle/data/quadrotor.yaml)
#: the viewer's positions are the published float64 JSON / protobuf doubles: exact
POSITION_TOL_M = 1e-9
CSV_TOL_M = 1e-6  # the CSV's 9 significant digits


@pytest.fixture(scope="module")
def node_path():
    path = install_node_packages()
    old = os.environ.get("NODE_PATH")
    os.environ["NODE_PATH"] = path
    yield path
    if old is None:
        os.environ.pop("NODE_PATH", None)
    else:
        os.environ["NODE_PATH"] = old


#: what foxglove-sdk 0.30.3 answered, once in two clean-clone runs, to the viewer's subscribe
#: to a channel it had just advertised (a race inside the SDK, not understood yet: see the
#: docs/telemetry.md's Foxglove section); the flight is then flown once more, never more
SDK_SUBSCRIBE_RACE = "Unknown channel ID"


#: how long a viewer that opens after the flight waits for the events it missed [s] (the
#: guard sends them 0.2 s after its subscribe: ``foxglove_guard.REPLAY_DELAY_S``); it stops
#: waiting once its count of them has held for QUIET_S
LATE_WAIT_S, QUIET_S = 30.0, 1.0


def _events_seen(path, proc) -> int:
    """The events a running viewer has seen so far (it writes them on SIGUSR1)."""
    proc.send_signal(signal.SIGUSR1)
    time.sleep(0.2)
    try:
        msgs = json.loads(path.read_text())["messages"]
    except (OSError, ValueError):
        return 0
    return sum(entry["count"] for topic, entry in msgs.items()
               if topic.endswith(("/events", "/foxglove/log")))


def _watch_once(tmp_path_factory) -> tuple[Flight, dict]:
    """The flight watched by a viewer from before take-off, and (``seen["late"]``) by one
    that opens after the flight, while the server still runs."""
    tmp = tmp_path_factory.mktemp("foxglove")
    (port,) = free_tcp_ports(1)
    seen, late_seen = tmp / "viewer.json", tmp / "late.json"

    def viewer(path=seen, log="viewer.log"):
        return process(node_command("foxglove_viewer.cjs", f"ws://{LOOPBACK}:{port}", str(path)),
                       tmp / log, ready="viewer ready")

    def late() -> None:
        with viewer(late_seen, "late.log") as proc:
            limit, last, held = time.monotonic() + LATE_WAIT_S, -1, time.monotonic()
            while time.monotonic() < limit:
                n = _events_seen(late_seen, proc)
                if n != last:
                    last, held = n, time.monotonic()
                elif n > 0 and time.monotonic() - held >= QUIET_S:
                    break

    flight = fly(tmp, foxglove_port=port, viewer=viewer, after=late)
    out = json.loads(seen.read_text())
    out["late"] = json.loads(late_seen.read_text())
    return flight, out


@pytest.fixture(scope="module")
def watched(tmp_path_factory, node_path) -> tuple[Flight, dict]:
    flight, seen = _watch_once(tmp_path_factory)
    if any(SDK_SUBSCRIBE_RACE in s.get("message", "") for s in seen["statuses"]):
        flight, seen = _watch_once(tmp_path_factory)
    return flight, seen


def relayed_samples(flight: Flight) -> dict[str, int]:
    """Samples per key the server relayed (its closing line)."""
    text = (flight.tmp / "foxglove.log").read_text()
    return json.loads(re.search(r"; samples (\{.*\})$", text, re.MULTILINE).group(1))


def test_the_viewer_is_advertised_every_channel_with_its_schema(watched):
    flight, seen = watched
    channels = {c["topic"]: c for c in seen["channels"]}
    for topic in topics.TOPICS:
        c = channels[f"qfsitl/{flight.name}/{topic}"]
        assert (c["encoding"], c["schemaName"], c["schemaEncoding"]) == (
            "json", f"qfsitl.{topic}", "jsonschema")
        assert json.loads(c["schema"]) == topics.viewer_json_schema(topic)
    for kind, schema in (("tf", "foxglove.FrameTransform"), ("pose", "foxglove.PoseInFrame"),
                         ("scene", "foxglove.SceneUpdate"), ("log", "foxglove.Log")):
        c = channels[f"qfsitl/{flight.name}/foxglove/{kind}"]
        assert (c["encoding"], c["schemaName"], c["schemaEncoding"]) == (
            "protobuf", schema, "protobuf")


def test_the_viewers_decoded_positions_are_the_flights(watched):
    """Every transform the viewer decoded is the true state published at that instant, and
    the raw state samples it decoded are the run's CSV at each control period."""
    flight, seen = watched
    msgs = seen["messages"]
    states = msgs[f"qfsitl/{flight.name}/state"]["samples"]
    # every state the server relayed reached the viewer, but the few sent on the vehicle's
    # channels before the viewer's subscriptions went through (the protocol sends a channel's
    # messages to subscribers only)
    relayed = relayed_samples(flight)
    assert relayed[f"qfsitl/{flight.name}/state"] >= 5000  # 20 s of mission at 250 Hz, at least
    for key in ("state", "reference", "control", "events"):
        got = msgs[f"qfsitl/{flight.name}/{key}"]["count"]
        assert relayed[f"qfsitl/{flight.name}/{key}"] - 20 <= got, key
    assert len(states) == msgs[f"qfsitl/{flight.name}/state"]["count"]
    by_wall = {round(s["t_wall_s"] * 1e9): s for s in states}
    tfs = msgs[f"qfsitl/{flight.name}/foxglove/tf"]["samples"]
    assert len(tfs) > 900  # 50 Hz of a 20 s flight
    for tf in tfs:
        assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("world", flight.name)
        t_ns = tf["timestamp"]["seconds"] * 10**9 + tf["timestamp"]["nanos"]
        state = min((abs(k - t_ns), v) for k, v in by_wall.items()
                    if abs(k - t_ns) < 2000)[1]
        tr = tf["translation"]
        np.testing.assert_allclose([tr["x"], tr["y"], tr["z"]], state["pos_m"],
                                   atol=POSITION_TOL_M)
        w, x, y, z = state["quat_wxyz"]
        rot = tf["rotation"]
        np.testing.assert_allclose([rot["x"], rot["y"], rot["z"], rot["w"]], [x, y, z, w],
                                   atol=1e-9)
    csv = read_csv(flight.out / "timeseries.csv")
    events = read_recording(str(flight.mcap), flight.name)["events"]
    t0 = next(e for e in events if e["kind"] == "mission_start")["t_sim_s"]
    by_sim = {round(s["t_sim_s"] * 1e6): s["pos_m"] for s in states}
    rows = [(i, by_sim[k]) for i, t in enumerate(csv["t"]) if (k := round((t + t0) * 1e6))
            in by_sim]
    assert len(rows) == len(csv["t"])  # the mission's states all arrived
    idx = [i for i, _ in rows]
    np.testing.assert_allclose([p for _, p in rows],
                               np.column_stack([csv["x"], csv["y"], csv["z"]])[idx],
                               atol=CSV_TOL_M)


def test_the_scene_draws_the_vehicle_and_its_paths_and_the_events_are_logs(watched):
    flight, seen = watched
    msgs = seen["messages"]
    scene = msgs[f"qfsitl/{flight.name}/foxglove/scene"]["samples"][-1]
    entities = {e["id"]: e for e in scene["entities"]}
    body = entities[f"{flight.name}/body"]
    assert body["frame_id"] == flight.name and body["frame_locked"]
    rotors = [(c["pose"]["position"]["x"], c["pose"]["position"]["y"]) for c in body["cylinders"]]
    np.testing.assert_allclose(rotors, np.array(ROTOR_POSITIONS) * ARM_LENGTH_M, atol=1e-9)
    for path in ("reference", "ideal", "actual"):
        line = entities[f"{flight.name}/path/{path}"]["lines"][0]
        zs = [p["z"] for p in line["points"]]
        assert line and max(zs) > 1.9, path  # the step to z = 2 m is drawn
    logs = [m["message"] for m in msgs[f"qfsitl/{flight.name}/foxglove/log"]["samples"]]
    events = [f"[{e['kind']}] {e['text']}" for e in msgs[f"qfsitl/{flight.name}/events"]["samples"]]
    assert logs == events, (logs, events)
    assert "[mission_start] fig2-steps-short" in logs and "[mission_end] complete" in logs, logs


def test_a_viewer_that_opens_after_the_flight_gets_every_event_once_in_order(watched):
    """The protocol sends a message only to the viewers subscribed then: without the guard's
    kept events, a viewer opened after the flight would see none of them."""
    flight, seen = watched
    for kind in ("events", "foxglove/log"):
        topic = f"qfsitl/{flight.name}/{kind}"
        early = seen["messages"][topic]["samples"]
        late = seen["late"]["messages"][topic]["samples"]
        assert late == early, (kind, late, early)  # every one, once, as decoded live
    assert len(early) >= 4  # arming, take-off, the mission's start and end at least
    text = (flight.tmp / "foxglove.log").read_text()
    kept = int(re.search(r"(\d+) kept events sent to late viewers", text).group(1))
    assert kept == 2 * len(early)  # the raw events and the logs, to the late viewer only


def test_a_recordings_foxglove_channels_validate_against_foxglove_schemas(watched, tmp_path):
    """The recorder wrote the scene channels (same conversion as the live server); each
    message, decoded with the schema the file carries, validates against the JSON Schema
    Foxglove publishes for it (@foxglove/schemas)."""
    import base64
    import subprocess

    import jsonschema
    from mcap.reader import make_reader

    flight, _ = watched
    schemas, messages, counts = {}, [], {}
    with open(flight.mcap, "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            if "/foxglove/" not in channel.topic:
                continue
            assert (schema.encoding, channel.message_encoding) == ("protobuf", "protobuf")
            schemas[schema.name] = base64.b64encode(schema.data).decode()
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if counts[channel.topic] <= 50 or channel.topic.endswith("log"):
                messages.append([schema.name, base64.b64encode(message.data).decode()])
    assert set(schemas) == {"foxglove.FrameTransform", "foxglove.PoseInFrame",
                            "foxglove.SceneUpdate", "foxglove.Log"}
    # the recording holds the scene by simulated time: every event, 50 Hz of poses
    assert counts[f"qfsitl/{flight.name}/foxglove/log"] == len(
        read_recording(str(flight.mcap), flight.name)["events"])
    (tmp_path / "in.json").write_text(json.dumps({"schemas": schemas, "messages": messages}))
    subprocess.run(node_command("decode_foxglove.cjs", str(tmp_path / "in.json"),
                                str(tmp_path / "out.json")), check=True, timeout=120)
    out = json.loads((tmp_path / "out.json").read_text())
    validators = {n: jsonschema.Draft7Validator(s) for n, s in out["schemas"].items()}
    for name, message in out["decoded"]:
        errors = [e.message for e in validators[name].iter_errors(message)]
        assert not errors, (name, errors[:3])
    assert len(out["decoded"]) == len(messages) > 150


def test_run_with_foxglove_serves_the_flight(tmp_path, node_path):
    """``qfsitl run --foxglove PORT``: the server is up before the vehicle starts, a viewer
    connected then sees the flight's vehicle and its scene, and the run stops the server."""
    import socket

    from qfsitl.telemetry import session
    from tests.sitl import MISSIONS, free_instance, qfsitl

    if session.default_ports("tool")[0] is None:  # the default scheme, as a user runs it
        tools = zenoh_tool_ports()
        pytest.skip(f"every zenoh tool port ({tools[0]}-{tools[-1]}) is taken by other "
                    "processes: the run's Foxglove server could not be reached by its vehicle")
    n = free_instance()
    (port,) = free_tcp_ports(1)
    seen = tmp_path / "viewer.json"
    log = tmp_path / "run.log"
    with process(qfsitl("run", "--mission", str(MISSIONS / "steps_short.yaml"), "--instance",
                        str(n), "--out", str(tmp_path / "out"), "--quiet", *NO_PLOTS, "--foxglove",
                        str(port)), log, group=True) as run:
        deadline = time.monotonic() + 60
        while True:  # the run starts its server first
            with socket.socket() as s:
                if s.connect_ex((LOOPBACK, port)) == 0:
                    break
            assert time.monotonic() < deadline and run.poll() is None, "no Foxglove server"
            time.sleep(0.1)
        with process(node_command("foxglove_viewer.cjs", f"ws://{LOOPBACK}:{port}", str(seen)),
                     tmp_path / "viewer.log", ready="viewer ready"):
            rc = run.wait(300)
            out = log.read_text(errors="replace")
            assert rc == 0, out
    assert f"foxglove: ws://{LOOPBACK}:{port}" in out
    msgs = json.loads(seen.read_text())["messages"]
    assert msgs[f"qfsitl/quad{n}/foxglove/tf"]["count"] > 100
    assert msgs[f"qfsitl/quad{n}/state"]["count"] > 1000
    with socket.socket() as s:  # and the server is gone with the run
        assert s.connect_ex((LOOPBACK, port)) != 0
