"""What the Foxglove guard costs per message: one viewer receiving state samples from
foxglove-sdk's server directly, then through the guard (qfsitl/telemetry/foxglove_guard.py).

    python bench/foxglove_guard.py [--messages 20000] [--repeat 3] [--smoke]

In one process (the SDK's server, the guard and a websockets viewer), CPU time of the whole
process per message received [µs], best of ``--repeat``; the difference is the guard's. Used by
bench/telemetry.py beside its lockstep flights with a viewer attached.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import foxglove  # noqa: E402
from websockets.asyncio.client import connect  # noqa: E402

from qfsitl.mavlink.ports import LOOPBACK, ws_url  # noqa: E402
from qfsitl.telemetry import topics  # noqa: E402
from qfsitl.telemetry.codec import encode  # noqa: E402
from qfsitl.telemetry.foxglove_guard import FoxgloveGuard  # noqa: E402
from qfsitl.telemetry.synthetic import synthetic_fields  # noqa: E402

SUBPROTOCOL = "foxglove.sdk.v1"  # the only one foxglove-sdk 0.30 accepts


async def _receive(port: int, channel: foxglove.Channel, payload: bytes, n: int) -> float:
    """CPU time of this process per message [µs] while one viewer on ``port`` receives ``n``."""
    async with connect(ws_url(port), subprotocols=[SUBPROTOCOL], compression=None,
                       max_size=None) as ws:
        while True:
            msg = json.loads(await ws.recv())
            if msg["op"] == "advertise":
                break
        cid = msg["channels"][0]["id"]
        await ws.send(json.dumps({"op": "subscribe",
                                  "subscriptions": [{"id": 1, "channelId": cid}]}))
        while not channel.has_sinks():
            await asyncio.sleep(0.01)
        t0 = time.process_time()
        for _ in range(n):
            channel.log(payload)
        got = 0
        while got < n:
            if isinstance(await ws.recv(), bytes):
                got += 1
        cpu_us = (time.process_time() - t0) / n * 1e6
    while channel.has_sinks():  # the server saw the viewer go
        await asyncio.sleep(0.01)
    return cpu_us


def guard_cost(messages: int = 20000, repeat: int = 3) -> tuple[float, float]:
    """CPU per message [µs] to one viewer, directly and through the guard (best of ``repeat``)."""
    context = foxglove.Context()
    server = foxglove.start_server(name="bench", host=LOOPBACK, port=0, context=context,
                                   message_backlog_size=messages + 100)
    guard = FoxgloveGuard(server.port, 0)
    t = topics.TOPICS["state"]
    channel = foxglove.Channel(topics.key("bench", "state"), schema=topics.json_schema("state"),
                               message_encoding="json", context=context)
    payload = encode({"schema": t.schema, "version": t.version, "seq": 1, "t_sim_s": 0.004,
                      "t_wall_s": 1.7e9, "vehicle": "bench", "source": "vehicle",
                      **synthetic_fields("state", 0.004)})
    try:
        direct = min(asyncio.run(_receive(server.port, channel, payload, messages))
                     for _ in range(repeat))
        guarded = min(asyncio.run(_receive(guard.port, channel, payload, messages))
                      for _ in range(repeat))
    finally:
        guard.close()
        server.stop()
    return direct, guarded


def main(argv: list[str] | None = None) -> int:
    """Print the CPU per message, direct and through the guard."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--messages", type=int, default=20000, help="state samples per run")
    p.add_argument("--repeat", type=int, default=3, help="runs of each (best reported)")
    p.add_argument("--smoke", action="store_true",
                   help="tiny size: 500 messages, one run (checks the bench runs)")
    args = p.parse_args(argv)
    if args.smoke:
        args.messages, args.repeat = 500, 1
    print(guard_line(*guard_cost(args.messages, args.repeat)))
    return 0


def guard_line(direct_us: float, guarded_us: float) -> str:
    """The printed result."""
    return (f"foxglove guard: {direct_us:.1f} us CPU per message to one viewer direct, "
            f"{guarded_us:.1f} us through the guard: {guarded_us - direct_us:.1f} us each")


if __name__ == "__main__":
    sys.exit(main())
