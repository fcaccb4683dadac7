"""Telemetry throughput: publisher -> zenoh -> recorder, samples per second and loss per topic.

    python bench/telemetry.py [--count 5000] [--rate 0] [--repeat 5] [--no-lockstep]
                              [--placement both|pinned|os] [--mission FILE]
                              [--modes off,on,recorded,journal,foxglove,viewer]

Starts a recorder process (``qfsitl record``) and a synthetic publisher process
(``python -m qfsitl.telemetry.synthetic``) on tcp/127.0.0.1 (free ports, multicast off),
publishes ``--count`` samples of every topic, stops the recorder with SIGINT and reads the
MCAP file back; prints the recorder's CPU per sample written as messages and journaled
(in process). Then flies missions/steps.yaml in lockstep in ``--repeat`` rounds (5) of
three flights, interleaved: telemetry off, telemetry on, telemetry recorded, and prints each
real-time factor, the medians and the best, the recorder's cost from both, its CPU time and the
samples lost, and the recording's size per simulated second; first with vehicle and offboard
on a core each (``--cpu``, what ``qfsitl run`` does), then placed by the OS. Mode ``journal``
(not run by default) records with ``--defer-above 0``: every payload journaled first, the
recorder's crash-safe path for a lockstep burst, taken all the time. Modes ``foxglove`` (a
``qfsitl foxglove`` server attached, no viewer) and ``viewer`` (the server and Foxglove's own
protocol client, @foxglove/ws-protocol under Node, subscribed to every channel; needs the npm
packages of tests/node_tools.py in .node/) measure what watching a flight live costs it;
viewers go through the server's guard, as users' do, and the guard's own CPU per message
(bench/foxglove_guard.py) is printed beside the server's CPU and the frames it relayed.
Every process is stopped by pid, with timeouts.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mcap.reader import make_reader  # noqa: E402

from bench.foxglove_guard import guard_cost, guard_line  # noqa: E402
from qfsitl.mavlink.ports import ws_url  # noqa: E402
from qfsitl.mission import load_mission  # noqa: E402
from qfsitl.runtime import placement, ports  # noqa: E402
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
        rec = _start("qfsitl.apps.telemetry_tools", "record", "--out", str(out), "--zenoh-connect",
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


DEFAULT_MISSION = "missions/steps.yaml"
SMOKE_MISSION = "missions/steps_short.yaml"
RTF_RE = re.compile(r"\(([0-9.]+)x real time\)")
REPORT_RE = re.compile(r"^telemetry (vehicle|offboard): (.*)$", re.MULTILINE)


def _udp_instance() -> int:
    """An instance (< 10, so the default zenoh ports stay distinct) with free UDP ports."""
    return ports.free_instance(range(9, 0, -1))


def _cpu_s(proc: subprocess.Popen[str] | None) -> float:
    """CPU time [s] (user + system) a running process used so far; 0 without /proc."""
    if proc is None:
        return 0.0
    try:
        fields = Path(f"/proc/{proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def lockstep_rtf(
    mode: str, pinned: bool = True, mission: str = DEFAULT_MISSION
) -> dict[str, Any]:
    """One lockstep vehicle + offboard flight of ``mission``; ``mode`` is ``off`` (no
    telemetry), ``on`` (telemetry published, nobody listening), ``recorded`` (a recorder
    attached) or ``journal`` (a recorder that journals every payload first); ``pinned``:
    vehicle and offboard on a core each, as ``qfsitl run`` places them (else the OS places
    them). Returns the real-time factor and, when recorded, loss per topic, the recorder's
    CPU time during the flight and the file's size per simulated second."""
    n = _udp_instance()
    tel = ["--no-telemetry"] if mode == "off" else []
    veh_cpu, off_cpu = placement.cpu_options(n) if pinned else ([], [])
    with tempfile.TemporaryDirectory() as tmp, contextlib.ExitStack() as stack:
        out = Path(tmp) / "run.mcap"
        rec = fox = None
        if mode in WATCHED:
            fox = _watch(stack, mode, Path(tmp))
        if mode in RECORDED:
            defer = ["--defer-above", "0"] if mode == "journal" else []
            rec = _start("qfsitl", "record", "--out", str(out), "--vehicle", f"quad{n}", *defer)
            stack.callback(_stop, rec)  # stopped by pid whatever happens below
            assert rec.stderr is not None
            while "recording" not in rec.stderr.readline():
                if rec.poll() is not None:
                    raise RuntimeError("recorder exited early")
        veh = _start("qfsitl", "vehicle", "--lockstep", "--mission", mission, "--instance",
                     str(n), *veh_cpu, *tel)
        try:
            assert veh.stdout is not None
            while "qfsitl vehicle" not in veh.stdout.readline():
                if veh.poll() is not None:
                    raise RuntimeError("vehicle exited early")
            off = _start("qfsitl", "offboard", "--mission", mission, "--instance", str(n),
                         "--out", str(Path(tmp) / "out"), "--quiet", "--no-plots", *off_cpu,
                         *tel)
            rec_cpu0, fox_cpu0, wall0 = _cpu_s(rec), _cpu_s(fox), time.perf_counter()
            try:
                off_out, off_err = off.communicate(timeout=TIMEOUT_S)
            finally:
                _stop(off)
            flight_s = time.perf_counter() - wall0
            rec_cpu_s = _cpu_s(rec) - rec_cpu0
            fox_cpu_s = _cpu_s(fox) - fox_cpu0
            veh.send_signal(signal.SIGTERM)
            veh_out, veh_err = veh.communicate(timeout=30)
        finally:
            _stop(veh)
        m = RTF_RE.search(off_out)
        if m is None:
            raise RuntimeError(f"offboard failed: {off_out}{off_err}")
        result: dict[str, Any] = {"rtf": float(m.group(1)), "flight_s": flight_s}
        if fox is not None:
            result["server_cpu_s"] = fox_cpu_s
            result["guard_frames"], result["relay_behind"] = _server_report(fox)
        if rec is not None:
            result["recorder_cpu_s"] = rec_cpu_s
            time.sleep(0.5)
            rec.send_signal(signal.SIGINT)
            rec.communicate(timeout=TIMEOUT_S)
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
            duration_s = load_mission(ROOT / mission).duration_s
            result["mb_per_sim_s"] = out.stat().st_size / 1e6 / duration_s
    return result


def _watch(stack: contextlib.ExitStack, mode: str, tmp: Path) -> subprocess.Popen[str]:
    """A Foxglove server (and, for ``viewer``, a Node viewer subscribed to everything);
    viewers reach it through its guard (qfsitl/telemetry/foxglove_guard.py), as users do."""
    (port,) = ports.free_tcp_ports(1)
    fox = _start("qfsitl", "foxglove", "--port", str(port))
    stack.callback(_stop, fox)
    assert fox.stderr is not None
    while "foxglove server" not in fox.stderr.readline():
        if fox.poll() is not None:
            raise RuntimeError("foxglove server exited early")
    if mode != "viewer":
        return fox
    from tests.node_tools import install_node_packages, node_command

    env = dict(os.environ, NODE_PATH=install_node_packages())
    viewer = subprocess.Popen(
        node_command("foxglove_viewer.cjs", ws_url(port), str(tmp / "v.json")),
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    stack.callback(_stop, viewer)
    assert viewer.stdout is not None
    while "viewer ready" not in viewer.stdout.readline():
        if viewer.poll() is not None:
            raise RuntimeError("viewer exited early")
    return fox


GUARD_RE = re.compile(r"(\d+) viewers, (\d+) frames relayed")
BEHIND_RE = re.compile(r"(\d+) dropped \(relay behind\)")


def _server_report(fox: subprocess.Popen[str]) -> tuple[int, int]:
    """Stop the Foxglove server (SIGINT); the frames its guard relayed to the viewers and the
    zenoh payloads its relay fell behind on."""
    fox.send_signal(signal.SIGINT)
    out, _ = fox.communicate(timeout=60)
    frames, behind = GUARD_RE.search(out), BEHIND_RE.search(out)
    return (int(frames.group(2)) if frames else 0), (int(behind.group(1)) if behind else 0)


def journal_cost(batches: int = 40, per_batch: int = 250) -> tuple[float, float]:
    """CPU time per sample [µs] of the recorder writing a batched payload as MCAP messages,
    and of journaling it (the path of a lockstep burst), in process, same payloads."""
    from qfsitl.telemetry import recorder
    from qfsitl.telemetry.codec import encode, encode_batch
    from qfsitl.telemetry.recording_file import journal_record
    from qfsitl.telemetry.synthetic import synthetic_fields

    class _NoSession:
        def declare_subscriber(self, _key: str, _callback: Any) -> Any:
            return type("Sub", (), {"undeclare": lambda _self: None})()

    t = topics.TOPICS["state"]
    batch = encode_batch([encode({
        "schema": t.schema, "version": t.version, "seq": i, "t_sim_s": i * 0.004,
        "t_wall_s": 1.7e9 + i * 1e-4, "vehicle": "bench", "source": "vehicle",
        **synthetic_fields("state", i * 0.004)}) for i in range(per_batch)])
    key = topics.key("bench", "state")
    with tempfile.TemporaryDirectory() as tmp:
        rec = recorder.Recorder(_NoSession(), str(Path(tmp) / "w.mcap"))  # type: ignore[arg-type]
        t0 = time.process_time()
        for _ in range(batches):
            rec._write(key, batch, 0)
        write_us = (time.process_time() - t0) / (batches * per_batch) * 1e6
        rec.stop(quiet_s=0.0)
        with open(Path(tmp) / "j.bin", "wb") as fh:
            t0 = time.process_time()
            for i in range(batches):
                fh.write(journal_record(i, key, batch, 0))
            fh.flush()
            journal_us = (time.process_time() - t0) / (batches * per_batch) * 1e6
    return write_us, journal_us


def main(argv: list[str] | None = None) -> int:
    """Run the throughput benchmark and print a table."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--count", type=int, default=5000, help="samples per topic")
    p.add_argument("--rate", type=float, default=0.0, help="publish loops per second; 0: max")
    p.add_argument("--no-lockstep", action="store_true", help="skip the lockstep flights")
    p.add_argument("--repeat", type=int, default=5,
                   help="lockstep rounds per placement (median and best reported)")
    p.add_argument("--placement", choices=("both", "pinned", "os"), default="both",
                   help="pinned: a core each (as qfsitl run); os: placed by the OS")
    p.add_argument("--mission", default=DEFAULT_MISSION, help="the lockstep flights' mission")
    p.add_argument("--modes", default=",".join(MODES),
                   help=f"lockstep modes, of {', '.join(ALL_MODES)} (on is the reference)")
    p.add_argument("--smoke", action="store_true",
                   help="tiny size: 200 samples, one pinned round of a 20 s mission (checks "
                        "the bench runs)")
    args = p.parse_args(argv)
    if args.smoke:
        args.count, args.repeat, args.placement = 200, 1, "pinned"
        args.mission = SMOKE_MISSION
    modes = tuple(m for m in args.modes.split(",") if m)
    if "on" not in modes or any(m not in ALL_MODES for m in modes):
        p.error(f"--modes: 'on' and only {ALL_MODES}")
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
    write_us, journal_us = journal_cost()
    print(f"recorder CPU per sample: {write_us:.1f} us written as MCAP messages, "
          f"{journal_us:.2f} us journaled (a lockstep burst), {write_us / journal_us:.0f}x")
    if args.no_lockstep:
        return 0
    placements = {"both": (True, False), "pinned": (True,), "os": (False,)}[args.placement]
    for pinned in placements:
        where = ("a core each (as qfsitl run places them)" if pinned
                 else "placed by the OS (--no-pin)")
        print(f"lockstep vehicle + offboard on {args.mission}, {where}; {args.repeat} "
              f"rounds of {'/'.join(modes)} interleaved:", flush=True)
        _print_lockstep(lockstep_rounds(args.repeat, pinned, modes, args.mission))
    return 0


MODES = ("off", "on", "recorded")
WATCHED = ("foxglove", "viewer")
ALL_MODES = (*MODES, "journal", *WATCHED)
RECORDED = ("recorded", "journal")


def lockstep_rounds(repeat: int, pinned: bool, modes: tuple[str, ...] = MODES,
                    mission: str = DEFAULT_MISSION) -> dict[str, list[dict[str, Any]]]:
    """``repeat`` rounds of one flight per mode, the order rotated each round so that a
    slow spell of the machine does not fall on one mode only."""
    runs: dict[str, list[dict[str, Any]]] = {m: [] for m in modes}
    for i in range(repeat):
        k = i % len(modes)
        order = modes[k:] + modes[:k]
        for mode in order:
            r = lockstep_rtf(mode, pinned, mission)
            runs[mode].append(r)
            print(f"  round {i + 1}/{repeat}: telemetry {mode:<9} {r['rtf']:6.1f}x", flush=True)
    return runs


def _print_lockstep(runs: dict[str, list[dict[str, Any]]]) -> None:
    """Per mode: the median and the best real-time factor. The machine's noise only ever
    slows a flight (other work, a CPU that wakes late), so the best of N is the closest to
    what the code itself costs (the reason ``timeit`` reports the minimum); the median says
    what a run typically gets."""
    med = {m: statistics.median(r["rtf"] for r in rs) for m, rs in runs.items()}
    best = {m: max(r["rtf"] for r in rs) for m, rs in runs.items()}
    for mode, rs in runs.items():
        each = " ".join(f"{r['rtf']:.1f}" for r in rs)
        print(f"  telemetry {mode:<9} median {med[mode]:5.1f}x, best {best[mode]:5.1f}x real "
              f"time ({med[mode] / med['on']:.2f} / {best[mode] / best['on']:.2f} of "
              f"telemetry-on; runs {each})")
    for mode in (m for m in RECORDED if m in runs):
        lost: dict[str, int] = {}
        recorded = 0
        for r in runs[mode]:
            recorded += sum(r["recorded"].values())
            for t, n in r["loss"].items():
                lost[t] = lost.get(t, 0) + n
        cpu = sum(r["recorder_cpu_s"] for r in runs[mode])
        flight = sum(r["flight_s"] for r in runs[mode])
        size = statistics.median(r["mb_per_sim_s"] for r in runs[mode])
        print(f"  {mode}: recorder process CPU during the flights: {cpu:.2f} s in {flight:.1f} s "
              f"({cpu / flight * 100:.0f} % of one core); file {size:.2f} MB per simulated s")
        cost_med = 1.0 - med[mode] / med["on"]
        cost_best = 1.0 - best[mode] / best["on"]
        print(f"  {mode}: recorder cost: {cost_med * 100:.0f} % (medians), "
              f"{cost_best * 100:.0f} % (best) of the lockstep real-time factor (target <= "
              f"10 %); samples recorded {recorded}, lost {sum(lost.values())} {lost}",
              flush=True)
    watched = [m for m in WATCHED if m in runs]
    if watched:
        direct_us, guarded_us = guard_cost()
        print(f"  {guard_line(direct_us, guarded_us)} (in process)")
    for mode in watched:
        cpu = sum(r["server_cpu_s"] for r in runs[mode])
        flight = sum(r["flight_s"] for r in runs[mode])
        frames = sum(r["guard_frames"] for r in runs[mode])
        behind = sum(r["relay_behind"] for r in runs[mode])
        guard_s = frames * (guarded_us - direct_us) * 1e-6
        print(f"  {mode}: foxglove server process CPU during the flights: {cpu:.2f} s in "
              f"{flight:.1f} s ({cpu / flight * 100:.0f} % of one core); its guard relayed "
              f"{frames} frames to the viewer ({frames / flight:.0f}/s), ~{guard_s:.2f} s of "
              f"that CPU ({guard_s / flight * 100:.0f} % of one core); {behind} payloads "
              f"dropped (relay behind); watching cost "
              f"{(1.0 - med[mode] / med['on']) * 100:.0f} % of the telemetry-on real-time "
              "factor (medians)", flush=True)

if __name__ == "__main__":
    sys.exit(main())
