"""Bad input to ``qfsitl foxglove``: what foxglove-sdk's server does with a misbehaving viewer,
alone, while another viewer keeps receiving every message. Bad zenoh payloads are counted,
never relayed, never fatal.

The SDK (foxglove-sdk 0.30.3, the newest release; its Rust server, read in the sdist's
``rust/foxglove/src/websocket/connected_client.rs`` ``handle_message`` and
``connected_client/poller.rs`` ``Poller::run``) answers a message it cannot parse, or a
subscription to an unknown channel, with an error ``status`` on that connection and keeps the
connection open: it disconnects a client only when the client closes, the server stops, its
backlog overflows, or the WebSocket layer fails (a message over tungstenite's 16 MiB limit).
Neither Rust nor Python exposes a way to close one client. So a garbage viewer gets the
protocol's error status but is not dropped (docs/telemetry.md, "Bad input from a viewer"); the
test pins that, so that an SDK that starts dropping such viewers shows up here.
"""

from __future__ import annotations

import json
import subprocess
import time

import pytest
import zenoh

from qfsitl.mavlink.ports import ws_url
from qfsitl.runtime.ports import free_tcp_ports
from qfsitl.telemetry.foxglove_server import FoxgloveRelay
from qfsitl.telemetry.session import loopback_config
from tests.node_tools import install_node_packages, node_command
from tests.sitl import process, wait_for_text

#: tier (see pyproject.toml): the Foxglove server and bad viewers as processes
pytestmark = pytest.mark.sitl

ERROR = 2  # the protocol's status level "error"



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


def test_bad_viewers_get_error_statuses_and_the_good_viewer_is_untouched(relay, tmp_path,
                                                                         monkeypatch):
    monkeypatch.setenv("NODE_PATH", install_node_packages())
    url = ws_url(relay.port)
    relay.relay("qfsitl/q/state", state(0))  # the vehicle's channels are advertised
    seen = tmp_path / "good.json"
    with process(node_command("foxglove_viewer.cjs", url, str(seen)), tmp_path / "good.log",
                 ready="viewer ready") as good:
        limit = time.monotonic() + 10
        raw = relay._raw["qfsitl/q/state"]
        while not raw.has_sinks() and time.monotonic() < limit:
            time.sleep(0.05)
        assert raw.has_sinks()
        bad = subprocess.run(node_command("bad_viewer.cjs", url), capture_output=True,
                             text=True, timeout=120, check=True)
        for i in range(1, 101):
            relay.relay("qfsitl/q/state", state(i))
        relay.relay("qfsitl/q/state", b"\xff not json")  # bad payloads: counted only
        relay.relay("not-qfsitl/x", state(0))
        relay.relay("qfsitl/q/state", b"[1, 2, 3]")
        time.sleep(1.0)
        assert good.poll() is None
    wait_for_text(tmp_path / "good.log", "viewer ready", 1)
    result = json.loads(bad.stdout)
    for case in ("garbage_text", "unknown_op", "unknown_channel", "garbage_binary"):
        statuses = result[case]["statuses"]
        assert [s["level"] for s in statuses] == [ERROR], (case, result[case])
        assert not result[case]["byServer"], (case, result[case])  # kept: the SDK's limit
    assert "987654" in result["unknown_channel"]["statuses"][0]["message"]
    assert "Invalid message" in result["garbage_text"]["statuses"][0]["message"]
    # an unsubscribe of a subscription id never made: ignored, without a status
    assert result["unknown_subscription"] == {**result["unknown_subscription"],
                                              "statuses": [], "byServer": False}
    huge = result["huge_frame"]  # over the WebSocket layer's limit: dropped, without a status
    assert huge["byServer"] and huge["statuses"] == [], huge  # before the viewer gave up
    got = json.loads(seen.read_text())["messages"]["qfsitl/q/state"]["samples"]
    assert [s["pos_m"][0] for s in got] == [float(i) for i in range(1, 101)]
    assert relay.invalid == 5  # an undecodable payload, a bad key, three non-objects
