"""Bad input to ``qfsitl foxglove``: a misbehaving viewer gets the protocol's error ``status``
and is disconnected, alone, while another viewer (Foxglove's own client) keeps receiving every
message; bad zenoh payloads are counted, never relayed, never fatal.

foxglove-sdk 0.30.3 (the newest release) answers garbage with an error status and keeps the
connection, ignores an unsubscribe of an unknown subscription, and cannot close one client
(its Rust server: ``rust/foxglove/src/websocket/connected_client.rs``, ``handle_message``,
``on_subscribe``, ``on_unsubscribe``); the guard in front of it
(:mod:`qfsitl.telemetry.foxglove_guard`) drops such viewers. Without the guard every case
below stays connected (and an unknown unsubscribe gets no status), so this test fails.
"""

from __future__ import annotations

import asyncio
import json
import signal
import subprocess
import time
from pathlib import Path

import pytest
import zenoh
from websockets.asyncio.client import connect
from websockets.exceptions import InvalidStatus

from qfsitl.mavlink.ports import ws_url
from qfsitl.runtime.ports import free_tcp_ports
from qfsitl.telemetry.foxglove_guard import ERROR, REFUSALS
from qfsitl.telemetry.foxglove_server import FoxgloveRelay
from qfsitl.telemetry.session import loopback_config
from tests.node_tools import install_node_packages, node_command
from tests.sitl import process

#: tier (see pyproject.toml): the Foxglove server and bad viewers as processes
pytestmark = pytest.mark.sitl

INVALID_DATA, POLICY_VIOLATION, MESSAGE_TOO_BIG = 1007, 1008, 1009  # RFC 6455 close codes
#: each case of tests/node/bad_viewer.cjs -> the guard's refusal and the close code it sends
CASES = {"garbage_text": ("not_json", POLICY_VIOLATION),
         "garbage_binary": ("binary", POLICY_VIOLATION),
         "unknown_channel": ("unknown_channel", POLICY_VIOLATION),
         "huge_frame": ("too_big", MESSAGE_TOO_BIG),
         "unknown_op": ("unknown_op", POLICY_VIOLATION),
         "unknown_subscription": ("unknown_subscription", POLICY_VIOLATION),
         "invalid_utf8": ("bad_frame", INVALID_DATA)}
PER_CASE = 20  # samples published after each bad viewer
LIVENESS_S = 60.0  # how long a stuck viewer is waited for before the test fails (no timing)


def state(i: int) -> bytes:
    return json.dumps({"schema": "qfsitl.state", "t_sim_s": i * 0.1, "t_wall_s": 1e9 + i,
                       "pos_m": [float(i), 0.0, 1.0], "quat_wxyz": [1.0, 0.0, 0.0, 0.0]}
                      ).encode()


@pytest.fixture
def relay():
    zs = zenoh.open(loopback_config(None, []))
    (port,) = free_tcp_ports(1)
    r = FoxgloveRelay(zs, port, arm_length_m=0.25)
    try:
        yield r
    finally:
        r.close()
        zs.close()


def state_samples(viewer: subprocess.Popen, seen: Path) -> list[dict]:
    """The good viewer's ``state`` samples so far (it writes them on SIGUSR1)."""
    before = seen.stat().st_mtime_ns if seen.exists() else None
    viewer.send_signal(signal.SIGUSR1)
    limit = time.monotonic() + LIVENESS_S
    while (not seen.exists() or seen.stat().st_mtime_ns == before) and time.monotonic() < limit:
        time.sleep(0.05)
    messages = json.loads(seen.read_text())["messages"]
    return messages.get("qfsitl/q/state", {"samples": []})["samples"]


def wait_for_samples(viewer: subprocess.Popen, seen: Path, n: int) -> list[dict]:
    """The good viewer's samples once it holds ``n`` (or what it holds when it stops growing)."""
    limit = time.monotonic() + LIVENESS_S
    got = state_samples(viewer, seen)
    while len(got) < n and time.monotonic() < limit:
        time.sleep(0.1)
        got = state_samples(viewer, seen)
    return got


def test_each_bad_viewer_gets_an_error_status_and_is_dropped_alone(relay, tmp_path,
                                                                   monkeypatch):
    monkeypatch.setenv("NODE_PATH", install_node_packages())
    url = ws_url(relay.port)
    relay.relay("qfsitl/q/state", state(0))  # the vehicle's channels are advertised
    seen = tmp_path / "good.json"
    sent = 0
    with process(node_command("foxglove_viewer.cjs", url, str(seen)), tmp_path / "good.log",
                 ready="viewer ready") as good:
        limit = time.monotonic() + LIVENESS_S
        raw = relay._raw["qfsitl/q/state"]
        while not raw.has_sinks() and time.monotonic() < limit:
            time.sleep(0.05)
        assert raw.has_sinks()
        for case, (_, code) in CASES.items():
            bad = subprocess.run(node_command("bad_viewer.cjs", url, case), capture_output=True,
                                 text=True, timeout=120, check=True)
            result = json.loads(bad.stdout)[case]
            assert [s["level"] for s in result["statuses"]] == [ERROR], (case, result)
            assert result["byServer"] and result["closed"] == code, (case, result)
            for _ in range(PER_CASE):
                sent += 1
                relay.relay("qfsitl/q/state", state(sent))
            got = wait_for_samples(good, seen, sent)
            assert len(got) == sent, (case, len(got), sent)  # kept receiving, missed none
            assert good.poll() is None
        relay.relay("qfsitl/q/state", b"\xff not json")  # bad payloads: counted only
        relay.relay("not-qfsitl/x", state(0))
        relay.relay("qfsitl/q/state", b"[1, 2, 3]")
        got = wait_for_samples(good, seen, sent)
    assert [s["pos_m"][0] for s in got] == [float(i) for i in range(1, sent + 1)]
    assert relay.invalid == 5  # an undecodable payload, a bad key, three non-objects
    assert dict(relay.guard.refused) == {"too_big": 1, "bad_frame": 1, "not_json": 1,
                                         "unknown_op": 1, "unknown_channel": 1,
                                         "unknown_subscription": 1, "binary": 1}
    assert set(relay.guard.refused) <= set(REFUSALS)


def test_the_subprotocol_passes_through_unchanged(relay):
    """The guard offers the SDK what the viewer offered: ``foxglove.sdk.v1`` is selected,
    and ``foxglove.websocket.v1``, which the SDK refuses, gets the SDK's HTTP 400."""
    async def selected(protocol: str) -> str | int | None:
        try:
            async with connect(ws_url(relay.port), subprotocols=[protocol]) as ws:
                info = json.loads(await ws.recv())
                assert info["op"] == "serverInfo"
                return ws.subprotocol
        except InvalidStatus as exc:
            return exc.response.status_code

    assert asyncio.run(selected("foxglove.sdk.v1")) == "foxglove.sdk.v1"
    assert asyncio.run(selected("foxglove.websocket.v1")) == 400
    assert relay.guard.refused == {}
