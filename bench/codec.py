"""Pack and parse cost per frame of the lockstep's messages: pymavlink beside the lean path,
and the lean path signed (as with ``--signing-key``) beside unsigned.

Run: ``.venv/bin/python bench/codec.py [--frames N | --smoke]``. Rounds alternate between the cases,
so a load on the machine hits all alike; the ratios are the figures to read.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink import lean, signing
from qfsitl.mavlink.codec import MavCodec

COV = [math.nan] + [0.0] * 20
NED = mavlink.MAV_FRAME_LOCAL_NED


def _messages() -> dict[str, mavlink.MAVLink_message]:
    return {
        "ODOMETRY": mavlink.MAVLink_odometry_message(
            1_234_567, NED, NED, 1.0, -2.0, -3.0, [0.99, 0.01, -0.02, 0.1], 0.1, 0.2, -0.3,
            0.01, 0.02, 0.5, COV, COV, 0, mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100),
        "HIL_STATE_QUATERNION": mavlink.MAVLink_hil_state_quaternion_message(
            1_234_567, [0.99, 0.01, -0.02, 0.1], 0.1, -0.2, 0.3,
            473977420, 85455940, 498000, 120, -35, -10, 0, 125, 12, -3, -1000),
        "HIL_ACTUATOR_CONTROLS": mavlink.MAVLink_hil_actuator_controls_message(
            1_234_567, [0.51, 0.52, 0.49, 0.5] + [0.0] * 12, 128, 0),
    }


def _time_us(fn: Callable[[], object], n: int) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1e6


def bench_one(msg: mavlink.MAVLink_message, n: int, rounds: int) -> dict[str, float]:
    """Median µs per frame of one message: pack and parse, pymavlink and lean."""
    layout = lean.LAYOUTS[msg.id]
    mav = mavlink.MAVLink(None, 1, 1)
    frame = msg.pack(mav)
    values = lean.message_values(layout, msg)
    codec = MavCodec()
    key = bytes(32)
    signer = mavlink.MAVLink(None, 1, 1)
    signing.enable(signer.signing, key, 0)
    signed_frame = msg.pack(signer)
    checker = MavCodec()
    checker.enable_signing(key, 0, signing.SigningStreams())
    streams = checker.check.streams.last

    def parse_signed() -> object:
        streams.clear()  # the same frame each time: not a replay for the bench
        return checker.decode(signed_frame)

    cases: dict[str, Callable[[], object]] = {
        "pack_pymavlink": lambda: msg.pack(mav),
        "pack_lean": lambda: lean.pack(mav, layout, *values),
        "parse_pymavlink": lambda: codec._decode_pymavlink(frame),
        "parse_lean": lambda: codec.decode(frame),
        "pack_signed": lambda: lean.pack(signer, layout, *values),
        "parse_signed": parse_signed,
    }
    samples: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(rounds):
        for k, fn in cases.items():
            samples[k].append(_time_us(fn, n))
    return {k: statistics.median(v) for k, v in samples.items()}


def bench(n: int = 3000, rounds: int = 5) -> dict[str, dict[str, float]]:
    """Median µs per frame, per message: pack and parse, pymavlink and lean."""
    return {name: bench_one(msg, n, rounds) for name, msg in _messages().items()}


def main(n: int) -> None:
    """Print the table."""
    print(f"{'message':<24}{'pack pymavlink':>15}{'pack lean':>11}{'ratio':>7}"
          f"{'parse pymavlink':>17}{'parse lean':>12}{'ratio':>7}   (µs per frame, medians)")
    results = bench(n)
    for name, r in results.items():
        print(f"{name:<24}{r['pack_pymavlink']:>15.1f}{r['pack_lean']:>11.1f}"
              f"{r['pack_pymavlink'] / r['pack_lean']:>6.1f}×{r['parse_pymavlink']:>17.1f}"
              f"{r['parse_lean']:>12.1f}{r['parse_pymavlink'] / r['parse_lean']:>6.1f}×")
    print(f"\n{'signed (lean)':<24}{'pack':>15}{'vs unsigned':>12}{'parse+check':>17}"
          f"{'vs unsigned':>12}")
    for name, r in results.items():
        print(f"{name:<24}{r['pack_signed']:>15.1f}{r['pack_signed'] / r['pack_lean']:>11.1f}×"
              f"{r['parse_signed']:>17.1f}{r['parse_signed'] / r['parse_lean']:>11.1f}×")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=3000, help="frames per message (3000)")
    ap.add_argument("--smoke", action="store_true", help="50 frames: checks the bench runs")
    args = ap.parse_args()
    main(50 if args.smoke else max(1, args.frames))
