"""Telemetry throughput: publisher -> zenoh -> recorder, samples per second and loss per topic.

    python bench/telemetry.py [--count 5000] [--rate 0]

Starts a recorder process (``qfsitl record``) and a synthetic publisher process
(``python -m qfsitl.telemetry.synthetic``) on tcp/127.0.0.1 (free ports, multicast off),
publishes ``--count`` samples of every topic, stops the recorder with SIGINT and reads the
MCAP file back. Then flies missions/steps.yaml in lockstep three times, side by side:
telemetry off, telemetry on, telemetry recorded, and prints the real-time factors, the
recorder's cost and the samples lost. Every process is stopped by pid, with timeouts.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mcap.reader import make_reader  # noqa: E402

from qfsitl.sim import ports  # noqa: E402
from qfsitl.telemetry import topics  # noqa: E402

TIMEOUT_S = 300.0




def _start(*args: str) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        [sys.executable, "-m", *args],
        cwd=ROOT,
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait(10)


def throughput(count: int = 5000, rate_hz: float = 0.0) -> dict[str, dict[str, Any]]:
    """Publish ``count`` samples per topic (``rate_hz`` 0: as fast as possible) and record.

    Returns per topic: published, recorded, lost, and the recorded rate [samples/s] over the
    span of receive times.
    """
    port = ports.free_tcp_port()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bench.mcap"
        rec = _start("qfsitl.telemetry.cli", "record", "--out", str(out), "--zenoh-connect",
                     str(port))  # fmt: skip
        try:
            assert rec.stderr is not None
            while "recording" not in rec.stderr.readline():
                if rec.poll() is not None:
                    raise RuntimeError("recorder exited early")
            pub = _start(
                "qfsitl.telemetry.synthetic", "--count", str(count), "--rate", str(rate_hz),
                "--zenoh-listen", str(port), "--zenoh-connect", "", "--vehicle", "bench",
                "--wait-subscribers", "20", "--flush-timeout", str(TIMEOUT_S),
            )  # fmt: skip
            try:
                out_text, err = pub.communicate(timeout=TIMEOUT_S)
            finally:
                _stop(pub)
            reports = [json.loads(line) for line in out_text.splitlines() if line.startswith("{")]
            done = next((r for r in reports if r.get("phase") == "done"), None)
            published_phase = next((r for r in reports if r.get("phase") == "published"), {})
            if done is None:
                raise RuntimeError(f"publisher failed: {err}")
            time.sleep(1.0)
            rec.send_signal(signal.SIGINT)
            rec_out, _ = rec.communicate(timeout=TIMEOUT_S)
            print(rec_out.strip().splitlines()[-1] if rec_out.strip() else "recorder: no summary")
        finally:
            _stop(rec)
        times: dict[str, list[int]] = {}
        with open(out, "rb") as fh:
            for _s, channel, message in make_reader(fh).iter_messages(log_time_order=False):
                times.setdefault(topics.parse_key(channel.topic)[1], []).append(message.log_time)
    result: dict[str, dict[str, Any]] = {}
    for topic, published in done["counts"].items():
        t = times.get(topic, [])
        span_s = (max(t) - min(t)) / 1e9 if len(t) > 1 else 0.0
        result[topic] = {
            "published": published,
            "recorded": len(t),
            "lost": published - len(t),
            "rate_hz": len(t) / span_s if span_s > 0 else float("nan"),
        }
    result["_publisher"] = {
        "mean_publish_us": published_phase.get("mean_publish_s", float("nan")) * 1e6,
        "max_publish_us": published_phase.get("max_publish_s", float("nan")) * 1e6,
        "queue_high_water": published_phase.get("queue_high_water"),
        "dropped": sum(done["dropped"].values()),
    }
    return result


RTF_RE = re.compile(r"\(([0-9.]+)x real time\)")
REPORT_RE = re.compile(r"^telemetry (vehicle|offboard): (.*)$", re.MULTILINE)


def _udp_instance() -> int:
    """An instance (< 10, so the default zenoh ports stay distinct) with free UDP ports."""
    return ports.free_instance(range(9, 0, -1))


def lockstep_rtf(mode: str, mission: str = "missions/steps.yaml") -> dict[str, Any]:
    """One lockstep vehicle + offboard flight of ``mission``; ``mode`` is ``off`` (no
    telemetry), ``on`` (telemetry published, nobody listening) or ``recorded`` (a recorder
    attached). Returns the real-time factor and, when recorded, loss per topic."""
    n = _udp_instance()
    tel = ["--no-telemetry"] if mode == "off" else []
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run.mcap"
        rec = None
        if mode == "recorded":
            rec = _start("qfsitl", "record", "--out", str(out), "--vehicle", f"quad{n}")
            assert rec.stderr is not None
            while "recording" not in rec.stderr.readline():
                if rec.poll() is not None:
                    raise RuntimeError("recorder exited early")
        veh = _start("qfsitl", "vehicle", "--lockstep", "--mission", mission, "--instance",
                     str(n), *tel)
        try:
            assert veh.stdout is not None
            while "qfsitl vehicle" not in veh.stdout.readline():
                if veh.poll() is not None:
                    raise RuntimeError("vehicle exited early")
            off = _start("qfsitl", "offboard", "--mission", mission, "--instance", str(n),
                         "--out", str(Path(tmp) / "out"), "--quiet", *tel)
            try:
                off_out, off_err = off.communicate(timeout=TIMEOUT_S)
            finally:
                _stop(off)
            veh.send_signal(signal.SIGTERM)
            veh_out, veh_err = veh.communicate(timeout=30)
        finally:
            _stop(veh)
        m = RTF_RE.search(off_out)
        if m is None:
            raise RuntimeError(f"offboard failed: {off_out}{off_err}")
        result: dict[str, Any] = {"rtf": float(m.group(1))}
        if rec is not None:
            try:
                time.sleep(0.5)
                rec.send_signal(signal.SIGINT)
                rec.communicate(timeout=TIMEOUT_S)
            finally:
                _stop(rec)
            published: dict[str, int] = {}
            for _src, text in REPORT_RE.findall(veh_out + veh_err + off_out + off_err):
                for topic, c in json.loads(text)["published"].items():
                    published[topic] = published.get(topic, 0) + c
            recorded: dict[str, int] = {}
            with open(out, "rb") as fh:
                for _s, channel, _m in make_reader(fh).iter_messages(log_time_order=False):
                    topic = topics.parse_key(channel.topic)[1]
                    recorded[topic] = recorded.get(topic, 0) + 1
            result["loss"] = {t: c - recorded.get(t, 0) for t, c in published.items() if c}
            result["recorded"] = recorded
    return result


def main(argv: list[str] | None = None) -> int:
    """Run the throughput benchmark and print a table."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--count", type=int, default=5000, help="samples per topic")
    p.add_argument("--rate", type=float, default=0.0, help="publish loops per second; 0: max")
    p.add_argument("--no-lockstep", action="store_true", help="skip the lockstep flights")
    args = p.parse_args(argv)
    print(f"publishing {args.count} samples x {len(topics.TOPICS)} topics ...", flush=True)
    res = throughput(args.count, args.rate)
    pubstats = res.pop("_publisher")
    print(f"{'topic':<10} {'published':>10} {'recorded':>10} {'lost':>6} {'rate [1/s]':>11}")
    for topic, r in res.items():
        print(
            f"{topic:<10} {r['published']:>10} {r['recorded']:>10} {r['lost']:>6} "
            f"{r['rate_hz']:>11.0f}"
        )
    total = sum(r["recorded"] for r in res.values())
    span_rate = sum(r["rate_hz"] for r in res.values())
    print(f"total recorded {total}, aggregate {span_rate:.0f} samples/s")
    print(
        f"publish(): mean {pubstats['mean_publish_us']:.1f} us, max "
        f"{pubstats['max_publish_us']:.1f} us, queue high water "
        f"{pubstats['queue_high_water']}, dropped {pubstats['dropped']}"
    )
    if args.no_lockstep:
        return 0
    print("lockstep vehicle + offboard on missions/steps.yaml, side by side:", flush=True)
    runs = {mode: lockstep_rtf(mode) for mode in ("off", "on", "recorded")}
    base = runs["on"]["rtf"]
    for mode, r in runs.items():
        print(f"  telemetry {mode:<9} {r['rtf']:6.1f}x real time  ({r['rtf'] / base:.2f} of "
              "telemetry-on)")
    cost = 1.0 - runs["recorded"]["rtf"] / base
    lost = runs["recorded"]["loss"]
    print(f"recorder cost: {cost * 100:.0f} % of the lockstep real-time factor (target <= 10 %); "
          f"samples lost: {sum(lost.values())} {lost}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
