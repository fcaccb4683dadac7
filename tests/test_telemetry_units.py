"""Unit tests of the telemetry layer: topics, publisher, session config, monitor, CLI.

Network: loopback only (tcp/127.0.0.1, multicast and gossip scouting off).
"""

from __future__ import annotations

import argparse
import json
import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
import zenoh

from qfsitl.apps import telemetry_tools as cli
from qfsitl.mavlink import ports
from qfsitl.mavlink.ports import LOOPBACK
from qfsitl.runtime.ports import free_tcp_port as free_port
from qfsitl.runtime.ports import free_tcp_ports
from qfsitl.telemetry import codec, monitor, recorder, session, topics
from qfsitl.telemetry.publisher import TelemetryPublisher
from qfsitl.telemetry.synthetic import synthetic_fields
from tests.fake_zenoh import CaptureSession, Sample


@pytest.fixture
def session_pair() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """Two peers on loopback: ``a`` listens, ``b`` connects to it."""
    port = free_port()
    a = session.open_session(listen_port=port, connect_ports=[])
    try:
        b = session.open_session(listen_port=None, connect_ports=[port])
        try:
            yield a, b
        finally:
            b.close()
    finally:
        a.close()


def payload(topic: str, **over: Any) -> dict[str, Any]:
    t = topics.TOPICS[topic]
    p: dict[str, Any] = {
        "schema": t.schema,
        "version": t.version,
        "seq": 0,
        "t_sim_s": 0.0,
        "t_wall_s": 1.0,
        "vehicle": "v",
        "source": "s",
    }
    p.update(synthetic_fields(topic, 1.0))
    p.update(over)
    return p


# --- topics -----------------------------------------------------------------------------


@pytest.mark.parametrize("topic", list(topics.TOPICS))
def test_schema_is_valid_and_accepts_synthetic_payload(topic: str) -> None:
    schema = topics.json_schema(topic)
    jsonschema.Draft202012Validator.check_schema(schema)
    jsonschema.validate(payload(topic), schema)
    assert topics.validate(payload(topic)) == []


@pytest.mark.parametrize("topic", list(topics.TOPICS))
def test_the_viewer_schema_has_one_type_per_field(topic: str) -> None:
    """What Foxglove's and Lichtblick's reader needs (``parseJsonSchema`` refuses a list of
    types), and otherwise the topic's own schema: a synthetic payload still validates."""
    schema = topics.viewer_json_schema(topic)
    for name, field in schema["properties"].items():
        assert isinstance(field["type"], str), name
        items = field.get("items", {})
        assert isinstance(items.get("type", ""), str), name
        strict = topics.json_schema(topic)["properties"][name]
        assert {k: v for k, v in field.items() if k not in ("type", "items")} == \
            {k: v for k, v in strict.items() if k not in ("type", "items")}, name
    jsonschema.Draft202012Validator.check_schema(schema)
    jsonschema.validate(payload(topic), schema)


def test_schema_rejects_bad_payloads() -> None:
    schema = topics.json_schema("state")
    bad = payload("state")
    del bad["pos_m"]
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, schema)
    assert any("pos_m" in p for p in topics.validate(bad))
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(payload("state", quat_wxyz=[1.0, 0.0, 0.0]), schema)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(payload("state", version=99), schema)
    assert topics.validate({"schema": "nope"}) == ["unknown schema 'nope'"]


def test_topic_table_matches_spec() -> None:
    assert set(topics.TOPICS) == {
        "state", "sensors", "reference", "ideal", "control", "events", "status",
    }  # fmt: skip
    state = {f.name: f for f in topics.TOPICS["state"].fields}
    assert state["quat_wxyz"].length == 4 and state["rotor_rad_s"].length == 4
    assert state["on_ground"].kind == "boolean"
    control = {f.name: f for f in topics.TOPICS["control"].fields}
    assert control["u"].labels == ("U1", "U2", "U3", "U4")


def test_markdown_lists_every_topic_and_field() -> None:
    md = topics.topics_markdown()
    for t in topics.TOPICS.values():
        assert f"`{t.name}`" in md and t.schema in md
        for f in t.fields:
            assert f"`{f.name}`" in md
    assert "| `seq` |" in md


def test_keys_and_csv_columns() -> None:
    assert topics.key("v0", "state") == "qfsitl/v0/state"
    assert topics.parse_key("qfsitl/v0/state") == ("v0", "state")
    with pytest.raises(ValueError):
        topics.parse_key("other/v0/state")
    with pytest.raises(ValueError):
        topics.key("a/b", "state")
    cols = topics.csv_columns("state")
    assert "pos_m_z" in cols and "quat_wxyz_w" in cols and "seq" in cols
    row = topics.flatten("state", payload("state"))
    assert set(row) == set(cols)


# --- publisher ----------------------------------------------------------------------------


def test_disabled_publisher_is_a_noop() -> None:
    pub = TelemetryPublisher(None, "v", "test")
    assert not pub.enabled
    assert pub.publish("state", 0.0, **synthetic_fields("state", 0.0)) is False
    assert pub.event(0.0, "arm") is False
    assert sum(pub.counts().values()) == 0
    assert pub.flush(0.1) and pub.close()
    with pytest.raises(KeyError):
        pub.publish("no_such_topic", 0.0)


class _BlockingPublisher:
    """Stands in for a zenoh publisher whose put blocks until released."""

    def __init__(self, release: threading.Event, sink: list[bytes]) -> None:
        self.release, self.sink = release, sink
        self.matching_status = True

    def put(self, data: bytes) -> None:
        self.release.wait(30)
        self.sink.append(data)

    def undeclare(self) -> None:
        pass


class _FakeSession:
    def __init__(self) -> None:
        self.release = threading.Event()
        self.sink: list[bytes] = []

    def declare_publisher(self, _key: str, **_kw: Any) -> _BlockingPublisher:
        return _BlockingPublisher(self.release, self.sink)


def test_publish_never_blocks_and_counts_drops() -> None:
    """With zenoh's put blocked, publish() still returns at once; overflow is counted."""
    fake = _FakeSession()
    pub = TelemetryPublisher(fake, "v", "test", queue_size=10)  # type: ignore[arg-type]
    try:
        results = [pub.publish("ideal", i * 0.01, pos_m=[0.0, 0.0, i]) for i in range(50)]
        # We got here while put() is blocked: publish() did not wait for it.
        assert results.count(True) == 10
        assert pub.dropped()["ideal"] == 40
        assert pub.stats()["queue_high_water"] == 10
    finally:
        fake.release.set()
        assert pub.close(10)
    assert pub.counts()["ideal"] == 10
    seqs = [sample["seq"] for d in fake.sink for sample in codec.decode_samples(d)]
    assert seqs == list(range(10))  # dropped samples consumed seq 10..49: subscribers see it


def _wait_until(cond: Any, timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < deadline:
        time.sleep(0.005)
    return bool(cond())


def test_stream_samples_nobody_subscribes_to_are_not_built(
        session_pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    """Without a matching subscriber a stream topic is not wanted, its samples are neither
    queued nor counted nor given a seq; events go out regardless; once a subscriber matches,
    the matching listener makes the topic wanted and its samples arrive from seq 0."""
    a, b = session_pair
    pub = TelemetryPublisher(b, "v", "test")
    got: list[dict[str, Any]] = []
    try:
        assert not pub.wants("state") and pub.wants("events")
        assert pub.publish("state", 0.0, **synthetic_fields("state", 0.0)) is False
        assert pub.event(0.0, "arm") is True
        assert pub.flush(10)
        assert pub.counts()["state"] == 0 and pub.counts()["events"] == 1
        sub = a.declare_subscriber(
            "qfsitl/v/state", lambda s: got.extend(codec.decode_samples(s.payload.to_bytes())))
        assert _wait_until(lambda: pub.wants("state"))  # the listener, not a poll
        assert not pub.wants("sensors")  # only the topic subscribed to
        for i in range(3):
            assert pub.publish("state", i * 0.01, **synthetic_fields("state", i * 0.01))
        assert pub.flush(10)
        assert _wait_until(lambda: len(got) == 3)
        sub.undeclare()
        assert _wait_until(lambda: not pub.wants("state"))
    finally:
        pub.close()
    assert [s["seq"] for s in got] == [0, 1, 2]
    assert pub.counts()["state"] == 3
    with pytest.raises(KeyError):
        pub.wants("no_such_topic")


def test_decimate_numpy_and_nan(session_pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    a, b = session_pair
    got: list[dict[str, Any]] = []
    sub = a.declare_subscriber(
        "qfsitl/**", lambda s: got.extend(codec.decode_samples(s.payload.to_bytes())))
    pub = TelemetryPublisher(b, "v", "test", decimate={"state": 10})
    try:
        assert pub.wait_for_subscribers(10)
        f = synthetic_fields("state", 0.0)
        for i in range(100):
            f["pos_m"] = np.array([i, 0.0, math.nan])
            pub.publish("state", i * 0.01, **f)
        assert pub.flush(10)
        deadline = time.monotonic() + 10
        while len(got) < 10 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        pub.close()
        sub.undeclare()
    assert pub.counts()["state"] == 10 and pub.stats()["decimated"] == {"state": 90}
    assert [p["seq"] for p in got] == list(range(10))
    assert got[1]["pos_m"] == [10.0, 0.0, None]  # numpy converted, NaN -> null
    jsonschema.validate(got[1], topics.json_schema("state"))


def _publish_paced(pub: TelemetryPublisher, rate_hz: float, duration_s: float) -> int:
    """Publish ``ideal`` samples at about ``rate_hz`` for ``duration_s``, in 10 ms chunks."""
    n = 0
    start = time.monotonic()
    while (elapsed := time.monotonic() - start) < duration_s:
        while n < rate_hz * elapsed:
            pub.publish("ideal", n * 1e-3, pos_m=[0.0, 0.0, 1.0])
            n += 1
        time.sleep(0.01)
    return n


def test_publisher_flushes_often_when_quiet_and_seldom_when_busy() -> None:
    """Below ``busy_rate_hz`` a flush every ``batch_period_s`` (live latency); above, every
    ``busy_batch_period_s`` (few wakeups: what keeps a lockstep run fast)."""
    quiet, busy = _FakeSession(), _FakeSession()
    quiet.release.set()
    busy.release.set()
    pub = TelemetryPublisher(quiet, "v", "test", batch_period_s=0.02,  # type: ignore[arg-type]
                             busy_batch_period_s=0.25, busy_rate_hz=5000)
    n_quiet = _publish_paced(pub, 100.0, 1.0)
    assert pub.close(5)
    pub = TelemetryPublisher(busy, "v", "test", batch_period_s=0.02,  # type: ignore[arg-type]
                             busy_batch_period_s=0.25, busy_rate_hz=5000)
    n_busy = _publish_paced(pub, 20000.0, 1.0)
    assert pub.close(5)
    per_put = {name: [len(codec.decode_samples(d)) for d in fake.sink]
               for name, fake in (("quiet", quiet), ("busy", busy))}
    assert sum(per_put["quiet"]) == n_quiet and sum(per_put["busy"]) == n_busy
    # quiet: 100 Hz x 20 ms = 2 samples a flush (a 250 ms period would give 25)
    assert n_quiet / len(per_put["quiet"]) < 8
    # busy: 1 s / 250 ms = 4 flushes, + the first (20 ms) and the last (close); 20 ms
    # flushes would be 50
    assert len(per_put["busy"]) <= 12, per_put["busy"]


def test_numpy_views_orjson_refuses_are_sent_as_lists() -> None:
    fake = _FakeSession()
    fake.release.set()
    pub = TelemetryPublisher(fake, "v", "test")  # type: ignore[arg-type]
    strided = np.arange(6.0)[::2]  # not C-contiguous
    big_endian = np.array([1.0, 2.0, 3.0], dtype=">f8")
    assert pub.publish("ideal", 0.0, pos_m=strided)
    assert pub.publish("ideal", 0.1, pos_m=big_endian)
    assert pub.close(5)
    got = [p for d in fake.sink for p in codec.decode_samples(d)]
    assert [p["pos_m"] for p in got] == [[0.0, 2.0, 4.0], [1.0, 2.0, 3.0]]
    assert pub.stats()["errors"] == 0


def test_status_reports_rates_and_counters() -> None:
    sent: list[bytes] = []
    fake = _FakeSession()
    fake.release.set()
    fake.sink = sent
    clock = iter([100.0, 100.0, 101.0, 101.0, 102.0])
    pub = TelemetryPublisher(fake, "v", "test", clock=lambda: next(clock))  # type: ignore[arg-type]
    pub.publish_status(0.0)
    pub.flush(5)
    pub.publish_status(1.0, counters={"mav_rx": 3}, link={"lockstep": True})
    pub.close(5)
    status = codec.decode_samples(sent[-1])[-1]
    assert status["counters"]["mav_rx"] == 3 and status["link"] == {"lockstep": True}
    assert status["counters"]["published.status"] == 1
    assert status["rates_hz"]["status"] == pytest.approx(1.0)


def test_unserializable_field_is_counted_and_logged(caplog: pytest.LogCaptureFixture) -> None:
    fake = _FakeSession()
    fake.release.set()
    pub = TelemetryPublisher(fake, "v", "test")  # type: ignore[arg-type]
    with caplog.at_level("WARNING", logger="qfsitl.telemetry"):
        pub.publish("events", 0.0, kind="info", text=object())
        pub.publish("events", 0.0, kind="info", text="fine")
        assert pub.close(5)
    assert pub.stats()["errors"] == 1 and pub.counts()["events"] == 1
    assert "v/events not sent" in caplog.text


@pytest.mark.parametrize("fast", [True, False], ids=["orjson", "stdlib"])
def test_codec_round_trip(fast: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    if not fast:
        monkeypatch.setattr(codec, "orjson", None)
    elif codec.orjson is None:
        pytest.skip("orjson not installed")
    data = codec.encode(
        {"a": [1.0, math.nan], "b": {"c": math.inf}, "n": (np.float32(2.5), np.bool_(True))}
    )
    assert codec.decode(data) == {"a": [1.0, None], "b": {"c": None}, "n": [2.5, True]}
    assert codec.decode(b'{"x": NaN}')["x"] != 0  # tolerant of stdlib-style NaN tokens
    with pytest.raises(ValueError):
        codec.decode(b"not json")


def _malloc_in_use() -> int | None:
    """Bytes the C allocator has handed out (glibc's ``mallinfo2``), or None without it."""
    import ctypes

    class MallInfo2(ctypes.Structure):
        _fields_ = [(name, ctypes.c_size_t) for name in (
            "arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks",
            "fordblks", "keepcost")]

    libc = ctypes.CDLL(None)  # this process's symbols: the C library's among them
    mallinfo2 = getattr(libc, "mallinfo2", None)
    if mallinfo2 is None:
        return None
    mallinfo2.restype = MallInfo2
    info = mallinfo2()
    return int(info.uordblks + info.hblkhd)


def test_encoded_samples_hold_no_more_memory_than_their_bytes() -> None:
    """A publisher's queue holds encoded samples: each must cost about its length. orjson's
    result keeps the 4 kB block its writer started with (held 20 000 at a time: 80 MB, and a
    heap that keeps its peak, the step of issue 23's soaks); ``encode`` hands a copy."""
    if codec.orjson is None:
        pytest.skip("orjson not installed")
    before = _malloc_in_use()
    if before is None:
        pytest.skip("no mallinfo2 (not glibc)")
    n = 20_000
    held = [codec.encode({"seq": i, **synthetic_fields("state", i * 1e-3)}) for i in range(n)]
    grown = (_malloc_in_use() or 0) - before
    size = sum(len(b) for b in held)
    # each bytes object: its length, a 33-byte header, a malloc chunk's 16 bytes and
    # rounding to 16; the list 8 bytes per item; 1 MB for other threads' allocations
    bound = size + n * (33 + 16 + 16 + 8) + 2**20
    assert grown <= bound, (grown, bound)
    assert codec.decode(held[-1])["seq"] == n - 1


# --- session ------------------------------------------------------------------------------


def test_loopback_config_keys() -> None:
    listen, peer = ports.ZENOH_VEHICLE_PORT_BASE, ports.ZENOH_OFFBOARD_PORT_BASE
    router = ports.ZENOH_ROUTER_PORT
    c = session.loopback_config(listen, [peer, router])
    get = lambda k: json.loads(c.get_json(k))  # noqa: E731
    assert get("mode") == "peer"
    assert get("scouting/multicast/enabled") is False
    assert get("scouting/gossip/enabled") is False
    assert get("listen/endpoints") == [f"tcp/{LOOPBACK}:{listen}"]
    assert get("connect/endpoints") == [f"tcp/{LOOPBACK}:{peer}", f"tcp/{LOOPBACK}:{router}"]
    assert get("connect/exit_on_failure") is False
    assert get("transport/shared_memory/enabled") is False
    assert get("scouting/delay") == session.SCOUTING_DELAY_MS
    assert json.loads(session.loopback_config(None, []).get_json("listen/endpoints")) == []
    with pytest.raises(ValueError):
        session.endpoint(0)
    with pytest.raises(ValueError):
        session.loopback_config(None, [], mode="bogus")


def test_a_listening_tool_gets_the_first_sample_of_a_session_just_opened() -> None:
    """What the open's wait (``SCOUTING_DELAY_MS``, not zenoh's half second) is for: a
    tool listening before an app starts sees the app's very first sample, published the
    moment its session is open, though the app also connects to ports where nobody listens;
    at no wait it mostly did not (1 of 15)."""
    tool_port, nobody = free_tcp_ports(2)
    tool = zenoh.open(session.loopback_config(tool_port, []))
    got: list[bytes] = []
    sub = tool.declare_subscriber("qfsitl/test/first", lambda s: got.append(s.payload.to_bytes()))
    try:
        for i in range(5):
            app = zenoh.open(session.loopback_config(None, [tool_port, nobody]))
            try:
                app.declare_publisher("qfsitl/test/first").put(b"%d" % i)
                limit = time.monotonic() + 5.0
                while len(got) <= i and time.monotonic() < limit:
                    time.sleep(0.01)
            finally:
                app.close()
        assert got == [b"%d" % i for i in range(5)]
    finally:
        sub.undeclare()
        tool.close()


def _zenoh_segments() -> list[str]:
    """This process's mappings of zenoh shared-memory segments (``/dev/shm/*.zenoh``)."""
    return [line for line in Path("/proc/self/maps").read_text().splitlines()
            if line.endswith(".zenoh")]


@pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="needs Linux /proc")
def test_big_samples_go_without_shared_memory(
        session_pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    """zenoh's default maps a 16 MB /dev/shm pool the first time a sample of 3 kB or more
    goes to a peer on the same host (the mid-flight memory step of issue 23): the loopback
    config switches shared memory off, so a 100 kB sample arrives over TCP and no segment
    is mapped."""
    a, b = session_pair
    got: list[int] = []
    sub = a.declare_subscriber("qfsitl/test/big", lambda s: got.append(len(s.payload.to_bytes())))
    try:
        deadline = time.monotonic() + 10.0
        while not got and time.monotonic() < deadline:
            b.put("qfsitl/test/big", bytes(100_000))
            time.sleep(0.05)
    finally:
        sub.undeclare()
    assert got and got[0] == 100_000
    assert _zenoh_segments() == []


def test_default_port_scheme() -> None:
    tools, first = ports.zenoh_tool_ports(), ports.ZENOH_TOOL_PORT_BASE
    assert tools == list(range(first, first + ports.ZENOH_TOOL_PORTS))
    v, o = ports.ZENOH_VEHICLE_PORT_BASE, ports.ZENOH_OFFBOARD_PORT_BASE
    router = ports.ZENOH_ROUTER_PORT
    assert session.default_ports("vehicle", 1) == (v + 1, [o + 1, router, *tools])
    assert session.default_ports("offboard", 0) == (o, [v, router, *tools])
    listen, connect = session.default_ports("tool")
    last = session.TOOL_INSTANCES - 1
    assert listen in tools and {router, v, v + last, o, o + last} <= set(connect)


def test_config_file_gets_loopback_safe_defaults(tmp_path: Any) -> None:
    f = tmp_path / "min.json5"
    endpoints = json.dumps([f"tcp/{LOOPBACK}:1"])
    f.write_text(f'{{mode: "peer", connect: {{endpoints: {endpoints}}}}}')
    c = session.load_config(str(f))
    assert json.loads(c.get_json("scouting/multicast/enabled")) is False
    assert json.loads(c.get_json("scouting/gossip/enabled")) is False
    assert json.loads(c.get_json("listen/endpoints")) == []


def test_open_does_not_fail_when_nobody_listens() -> None:
    s = session.open_session(listen_port=None, connect_ports=[free_port(), free_port()])
    s.close()


def test_session_from_args() -> None:
    parser = argparse.ArgumentParser()
    session.add_zenoh_args(parser)
    port = free_port()
    args = parser.parse_args(["--zenoh-listen", str(port), "--zenoh-connect", ""])
    s = session.session_from_args(args, "vehicle")
    try:
        peer = session.open_session(connect_ports=[port])
        got: list[str] = []
        sub = s.declare_subscriber("qfsitl/**", lambda smp: got.append(str(smp.key_expr)))
        time.sleep(0.5)
        peer.put("qfsitl/v/events", b"{}")
        deadline = time.monotonic() + 5
        while not got and time.monotonic() < deadline:
            time.sleep(0.01)
        sub.undeclare()
        peer.close()
    finally:
        s.close()
    assert got == ["qfsitl/v/events"]


# --- monitor ------------------------------------------------------------------------------


def _feed(model: monitor.MonitorModel, veh: str, topic: str, now: float, **over: Any) -> None:
    p = payload(topic, vehicle=veh, **over)
    model.on_sample(topics.key(veh, topic), json.dumps(p).encode(), now)


def test_render_is_a_pure_function_of_the_model() -> None:
    model = monitor.MonitorModel()
    assert "waiting for telemetry" in monitor.render(model)
    model.tick(100.0)
    for i in range(10):
        _feed(model, "v0", "state", 100.0 + 0.1 * i, pos_m=[1.0, 2.0, 3.0], t_sim_s=5.0)
    _feed(model, "v0", "ideal", 100.5, pos_m=[1.0, 2.0, 2.0])
    _feed(model, "v0", "events", 100.5, kind="arm", text="armed by test", t_sim_s=0.5)
    model.on_sample("qfsitl/v0/state", b"not json", 100.9)
    _feed(model, "v0", "state", 100.9, pos_m=[1.0, 2.0, 3.0], t_sim_s=5.0)
    model.tick(101.0)
    text = monitor.render(model)
    assert text == monitor.render(model)  # pure: same model, same text
    assert "vehicle v0" in text and "t_sim 5.000 s" in text
    assert "|e| 1.000 m" in text
    assert "armed by test" in text and "arm" in text
    assert "state 11" in text and model.invalid == 1  # 11 samples in 1 s, one undecodable
    assert "\x1b" not in text
    model.tick(104.0)
    assert "silent for" in monitor.render(model)


def test_monitor_filters_vehicle() -> None:
    model = monitor.MonitorModel(vehicle="v1")
    _feed(model, "v0", "state", 1.0)
    _feed(model, "v1", "state", 1.0)
    model.tick(2.0)
    assert list(model.vehicles) == ["v1"]


# --- CLI ----------------------------------------------------------------------------------


def test_register_adds_subcommands() -> None:
    parser = argparse.ArgumentParser(prog="qfsitl")
    sub = parser.add_subparsers(dest="command", required=True)
    cli.register(sub)
    assert set(sub.choices) == set(cli.COMMANDS)
    v, o = ports.ZENOH_VEHICLE_PORT_BASE, ports.ZENOH_OFFBOARD_PORT_BASE
    args = parser.parse_args(["record", "--out", "x.mcap", "--zenoh-connect", f"{v},{o}"])
    assert args.func is not None and args.zenoh_connect == [v, o] and args.csv is None
    args = parser.parse_args(["monitor", "--vehicle", "v0", "--once-after", "1"])
    assert args.once_after == 1.0 and callable(args.func)
    args = parser.parse_args(["router", "--port", "7448"])
    assert args.port == 7448 and callable(args.func)


# --- recorder (in process) ----------------------------------------------------------------


def test_recorder_vehicles_gaps_and_reader(
    session_pair: tuple[zenoh.Session, zenoh.Session], tmp_path: Any
) -> None:
    a, b = session_pair
    out = str(tmp_path / "r.mcap")
    rec = recorder.Recorder(a, out)
    try:
        pubs = [TelemetryPublisher(b, v, "test") for v in ("v0", "v1")]
        assert all(p.wait_for_subscribers(10, ["state"]) for p in pubs)
        for p in pubs:
            for i in range(5):
                p.publish("state", 0.1 * i, **synthetic_fields("state", 0.1 * i))
            p.close()
        for seq in (0, 1, 5):  # a publisher that lost seq 2..4
            b.put("qfsitl/v2/ideal", codec.encode(payload("ideal", seq=seq, vehicle="v2")))
        b.put("qfsitl/v2/ideal", b"garbage")
        deadline = time.monotonic() + 10
        while sum(rec.counts().values()) < 13 and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        summary = rec.stop()
    assert summary.counts() == {"qfsitl/v0/state": 5, "qfsitl/v1/state": 5, "qfsitl/v2/ideal": 3}
    assert summary.keys["qfsitl/v2/ideal"].missing == 3 and summary.invalid == 1
    assert "qfsitl/v2/ideal" in summary.format()
    assert recorder.recording_vehicles(out) == ["v0", "v1", "v2"]
    with pytest.raises(ValueError, match="v0"):
        recorder.read_recording(out)
    v1 = recorder.read_recording(out, "v1")
    assert [s["seq"] for s in v1["state"]] == list(range(5))
    assert v1["state"][0]["vehicle"] == "v1"


# --- recorder write policy ----------------------------------------------------------------


def _feed_recorder(rec_session: CaptureSession, n: int, pause_s: float) -> None:
    for i in range(n):
        p = payload("ideal", seq=i, t_sim_s=i * 0.004)
        rec_session.callback(Sample("qfsitl/v0/ideal", codec.encode(p)))
        time.sleep(pause_s)


def test_recorder_writes_a_slow_stream_as_it_arrives(tmp_path: Any) -> None:
    s = CaptureSession()
    rec = recorder.Recorder(s, str(tmp_path / "slow.mcap"))  # type: ignore[arg-type]
    try:
        _feed_recorder(s, 20, 0.03)  # ~30 samples/s: far below the deferral rate
        deadline = time.monotonic() + 5
        while rec.counts().get("qfsitl/v0/ideal", 0) < 20 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert rec.counts()["qfsitl/v0/ideal"] == 20  # written before stop was asked for
    finally:
        summary = rec.stop(quiet_s=0.05)
    assert summary.keys["qfsitl/v0/ideal"].count == 20


def test_recorder_holds_a_fast_stream_in_memory_and_writes_all_at_stop(tmp_path: Any) -> None:
    s = CaptureSession()
    rec = recorder.Recorder(s, str(tmp_path / "fast.mcap"))  # type: ignore[arg-type]
    big = {"pos_m": [0.0, 0.0, 0.0], "pad": "x" * 50000}  # ~50 kB a sample
    n = 0
    start = time.monotonic()
    # for a second (the rate window; 2000 samples at most): >= 20 MB/s even at 2 ms per
    # iteration, 20x the rate above which writing waits
    while time.monotonic() - start < 1.0 and n < 2000:
        p = payload("ideal", seq=n, t_sim_s=n * 0.004)
        p.update(big)
        s.callback(Sample("qfsitl/v0/ideal", codec.encode(p)))
        n += 1
        time.sleep(0.0005)
    written_meanwhile = rec.counts().get("qfsitl/v0/ideal", 0)
    summary = rec.stop(quiet_s=0.05)
    assert written_meanwhile < n  # the burst waited in memory
    stats = summary.keys["qfsitl/v0/ideal"]
    assert stats.count == n and stats.missing == 0
    assert len(recorder.read_recording(str(tmp_path / "fast.mcap"))["ideal"]) == n
