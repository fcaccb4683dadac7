"""End-to-end telemetry tests across processes: synthetic publisher, recorder, monitor, router.

Every process listens or connects on tcp/127.0.0.1 only (multicast/gossip scouting off), is
started with a timeout and stopped by pid in a ``finally``.
"""

from __future__ import annotations

import contextlib
import json
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import jsonschema
import jsonschema_rs
import pytest
import zenoh
from mcap.reader import make_reader

from qfsitl.runtime.ports import free_tcp_port as free_port
from qfsitl.telemetry import codec, session, topics
from qfsitl.telemetry.recorder import read_recording
from tests import sitl
from tests.zenoh_relay import relay_once

ROOT = Path(__file__).resolve().parents[1]
TIMEOUT_S = 60.0




class Proc:
    """A child process (``tests.sitl.spawn``) whose stdout and stderr lines are collected by
    reader threads."""

    def __init__(self, module: str, *args: str) -> None:
        self.popen = sitl.spawn([sys.executable, "-m", module, *args], None,
                                env={"PYTHONPATH": str(ROOT)}, stdin=subprocess.DEVNULL,
                                text=True)
        self.lines: dict[str, queue.SimpleQueue[str]] = {}
        self.seen: dict[str, list[str]] = {}
        for name in ("stdout", "stderr"):
            self.lines[name], self.seen[name] = queue.SimpleQueue(), []
            threading.Thread(target=self._pump, args=(name,), daemon=True).start()

    def _pump(self, name: str) -> None:
        for line in getattr(self.popen, name):
            self.seen[name].append(line)
            self.lines[name].put(line)

    def wait_line(self, text: str, stream: str = "stdout", timeout: float = TIMEOUT_S) -> str:
        """Return the first new line of ``stream`` containing ``text``."""
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no line with {text!r} on {stream}: {self.output()}")
            try:
                line = self.lines[stream].get(timeout=min(left, 0.5))
            except queue.Empty as exc:
                if self.popen.poll() is not None and self.lines[stream].empty():
                    time.sleep(0.2)  # let the pump finish
                    if self.lines[stream].empty():
                        raise RuntimeError(
                            f"exited {self.popen.returncode}: {self.output()}"
                        ) from exc
                continue
            if text in line:
                return line

    def json_phase(self, phase: str) -> dict[str, Any]:
        """The JSON line ``{"phase": phase, ...}`` the synthetic publisher prints."""
        return dict(json.loads(self.wait_line(f'"phase": "{phase}"')))

    def stop(self, sig: int = signal.SIGINT, timeout: float = TIMEOUT_S) -> int:
        """Send ``sig`` to this process (by pid) and wait for its exit status."""
        if self.popen.poll() is None:
            self.popen.send_signal(sig)
        return self.popen.wait(timeout)

    def output(self) -> str:
        return "".join(self.seen["stdout"]) + "\n--- stderr ---\n" + "".join(self.seen["stderr"])

    def kill(self) -> None:
        if self.popen.poll() is None:
            self.popen.kill()
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.popen.wait(10)


@contextlib.contextmanager
def spawn(module: str, *args: str) -> Iterator[Proc]:
    proc = Proc(module, *args)
    try:
        yield proc
    finally:
        proc.kill()


def recorder(
    out: Path, *ports: int, extra: tuple[str, ...] = ()
) -> contextlib.AbstractContextManager[Proc]:
    return spawn(
        "qfsitl.apps.telemetry_tools", "record", "--out", str(out),
        "--zenoh-connect", ",".join(map(str, ports)), *extra,
    )  # fmt: skip


def synthetic(port: int, *args: str) -> contextlib.AbstractContextManager[Proc]:
    return spawn(
        "qfsitl.telemetry.synthetic", "--zenoh-listen", str(port), "--zenoh-connect", "",
        "--vehicle", "v0", "--source", "synthetic", *args,
    )  # fmt: skip


def mcap_counts(path: Path) -> dict[str, int]:
    """Messages per telemetry channel topic, from the file's own summary (the Foxglove scene
    channels the recorder adds, ``qfsitl/<vehicle>/foxglove/...``, left out)."""
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None and summary.statistics is not None
    by_id = summary.statistics.channel_message_counts
    return {summary.channels[cid].topic: n for cid, n in by_id.items()
            if "/foxglove/" not in summary.channels[cid].topic}


@pytest.mark.sitl
def test_recording_loses_no_sample(tmp_path: Path) -> None:
    out, csv_dir = tmp_path / "run.mcap", tmp_path / "csv"
    port, n = free_port(), 400
    with recorder(out, port, extra=("--csv", str(csv_dir))) as rec:
        rec.wait_line("recording", stream="stderr")
        with synthetic(port, "--count", str(n), "--rate", "0", "--wait-subscribers", "20") as pub:
            assert pub.json_phase("ready")["matched"]
            done = pub.json_phase("done")
            assert pub.popen.wait(TIMEOUT_S) == 0
        assert done["flushed"] and not any(done["dropped"].values())
        time.sleep(1.0)  # samples in flight on the loopback link
        assert rec.stop(signal.SIGINT) == 0
        summary = rec.wait_line("undecodable")
    assert ", 0 missing" in summary and " 0 undecodable" in summary

    published = {topics.key("v0", t): c for t, c in done["counts"].items()}
    assert published == dict.fromkeys(published, n)
    assert mcap_counts(out) == published

    rec_data = read_recording(str(out))
    for topic, samples in rec_data.items():
        assert [s["seq"] for s in samples] == list(range(n)), topic
    # Payloads validate against the JSON Schema stored in the file itself; the Foxglove scene
    # channels the recorder derives are protobuf (validated in tests/test_foxglove.py).
    # (jsonschema-rs, one validator per stored schema: jsonschema.validate checked the schema
    # again for every message, 10 s of CPU)
    validators: dict[int, Any] = {}
    with open(out, "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            assert schema is not None
            if f"/{topics.FOXGLOVE_PREFIX}" in channel.topic:
                assert channel.message_encoding == "protobuf", channel.topic
                continue
            assert channel.message_encoding == "json", channel.topic
            if schema.id not in validators:
                stored = json.loads(schema.data)
                jsonschema.Draft202012Validator.check_schema(stored)
                validators[schema.id] = jsonschema_rs.validator_for(stored)
            errors = [e.message for e in validators[schema.id].iter_errors(
                json.loads(message.data))]
            assert not errors, (channel.topic, errors[:3])
    state_csv = (csv_dir / "qfsitl_v0_state.csv").read_text().splitlines()
    assert len(state_csv) == n + 1 and "pos_m_x" in state_csv[0]


@pytest.mark.sitl
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_during_recording_leaves_valid_mcap(tmp_path: Path, sig: int) -> None:
    out, port = tmp_path / "run.mcap", free_port()
    with recorder(out, port) as rec:
        rec.wait_line("recording", stream="stderr")
        with synthetic(port, "--count", "3000", "--rate", "200", "--wait-subscribers", "20") as pub:
            pub.json_phase("ready")
            time.sleep(1.5)  # mid-recording
            assert rec.stop(sig) == 0
            rec.wait_line("undecodable")
            pub.stop(signal.SIGTERM)
    counts = mcap_counts(out)  # summary section present: file was finalized
    assert set(counts) == {topics.key("v0", t) for t in topics.TOPICS}
    assert all(c > 10 for c in counts.values()), counts
    for topic, samples in read_recording(str(out)).items():
        seqs = [s["seq"] for s in samples]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), f"gap in {topic}"


def _run_with_subscriber(port: int, stall: bool, n: int) -> tuple[dict[str, Any], int]:
    """Publish ``n`` samples per topic to an in-test subscriber that may stall.

    Returns the publisher's "published" report and the samples the subscriber finally got.
    """
    release = threading.Event()
    received: list[int] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        if stall:
            release.wait(3.0)  # below zenoh's 5 s block-before-close limit
        with lock:
            received.extend([1] * len(codec.decode_samples(sample.payload.to_bytes())))

    sub_session = session.open_session(listen_port=None, connect_ports=[port])
    try:
        sub = sub_session.declare_subscriber("qfsitl/v0/**", on_sample)
        with synthetic(port, "--count", str(n), "--rate", "0", "--wait-subscribers", "20") as pub:
            assert pub.json_phase("ready")["matched"]
            report = pub.json_phase("published")
            got_while_publishing = len(received)
            release.set()
            done = pub.json_phase("done")
            assert pub.popen.wait(TIMEOUT_S) == 0
        total = n * len(topics.TOPICS)
        deadline = time.monotonic() + TIMEOUT_S
        while len(received) < total and time.monotonic() < deadline:
            time.sleep(0.05)
        sub.undeclare()
    finally:
        release.set()
        sub_session.close()
    assert done["flushed"] and done["counts"] == dict.fromkeys(topics.TOPICS, n)
    if stall:
        assert got_while_publishing <= 1  # the subscriber really was stuck meanwhile
    return report, len(received)


@pytest.mark.sitl
def test_stalled_subscriber_does_not_slow_the_publisher() -> None:
    n = 300
    total = n * len(topics.TOPICS)
    free, free_got = _run_with_subscriber(free_port(), stall=False, n=n)
    stalled, stalled_got = _run_with_subscriber(free_port(), stall=True, n=n)
    for report in (free, stalled):
        # Every publish() call was accepted: the queue never filled, nothing dropped.
        assert report["refused"] == 0 and not any(report["dropped"].values())
        assert report["queue_high_water"] < report["queue_size"]
    assert free_got == total and stalled_got == total  # BLOCK: the stall lost nothing
    ratio = stalled["mean_publish_s"] / free["mean_publish_s"]
    print(
        f"mean publish(): free {free['mean_publish_s'] * 1e6:.1f} us, "
        f"stalled {stalled['mean_publish_s'] * 1e6:.1f} us (ratio {ratio:.2f})"
    )


@pytest.mark.sitl
def test_monitor_once_after_shows_vehicle() -> None:
    port = free_port()
    with synthetic(port, "--count", "2000", "--rate", "200") as pub:
        pub.json_phase("ready")
        with spawn("qfsitl.apps.telemetry_tools", "monitor", "--zenoh-connect", str(port),
                   "--once-after", "2") as mon:
            assert mon.popen.wait(TIMEOUT_S) == 0
            time.sleep(0.2)
            text = "".join(mon.seen["stdout"])
        pub.stop(signal.SIGTERM)
    assert "vehicle v0" in text and "err vs ideal" in text and "synthetic event" in text
    assert "\x1b" not in text


@pytest.mark.sitl
def test_router_relays_between_clients() -> None:
    port = free_port()
    with spawn("qfsitl.apps.telemetry_tools", "router", "--port", str(port)) as router:
        router.wait_line("listening", stream="stderr")
        a = session.open_session(connect_ports=[port], mode="client")
        b = session.open_session(connect_ports=[port], mode="client")
        try:
            got = relay_once(a, b, "qfsitl/v0/events", b'{"kind": "info"}')
        finally:
            a.close()
            b.close()
        assert got == [b'{"kind": "info"}']
        assert router.stop(signal.SIGTERM) == 0
