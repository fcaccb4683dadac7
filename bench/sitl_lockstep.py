"""Benchmark of the SITL in lockstep: ``qfsitl vehicle --lockstep`` + ``qfsitl offboard`` over
UDP (127.0.0.1) on missions/steps.yaml (250 Hz control, 1 kHz physics).

Prints, side by side in one run:
- the real-time factor of the two processes (a CPU each, as ``qfsitl run`` places them; the
  offboard's own figure: simulated time over the wall time of the flight), telemetry off
  (``--no-telemetry``) and on (the default: an embedded zenoh peer per process on
  tcp/127.0.0.1), best of ``--repeat`` runs each;
- the wall time per control period (one lockstep round trip: state out, command back,
  physics), and the in-process ``simulate`` figure with the ratio of the two;
- the period split into its segments as the two processes noted them in one more flight
  (telemetry off, ``QFSITL_PERIOD_TRACE``: ``sim_vehicle/period_trace.py``): the vehicle's
  sensors and estimate frame, the UDP hop, the offboard's decode, controller and answer,
  the hop back, the vehicle's intake of the answer, and its physics, flight stack, truth and
  telemetry up to the next period — the whole period is one critical path, the processes
  taking turns; beside it, a UDP ping-pong of the same datagrams between two processes
  that do nothing else, waiting the way the apps do (300 us busy-poll, then a blocking wait).

Targets (issue 17): >= 70x real time with telemetry off, >= 60x with it on. Nothing here
fails on time. Every process started here is stopped by its pid.

Run: .venv/bin/python bench/sitl_lockstep.py [--repeat 2] [--pings 5000] [--smoke]
"""

from __future__ import annotations

import argparse
import json
import os
import select
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from qfsitl.apps.run import stop
from qfsitl.mavlink.ids import DEFAULT_SYSID, OFFBOARD_COMPID
from qfsitl.mavlink.ports import (
    LOOPBACK,
    ZENOH_INSTANCE_BASES,
    offboard_port,
    vehicle_offboard_port,
)
from qfsitl.runtime import placement, ports
from sim_vehicle import period_trace

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "missions" / "steps.yaml"
SMOKE_MISSION = ROOT / "missions" / "steps_short.yaml"  # --smoke: the same steps, 20 s
TARGET_RTF = {"off": 70.0, "on": 60.0}  # issue 17: telemetry off / on
SPIN_S = 300e-6  # the apps' busy-poll before a blocking wait (sim_vehicle/process.py, offboard)
TCP_BASES = ZENOH_INSTANCE_BASES  # telemetry: vehicle and offboard zenoh listeners, + N
INSTANCES = range(1, 10)  # below 10: vehicle N+10 and offboard N share a telemetry port
READY_TIMEOUT_S = 60.0
RUN_TIMEOUT_S = 300.0


# --- processes -------------------------------------------------------------------------


def free_instance() -> int:
    """An instance whose UDP ports and telemetry TCP ports are all free now."""
    return ports.free_instance(INSTANCES, TCP_BASES)


def _popen(args: list[str], log: Path, extra: dict[str, str] | None = None
           ) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1", **(extra or {}))
    with open(log, "w") as fh:  # the child keeps its own descriptor
        return subprocess.Popen(args, stdout=fh, stderr=subprocess.STDOUT, cwd=ROOT, env=env,
                                start_new_session=True)


def _wait_text(log: Path, text: str, proc: subprocess.Popen) -> None:
    limit = time.monotonic() + READY_TIMEOUT_S
    while time.monotonic() < limit:
        if text in log.read_text(errors="replace"):
            return
        if proc.poll() is not None:
            raise RuntimeError(f"exited ({proc.returncode}):\n{log.read_text(errors='replace')}")
        time.sleep(0.05)
    raise RuntimeError(f"{text!r} not seen in {log}")


def fly_sitl(tmp: Path, telemetry: bool, both: tuple[str, ...] = (),
             mission: Path = MISSION, env: dict[str, str] | None = None) -> dict:
    """One lockstep flight of ``mission`` (steps.yaml) by two processes, ``both`` options
    given to each (``--link-*``: the offboard is then told ``--lockstep``), ``env`` added to
    their environment; the offboard's metrics.json (the vehicle's counters are in
    ``tmp/vehicle.log``). No plots (``--no-plots``): the figures are the flight's, and plot
    workers drawing after one flight would share the cores with the next."""
    n = free_instance()
    tele = [] if telemetry else ["--no-telemetry"]
    veh_cpu, off_cpu = placement.cpu_options(n)  # a CPU each, as qfsitl run places them
    qfsitl = [sys.executable, "-m", "qfsitl"]
    vlog, olog, out = tmp / "vehicle.log", tmp / "offboard.log", tmp / "out"
    veh = _popen([*qfsitl, "vehicle", "--mission", str(mission), "--instance", str(n),
                  "--lockstep", *veh_cpu, *tele, *both], vlog, env)
    try:
        _wait_text(vlog, "qfsitl vehicle", veh)
        off = _popen([*qfsitl, "offboard", "--mission", str(mission), "--instance", str(n),
                      "--out", str(out), "--quiet", "--no-plots", *off_cpu, *tele, *both,
                      *(["--lockstep"] if both else [])], olog, env)
        try:
            rc = off.wait(RUN_TIMEOUT_S)
        finally:
            stop(off, signal.SIGINT)
        if rc != 0:
            raise RuntimeError(f"offboard exited {rc}:\n{olog.read_text(errors='replace')}")
        return json.loads((out / "metrics.json").read_text())
    finally:
        stop(veh)


# --- transport: a UDP ping-pong of the same datagrams -----------------------------------


def _receive(sock: socket.socket, timeout_s: float) -> bytes | None:
    """The apps' wait for a datagram on the non-blocking ``sock``: busy-poll ``SPIN_S`` with
    reads (one system call a try), then block up to ``timeout_s``; None if none came."""
    end = time.perf_counter() + SPIN_S
    recv = sock.recv
    while True:
        try:
            return recv(65535)
        except BlockingIOError:
            if time.perf_counter() >= end:
                break
    if not select.select([sock], [], [], timeout_s)[0]:
        return None
    try:
        return recv(65535)
    except BlockingIOError:
        return None


def _bound(port: int) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((LOOPBACK, port))
    sock.setblocking(False)
    return sock


def echo(listen_port: int, peer_port: int, reply_hex: str) -> None:
    """The offboard's side of the ping-pong: answer every datagram (the period's: the
    estimate, the truth behind it) at once."""
    reply = bytes.fromhex(reply_hex)
    sock = _bound(listen_port)
    peer = (LOOPBACK, peer_port)
    while True:
        data = _receive(sock, 5.0)
        if data is None or data == b"quit":
            return  # the bench is gone, or done
        sock.sendto(reply, peer)


def frames() -> tuple[bytes, bytes, bytes]:
    """The period's frames as the apps pack them: estimate, truth, actuator command."""
    from qfsitl.mavlink.codec import MavCodec
    from qfsitl.mavlink.state_link import ActuatorEncoder, StateEncoder, StateSample

    enc = StateEncoder(MavCodec(1).mav)
    s = StateSample((0.1, 0.2, 1.0), (0.01, 0.02, 0.03), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    est = enc.encode_estimate(1.0, s)
    truth = enc.encode_truth(1.0, s, (0.0, 0.0, 9.81))
    offboard = MavCodec(DEFAULT_SYSID, OFFBOARD_COMPID).mav
    cmd = ActuatorEncoder(offboard, 300.0).encode(1_000_000, (130.0,) * 4, True)
    return est, truth, cmd


def datagrams() -> list[bytes]:
    """What the vehicle sends the offboard in one period, datagram by datagram: one, the
    estimate's frame then the truth's (``StateEncoder.encode_period``)."""
    est, truth, _ = frames()
    return [est + truth]


def ping_pong(n_pings: int) -> float:
    """Mean round trip (s) of a period's datagrams out (``datagrams()``), the command back,
    between two processes."""
    out = datagrams()
    cmd = frames()[2]
    n = free_instance()
    vehicle_port, companion_port = vehicle_offboard_port(n), offboard_port(n)
    sock = _bound(vehicle_port)
    peer = (LOOPBACK, companion_port)
    code = ("import sys; sys.path.insert(0, sys.argv[1]); from bench.sitl_lockstep import echo; "
            "echo(int(sys.argv[2]), int(sys.argv[3]), sys.argv[4])")
    proc = subprocess.Popen([sys.executable, "-c", code, str(ROOT), str(companion_port),
                             str(vehicle_port), cmd.hex()], cwd=ROOT, start_new_session=True)
    try:
        limit = time.monotonic() + READY_TIMEOUT_S
        while True:  # until the echo answers
            sock.sendto(out[0], peer)
            if _receive(sock, 0.1) is not None:
                break
            if time.monotonic() > limit or proc.poll() is not None:
                raise RuntimeError("the echo process did not answer")
        best = float("inf")
        for _ in range(3):
            t0 = time.perf_counter()
            for _ in range(n_pings):
                for data in out:
                    sock.sendto(data, peer)
                if _receive(sock, 1.0) is None:
                    raise RuntimeError("ping lost")
            best = min(best, (time.perf_counter() - t0) / n_pings)
        sock.sendto(b"quit", peer)
        return best
    finally:
        stop(proc)
        sock.close()


# --- the period, split in the real processes --------------------------------------------


def traced_split(tmp: Path, mission: Path = MISSION) -> tuple[dict[str, float], int]:
    """One more lockstep flight (telemetry off) with ``QFSITL_PERIOD_TRACE``: the median
    duration (s) of each segment of the period (``period_trace.SEGMENTS``) and of the period,
    over the whole periods both processes noted; and how many periods that was."""
    trace = str(tmp / "trace")
    fly_sitl(tmp, False, mission=mission, env={period_trace.ENV: trace})
    notes = period_trace.read(trace, "vehicle") + period_trace.read(trace, "offboard")
    whole = period_trace.periods(notes)
    points = [*period_trace.POINTS, "A+"]
    split = {seg: statistics.median((p[points[i + 1]] - p[points[i]]) * 1e-9 for p in whole)
             for i, seg in enumerate(period_trace.SEGMENTS)}
    split["period"] = statistics.median((p["A+"] - p["A"]) * 1e-9 for p in whole)
    return split, len(whole)


# --- main ------------------------------------------------------------------------------


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2, help="SITL flights per setting (best)")
    ap.add_argument("--pings", type=int, default=5000, help="round trips per ping-pong run")
    ap.add_argument("--smoke", action="store_true",
                    help="tiny size: one flight each of steps_short.yaml, 200 pings (checks "
                         "the bench runs)")
    args = ap.parse_args()
    path = MISSION
    if args.smoke:
        args.repeat, args.pings, path = 1, 200, SMOKE_MISSION
    from qfsitl.compose.closed_loop import simulate
    from qfsitl.mission import load_mission

    mission = load_mission(path)
    rate = mission.controller.rate_hz
    print(f"in-process simulate, {mission.name} ...", flush=True)
    simulate(mission, progress=False)  # warm-up: numba cache, imports
    sim_rtf = max(simulate(mission, progress=False).metrics["real_time_factor"]
                  for _ in range(2))
    results: dict[str, list[dict]] = {"off": [], "on": []}
    with tempfile.TemporaryDirectory(prefix="qfsitl-bench-") as tmp:
        for i in range(args.repeat):
            for name, tele in (("off", False), ("on", True)):
                run_dir = Path(tmp) / f"{name}{i}"
                run_dir.mkdir()
                print(f"SITL lockstep, telemetry {name}, flight {i + 1}/{args.repeat} ...",
                      flush=True)
                results[name].append(fly_sitl(run_dir, tele, mission=path))
        print("the period, traced in the two processes ...", flush=True)
        split, n_traced = traced_split(Path(tmp), path)
    print("UDP ping-pong of the same datagrams ...", flush=True)
    rtt = ping_pong(args.pings)
    print()
    print(f"SITL lockstep, {mission.name}: vehicle + offboard processes over UDP, "
          f"{rate:.0f} Hz control, {mission.vehicle.physics_rate_hz:.0f} Hz physics")
    print(f"{'':24}{'telemetry off':>16}{'telemetry on':>16}")
    best = {k: max(v, key=lambda m: m["real_time_factor"]) for k, v in results.items()}
    rtf = {k: m["real_time_factor"] for k, m in best.items()}
    period = {k: m["wall_time_s"] / (m["sim_time_s"] * rate) for k, m in best.items()}
    runs = {k: ", ".join(f"{m['real_time_factor']:.0f}" for m in v) for k, v in results.items()}
    print(f"{'real-time factor':24}{rtf['off']:>15.1f}x{rtf['on']:>15.1f}x"
          f"   (targets {TARGET_RTF['off']:.0f}x / {TARGET_RTF['on']:.0f}x; runs {runs['off']}"
          f" / {runs['on']})")
    us = {k: v * 1e6 for k, v in period.items()}
    budget = {k: 1e6 / (rate * v) for k, v in TARGET_RTF.items()}
    print(f"{'wall time per period':24}{us['off']:>13.0f} us{us['on']:>13.0f} us"
          f"   (budgets at the targets: {budget['off']:.0f} / {budget['on']:.0f} us)")
    print(f"{'simulate / SITL':24}{sim_rtf / rtf['off']:>15.1f}x{sim_rtf / rtf['on']:>15.1f}x"
          f"   (in-process simulate: {sim_rtf:.0f}x real time)")
    p = split["period"]
    print(f"one period (telemetry off), as the two processes noted it (median of {n_traced} "
          f"periods; sim_vehicle/period_trace.py):")
    for seg, label in period_trace.SEGMENTS.items():
        print(f"  {label:52}{split[seg] * 1e6:>7.1f} us{split[seg] / p:>5.0%}")
    print(f"  {'the period':52}{p * 1e6:>7.1f} us")
    print(f"  UDP ping-pong of the same datagrams, no work: {rtt * 1e6:.1f} us a round trip "
          f"(the period's two UDP segments: {(split['SR'] + split['EQ']) * 1e6:.1f} us, and "
          f"two sends inside the work)")
    print(f"  telemetry on adds {(period['on'] - period['off']) * 1e6:.0f} us per period")


if __name__ == "__main__":
    main()
