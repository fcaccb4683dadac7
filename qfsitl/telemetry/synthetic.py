"""Synthetic telemetry publisher for tests and benchmarks (no vehicle needed).

``python -m qfsitl.telemetry.synthetic --count N [--rate HZ]`` publishes N samples of every
topic (a slow helix, so the monitor shows something sensible) and prints JSON lines on
stdout: ``{"phase": "ready"}`` once the session is open, ``{"phase": "published", ...}``
after the publish loop (time spent inside ``publish()``, before flushing) and
``{"phase": "done", "counts": {...}, ...}`` at exit.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any

from qfsitl.telemetry import session, topics
from qfsitl.telemetry.publisher import TelemetryPublisher

ROUTE_SETTLE_S = 0.2  # wait after the subscribers matched, before the first sample


def synthetic_fields(topic: str, t: float) -> dict[str, Any]:
    """Plausible fields of ``topic`` at simulated time ``t`` [s] (a helix of radius 2 m)."""
    w = 0.5
    c, s = math.cos(w * t), math.sin(w * t)
    pos = [2 * c, 2 * s, 1.0 + 0.1 * t]
    vel = [-2 * w * s, 2 * w * c, 0.1]
    acc = [-2 * w * w * c, -2 * w * w * s, 0.0]
    psi = 0.1 * t
    euler = [0.02 * s, -0.02 * c, psi]
    if topic == "state":
        return {
            "pos_m": pos,
            "vel_m_s": vel,
            "quat_wxyz": [math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2)],
            "euler_rad": euler,
            "omega_body_rad_s": [0.01 * c, 0.01 * s, 0.1],
            "rotor_rad_s": [400.0, 401.0, 399.0, 400.5],
            "on_ground": False,
        }
    if topic == "sensors":
        return {
            "pos_m": pos,
            "vel_m_s": vel,
            "euler_rad": euler,
            "omega_body_rad_s": [0.01 * c, 0.01 * s, 0.1],
        }
    if topic == "reference":
        return {
            "pos_m": pos,
            "vel_m_s": vel,
            "acc_m_s2": acc,
            "psi_rad": psi,
            "psi_rate_rad_s": 0.1,
            "psi_acc_rad_s2": 0.0,
        }
    if topic == "ideal":
        return {"pos_m": [p + 0.01 for p in pos]}
    if topic == "control":
        return {
            "v_m_s2": acc,
            "u": [14.7, 0.01, -0.01, 0.001],
            "omega_cmd_rad_s": [400.0, 401.0, 399.0, 400.5],
            "attitude_target_euler_rad": euler,
            "thrust_n": 14.7,
        }
    if topic == "events":
        return {"kind": "info", "text": f"synthetic event at t={t:.3f} s"}
    if topic == "status":
        return {"rates_hz": {"state": 100.0}, "counters": {"published": 1}, "link": {"ok": True}}
    raise KeyError(topic)


def _emit(obj: dict[str, Any]) -> None:
    print(json.dumps(obj), flush=True)


def main(argv: list[str] | None = None) -> int:
    """Publish ``--count`` samples of each topic and report counters as JSON lines."""
    p = argparse.ArgumentParser(prog="python -m qfsitl.telemetry.synthetic", description=__doc__)
    p.add_argument("--count", type=int, default=100, help="samples per topic")
    p.add_argument("--rate", type=float, default=100.0, help="loops per second; 0: no pause")
    p.add_argument("--vehicle", default="synthetic")
    p.add_argument("--source", default="synthetic")
    p.add_argument("--topics", default=",".join(topics.TOPICS), help="comma-separated")
    p.add_argument("--queue-size", type=int, default=100_000)
    p.add_argument(
        "--wait-subscribers",
        type=float,
        default=0.0,
        metavar="S",
        help="wait up to S seconds for a subscriber on every topic first",
    )
    p.add_argument("--flush-timeout", type=float, default=30.0, metavar="S")
    session.add_zenoh_args(p)
    args = p.parse_args(argv)
    names = [t for t in args.topics.split(",") if t]
    zs = session.session_from_args(args, "vehicle")
    try:
        pub = TelemetryPublisher(zs, args.vehicle, args.source, queue_size=args.queue_size)
        matched = pub.wait_for_subscribers(args.wait_subscribers, names)
        if matched:  # zenoh may report the match before every route is in place (seen
            time.sleep(ROUTE_SETTLE_S)  # once in CI: whole topics lost right after it)
        _emit({"phase": "ready", "matched": matched})
        period = 1.0 / args.rate if args.rate > 0 else 0.0
        fields = {t: synthetic_fields(t, 0.0) for t in names}
        in_publish = 0.0
        worst = 0.0
        refused = 0
        start = time.perf_counter()
        for i in range(args.count):
            t_sim = i * (period or 0.01)
            for name in names:
                # paced runs move along the helix; unpaced (benchmark) runs reuse one sample
                f = synthetic_fields(name, t_sim) if period else dict(fields[name])
                if name == "events":
                    f["text"] = f"synthetic event {i}"
                t0 = time.perf_counter()
                ok = pub.publish(name, t_sim, **f)
                dt = time.perf_counter() - t0
                in_publish += dt
                worst = max(worst, dt)
                refused += not ok
            if period:
                delay = start + (i + 1) * period - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
        loop_s = time.perf_counter() - start
        calls = args.count * len(names)
        _emit(
            {
                "phase": "published",
                "calls": calls,
                "refused": refused,
                "loop_s": loop_s,
                "in_publish_s": in_publish,
                "mean_publish_s": in_publish / max(calls, 1),
                "max_publish_s": worst,
                **pub.stats(),
            }
        )
        flushed = pub.close(args.flush_timeout)
        _emit(
            {
                "phase": "done",
                "flushed": flushed,
                "counts": pub.counts(),
                "dropped": pub.dropped(),
                "stats": pub.stats(),
            }
        )
    finally:
        zs.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
