"""Bad input to ``qfsitl foxglove``: viewers sending garbage, unknown subscriptions or huge
frames get the protocol's error status (or, for a frame over the SDK's 16 MiB limit, are
disconnected), alone: another viewer keeps receiving every message. Bad zenoh payloads are
counted, never relayed, never fatal."""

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
        assert statuses and statuses[0]["level"] == ERROR, (case, result[case])
    assert "987654" in result["unknown_channel"]["statuses"][0]["message"]
    huge = result["huge_frame"]
    assert huge["byServer"] and huge["openMs"] < 2000, huge  # disconnected, not waited out
    got = json.loads(seen.read_text())["messages"]["qfsitl/q/state"]["samples"]
    assert [s["pos_m"][0] for s in got] == [float(i) for i in range(1, 101)]
    assert relay.invalid == 5  # an undecodable payload, a bad key, three non-objects
