"""Benchmark of the process-level fuzz: 10^6 seeded datagrams at every port of a SITL.

``qfsitl vehicle --lockstep`` flies missions/steps.yaml with ``qfsitl offboard``; meanwhile
``tests.fuzzing.fuzz_plan`` datagrams (junk, damaged and unknown frames, bad commands,
harmless requests) go to the vehicle's offboard port (``vehicle_offboard_port(N)``), its
ground-station port (``vehicle_gcs_port(N)``) and the offboard's port (``offboard_port(N)``),
as fast as the receivers drain their queues
(the sender waits while a queue holds more than 256 kB, so nothing is dropped). When the
mission ends the vehicle holds (AUTO.LOITER) in real time and the fuzz goes on.

Prints the datagrams/s the two processes digested (sending time, generation excluded), whether
both survived, the offboard's exit status, and the vehicle's counters. Nothing here fails
on time. Every process started here is stopped by its pid.

Run: .venv/bin/python bench/fuzz.py [--datagrams 1000000] [--seed N] [--smoke]
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.sitl_lockstep import _popen, _wait_text  # noqa: E402
from qfsitl.apps.run import stop  # noqa: E402
from qfsitl.mavlink.codec import MavCodec  # noqa: E402
from qfsitl.mavlink.ids import GCS_SYSID  # noqa: E402
from qfsitl.mavlink.ports import LOOPBACK, gcs_port  # noqa: E402
from qfsitl.mavlink.state_link import ARMED_FLAG  # noqa: E402
from qfsitl.runtime import ports  # noqa: E402
from tests.fuzzing import TARGETS, fuzz_plan, target_ports  # noqa: E402

MISSION = ROOT / "missions" / "steps.yaml"
MAX_QUEUE_BYTES = 256 * 1024
CHUNK = 50  # datagrams between looks at the queues
BATCH = 100_000  # generated, then sent, at a time (progress line each)
READY_TIMEOUT_S = 60.0




def _wait_flying(n: int, off: subprocess.Popen) -> None:
    """Until the vehicle's heartbeat (heard as its ground station on ``gcs_port(N)``, where
    ``fuzz`` tells the vehicle to send it) says armed."""
    codec = MavCodec(GCS_SYSID)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs:
        gcs.bind((LOOPBACK, gcs_port(n)))
        gcs.settimeout(0.5)
        limit = time.monotonic() + READY_TIMEOUT_S
        while time.monotonic() < limit and off.poll() is None:
            try:
                msgs = codec.decode(gcs.recv(65535))
            except TimeoutError:
                continue
            if any(m.get_type() == "HEARTBEAT" and m.base_mode & ARMED_FLAG for m in msgs):
                return
    raise RuntimeError("the vehicle was not flown")


def _counters(log: Path) -> dict:
    for line in log.read_text(errors="replace").splitlines():
        if line.startswith("qfsitl vehicle") and " counters: " in line:
            return json.loads(line.split(" counters: ", 1)[1])
    return {}


def fuzz(tmp: Path, n_datagrams: int, seed: int) -> dict:
    """Fly, fuzz, stop; the figures."""
    n = ports.free_instance(range(1, 10))
    addr = {name: (LOOPBACK, port) for name, port in target_ports(n).items()}
    qfsitl = [sys.executable, "-m", "qfsitl"]
    vlog, olog = tmp / "vehicle.log", tmp / "offboard.log"
    veh = _popen([*qfsitl, "vehicle", "--mission", str(MISSION), "--instance", str(n),
                  "--lockstep", "--no-telemetry", "--gcs-peer-port", str(gcs_port(n))], vlog)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 16)  # replies: never read
    sock.bind((LOOPBACK, 0))
    off = None
    send_s = 0.0
    sent = 0
    try:
        _wait_text(vlog, "qfsitl vehicle", veh)
        off = _popen([*qfsitl, "offboard", "--mission", str(MISSION), "--instance", str(n),
                      "--out", str(tmp / "out"), "--quiet", "--no-telemetry", "--no-plots"],
                     olog)
        _wait_flying(n, off)  # the offboard owns its link before the fuzz starts
        plan = fuzz_plan(seed, n_datagrams, tuple(TARGETS))
        queues = tuple(p for _, p in addr.values())
        while sent < n_datagrams:
            batch = [(addr[p], d) for p, _, d in
                     (next(plan) for _ in range(min(BATCH, n_datagrams - sent)))]
            t0 = time.perf_counter()
            for i, (a, data) in enumerate(batch):
                if i % CHUNK == 0:
                    while max((q for q, _ in ports.udp_queues(queues).values()),
                              default=0) > MAX_QUEUE_BYTES:
                        time.sleep(0.0005)
                sock.sendto(data, a)
            dt = time.perf_counter() - t0
            send_s += dt
            sent += len(batch)
            print(f"  {sent:>8} datagrams  {len(batch) / dt:8.0f}/s  vehicle "
                  f"{'alive' if veh.poll() is None else 'DEAD'}, offboard "
                  f"{'flying' if off.poll() is None else f'done ({off.returncode})'}",
                  flush=True)
        drops = sum(d for _, d in ports.udp_queues(queues).values())
        alive = veh.poll() is None
        rc = off.wait(300.0)
    finally:
        sock.close()
        if off is not None:
            stop(off, signal.SIGINT)
        stop(veh)
    return {"datagrams": sent, "send_s": send_s, "vehicle_survived": alive,
            "vehicle_exit": veh.returncode, "offboard_exit": rc, "kernel_drops": drops,
            "counters": _counters(vlog)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--datagrams", type=int, default=1_000_000)
    ap.add_argument("--seed", type=int, default=20240611)
    ap.add_argument("--smoke", action="store_true",
                    help="tiny size: 2000 datagrams (checks the bench runs)")
    args = ap.parse_args()
    if args.smoke:
        args.datagrams = 2000
    with tempfile.TemporaryDirectory() as tmp:
        r = fuzz(Path(tmp), args.datagrams, args.seed)
    c = r["counters"]
    print(f"datagrams:         {r['datagrams']} in {r['send_s']:.1f} s of sending = "
          f"{r['datagrams'] / r['send_s']:.0f}/s digested by vehicle + offboard")
    print(f"vehicle survived:  {r['vehicle_survived']} (exit {r['vehicle_exit']}), offboard "
          f"exit {r['offboard_exit']}, kernel drops {r['kernel_drops']}")
    print(f"refused commands:  {c.get('refused_commands')}, handler errors "
          f"{c.get('handler_errors')}, lockstep timeouts {c.get('lockstep_timeouts')}")
    for link in ("offboard_link", "gcs_link"):
        print(f"{link + ':':18} {json.dumps(c.get(link, {}))}")


if __name__ == "__main__":
    main()
