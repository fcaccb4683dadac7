"""The Foxglove guard's check of a viewer's frames (qfsitl/telemetry/foxglove_guard.py), in
process: what passes to the SDK and what ends the viewer's connection, with which reason. The
guard as a server, with Foxglove's own client and bad viewers: tests/test_foxglove_input.py."""

from __future__ import annotations

import json
import socket

import pytest

from qfsitl.mavlink.ports import LOOPBACK
from qfsitl.telemetry.foxglove_guard import (
    BINARY_CAPABILITY,
    CLIENT_OPS,
    ERROR,
    REFUSALS,
    FoxgloveGuard,
    Viewer,
    ViewerError,
    status_error,
)


def told(*messages: dict) -> Viewer:
    """A viewer that heard the server's ``messages``."""
    v = Viewer()
    for m in messages:
        v.heard(json.dumps(m))
    return v


INFO = {"op": "serverInfo", "name": "qfsitl", "capabilities": []}
ADVERTISE = {"op": "advertise", "channels": [{"id": 1, "topic": "a"}, {"id": 2, "topic": "b"}]}


def sub(*pairs: tuple[int, int]) -> str:
    return json.dumps({"op": "subscribe",
                       "subscriptions": [{"id": i, "channelId": c} for i, c in pairs]})


def unsub(*ids: int) -> str:
    return json.dumps({"op": "unsubscribe", "subscriptionIds": list(ids)})


def refusal(v: Viewer, frame: str | bytes) -> str:
    with pytest.raises(ViewerError) as exc:
        v.check(frame)
    assert exc.value.reason in REFUSALS
    return exc.value.reason


def test_a_viewer_may_subscribe_to_advertised_channels_and_unsubscribe_its_own():
    v = told(INFO, ADVERTISE)
    v.check(sub((10, 1), (11, 2)))
    v.check(unsub(10))
    v.check(sub((10, 1)))  # a subscription id is free again once unsubscribed
    v.check(unsub(10, 11))
    assert v.subscriptions == set()


def test_a_channel_once_advertised_stays_known_so_a_late_subscribe_passes_to_the_sdk():
    v = told(INFO, ADVERTISE, {"op": "unadvertise", "channelIds": [2]})
    v.check(sub((5, 2)))  # the SDK answers it with its own status, the viewer stays


@pytest.mark.parametrize("op", sorted(CLIENT_OPS - {"subscribe", "unsubscribe"}))
def test_every_other_client_op_of_the_protocol_passes(op):
    told(INFO).check(json.dumps({"op": op}))


@pytest.mark.parametrize(("frame", "reason"), [
    ("this is not JSON {", "not_json"),
    ("[1, 2]", "not_json"),
    ('{"no": "op"}', "not_json"),
    ('{"op": 3}', "not_json"),
    ('{"op": "frobnicate"}', "unknown_op"),
    ('{"op": "serverInfo"}', "unknown_op"),  # a server's op, not a client's
    (sub((1, 987654)), "unknown_channel"),
    (sub((1, 1), (2, 987654)), "unknown_channel"),
    (unsub(424242), "unknown_subscription"),
    ('{"op": "subscribe"}', "malformed"),
    ('{"op": "subscribe", "subscriptions": [{"id": "x", "channelId": 1}]}', "malformed"),
    ('{"op": "subscribe", "subscriptions": [{"id": true, "channelId": 1}]}', "malformed"),
    ('{"op": "unsubscribe", "subscriptionIds": 7}', "malformed"),
    (b"", "binary"),
    (b"\x01\x00\x00\x00\x01payload", "binary"),  # client message data: no clientPublish
    (b"\x02", "binary"),
    (b"\xff\x01", "binary"),
])
def test_garbage_is_refused_with_its_reason(frame, reason):
    v = told(INFO, ADVERTISE)
    assert refusal(v, frame) == reason


def test_a_binary_opcode_passes_only_where_the_server_offered_its_capability():
    for opcode, capability in BINARY_CAPABILITY.items():
        frame = bytes([opcode, 0, 0, 0, 0])
        assert refusal(told(INFO), frame) == "binary"
        told({**INFO, "capabilities": [capability]}).check(frame)


def test_the_servers_garbage_changes_nothing():
    v = told(INFO, ADVERTISE)
    for text in ("not json", "[]", '{"op": "advertise"}', '{"op": "advertise", "channels": 1}'):
        v.heard(text)
    assert v.channels == {1, 2}


def test_the_refusal_is_the_protocols_error_status():
    msg = json.loads(status_error("unknown op 'x'"))
    assert msg["op"] == "status" and msg["level"] == ERROR == 2
    assert "unknown op 'x'" in msg["message"]


def test_a_taken_port_is_refused_with_the_reason():
    with socket.socket() as taken:
        taken.bind((LOOPBACK, 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(RuntimeError, match=f"{LOOPBACK}:{port}"):
            FoxgloveGuard(port + 1, port)
