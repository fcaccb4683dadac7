"""pymavlink's pack and parse cost per frame for the hot-path messages.

Run: ``.venv/bin/python bench/codec.py [N]``.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.codec import MavCodec

MAVLinkMessage = mavlink.MAVLink_message


def _sample_messages() -> list[MAVLinkMessage]:
    """The two hot-path messages of the vehicle <-> offboard link."""
    hil_state = mavlink.MAVLink_hil_state_quaternion_message(
        1_234_567, [0.99, 0.01, -0.02, 0.1], 0.1, -0.2, 0.3,
        473977420, 85455940, 498000, 120, -35, -10, 0, 125, 12, -3, -1000,
    )  # fmt: skip
    actuators = mavlink.MAVLink_hil_actuator_controls_message(
        1_234_567, [0.51, 0.52, 0.49, 0.5] + [0.0] * 12, 0, 0
    )
    return [hil_state, actuators]


def bench_codec(n: int = 5000, out: Callable[[str], None] | None = print) -> dict[str, float]:
    """Measure pack and parse cost per frame [us] for the hot-path messages.

    Returns ``{"pack_us": ..., "parse_us": ..., "parse2_us": ...}`` where ``parse2_us`` is the
    cost per frame when two frames share a datagram. Prints a line unless ``out`` is None.
    """
    codec = MavCodec()
    msgs = _sample_messages()
    t0 = time.perf_counter()
    frames: list[bytes] = []
    for i in range(n):
        frames.append(codec.pack(msgs[i & 1]))
    pack_us = (time.perf_counter() - t0) / n * 1e6
    rx = MavCodec()
    t0 = time.perf_counter()
    for f in frames:
        rx.decode(f)
    parse_us = (time.perf_counter() - t0) / n * 1e6
    pairs = [frames[i] + frames[i + 1] for i in range(0, n - 1, 2)]
    t0 = time.perf_counter()
    for p in pairs:
        rx.decode(p)
    parse2_us = (time.perf_counter() - t0) / (2 * len(pairs)) * 1e6
    if rx.counters["decoded"] != n + 2 * len(pairs):
        raise RuntimeError(f"bench decode lost frames: {rx.counters}")
    result = {"pack_us": pack_us, "parse_us": parse_us, "parse2_us": parse2_us}
    if out is not None:
        out(
            f"pymavlink codec, {n} frames: pack {pack_us:.1f} us/frame, "
            f"parse {parse_us:.1f} us/frame (1 per datagram), "
            f"{parse2_us:.1f} us/frame (2 per datagram)"
        )
    return result


if __name__ == "__main__":
    bench_codec(int(sys.argv[1]) if len(sys.argv) > 1 else 5000)
