"""Soak benchmark: long missions, memory and finishing time per process (issue 23).

Flies Fig. 2's mission (missions/steps.yaml) stretched to ``--hours`` of simulated time
(1 h by default, ``--hours 24`` for a day, ``--smoke`` for 20 s) twice:

- ``qfsitl simulate`` (one process);
- ``qfsitl run`` in lockstep (the launcher, the vehicle and the offboard: three processes;
  telemetry as a user gets it unless ``--no-telemetry``).

While they fly it samples every process's RSS (``/proc/<pid>/status``) and the simulated
time reached (the last row of the streamed ``timeseries.csv``), prints a line every
``--interval`` wall seconds, then per process: peak RSS (the kernel's high-water mark), the
slope of RSS against simulated time (MB per simulated hour, least squares over the samples
after the first 10 % of the flight), and the time the files took after the flight (the
``files complete`` line the apps print), the wall time end to end and the CPU time; beside
each figure the issue's target and the ratio to it. Nothing here fails on a figure.

``qfsitl run`` flies in a private loopback-only network namespace where the machine allows
one (``--shared-network`` to fly it in this one): on a shared machine another run's zenoh
router or tools would otherwise join its sessions at any moment, and each join stepped the
processes' memory up once by 10–15 MB (seen on the development machine), which a one-hour
slope reads as growth.

``--record-after S`` starts a ``qfsitl record`` S wall seconds into that flight, in its
namespace, as a user who looks in mid-flight would: from then on the vehicle and the
offboard publish their telemetry (they build only what a subscriber takes).

Every process started here is stopped by its pid (its session) at the end.

Run: .venv/bin/python bench/soak.py [--hours 1] [--smoke] [--interval 10] [--keep DIR]
[--record-after S]
"""

from __future__ import annotations

import argparse
import itertools
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from qfsitl.runtime import ports
from qfsitl.runtime.flightstacks import netns_prefix

ROOT = Path(__file__).resolve().parents[1]
SMOKE_S = 20.0
#: The issue's targets for the one-hour mission.
TARGET_PEAK_MB = 500.0
TARGET_SLOPE_MB_H = 10.0
TARGET_SIMULATE_WALL_S = 8.0
TARGET_FINISH_S = 2.0
FINISHED = re.compile(r"files complete ([0-9.]+) s after the flight")


def mission_file(duration_s: float, folder: Path) -> Path:
    """missions/steps.yaml with ``duration_s`` (the steps as they are, then the hold; a
    shorter mission keeps the steps it reaches)."""
    m = yaml.safe_load((ROOT / "missions" / "steps.yaml").read_text())
    m["duration_s"] = duration_s
    steps = m["reference"]["steps"]
    m["reference"]["steps"] = [st for st in steps if st["t_s"] < duration_s] or steps[:1]
    m["name"] = f"{m['name']}-soak-{duration_s:g}s"
    path = folder / "soak.yaml"
    path.write_text(yaml.safe_dump(m, sort_keys=False))
    return path


def rss_mb(pid: int) -> tuple[float, float] | None:
    """(RSS, peak RSS) of a live process, MB; None when it is gone."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    kb = {k: float(v.split()[0]) for k, v in (line.split(":", 1) for line in text.splitlines()
                                            if line.startswith(("VmRSS", "VmHWM")))}
    return kb.get("VmRSS", 0.0) / 1024.0, kb.get("VmHWM", 0.0) / 1024.0


def children(pid: int) -> list[int]:
    """The pids of a process's children."""
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def role(pid: int) -> str | None:
    """'vehicle' or 'offboard' for a qfsitl child process, else None."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return None
    for name in (b"vehicle", b"offboard"):
        if name in argv:
            return name.decode()
    return None


def sim_time_s(csv: Path) -> float:
    """The time of the last complete row of a streamed timeseries.csv (0 before any)."""
    try:
        with open(csv, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(size - 4096, 0))
            tail = fh.read()
    except OSError:
        return 0.0
    lines = tail.split(b"\n")[:-1]  # the last piece is cut short (or empty)
    for line in reversed(lines):
        try:
            return float(line.split(b",", 1)[0])
        except ValueError:
            continue
    return 0.0


@dataclass
class Series:
    """RSS samples of one process: (simulated s, RSS MB); the peak seen."""

    samples: list[tuple[float, float]] = field(default_factory=list)
    peak_mb: float = 0.0

    def slope_mb_per_h(self, duration_s: float) -> float:
        """Least-squares slope of RSS over simulated time after the first 10 %, MB/h."""
        pts = np.array([s for s in self.samples if s[0] >= 0.1 * duration_s])
        if len(pts) < 3 or len(np.unique(pts[:, 0])) < 5:  # too few times reached: no slope
            return float("nan")
        return float(np.polyfit(pts[:, 0] / 3600.0, pts[:, 1], 1)[0])


@dataclass
class Flight:
    """What one command did: per-process RSS, wall and CPU time, finishing time, output."""

    name: str
    series: dict[str, Series]
    wall_s: float
    cpu_s: float
    finish_s: float | None
    returncode: int
    output: str


def join_netns(pid: int) -> list[str]:
    """The command prefix that runs a command in the network namespace of process ``pid``
    (its user namespace too when not root: a namespace ``unshare -rn`` made)."""
    user = [] if os.geteuid() == 0 else ["-U", "--preserve-credentials"]
    return ["nsenter", "-t", str(pid), "-n", *user, "--"]


@dataclass
class Joiner:
    """A command started ``after_s`` wall seconds into a flight (in its network namespace
    with ``in_netns``) and stopped (SIGINT, then SIGKILL) when the flight ends."""

    argv: list[str]
    after_s: float
    in_netns: bool
    proc: subprocess.Popen[bytes] | None = None

    def start(self, pid: int) -> None:
        """Start the command; ``pid``: a process of the flight (its namespace)."""
        prefix = join_netns(pid) if self.in_netns else []
        self.proc = subprocess.Popen([*prefix, *self.argv], cwd=ROOT, start_new_session=True,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def stop(self) -> None:
        """Stop the command if it was started (by its pid, its session on a timeout)."""
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(30)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(10)


def fly(name: str, argv: list[str], csv: Path, duration_s: float, interval_s: float,
        sample_s: float, joiner: Joiner | None = None) -> Flight:
    """Run ``argv`` (its own session), sampling its processes until it exits; start
    ``joiner`` when its time comes."""
    t0 = time.monotonic()
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            cwd=ROOT, start_new_session=True)
    out: list[str] = []
    reader = threading.Thread(target=lambda: out.extend(proc.stdout), daemon=True)
    reader.start()
    series: dict[str, Series] = {}
    pids = {("simulate" if name == "simulate" else "launcher"): proc.pid}
    next_print = t0
    usage = None
    try:
        while True:
            done, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if done:
                proc.returncode = os.waitstatus_to_exitcode(status)
                break
            for c in children(proc.pid):
                r = role(c)
                if r is not None:
                    pids.setdefault(r, c)
            t_sim = sim_time_s(csv)
            if joiner is not None and joiner.proc is None and \
                    time.monotonic() - t0 >= joiner.after_s:
                joiner.start(proc.pid)
                print(f"  [{name}] wall {time.monotonic() - t0:7.1f} s  sim {t_sim:8.1f} s  "
                      f"started: qfsitl {joiner.argv[3]}", flush=True)
            for r, pid in pids.items():
                got = rss_mb(pid)
                if got is not None:
                    s = series.setdefault(r, Series())
                    s.samples.append((t_sim, got[0]))
                    s.peak_mb = max(s.peak_mb, got[1])
            now = time.monotonic()
            if now >= next_print:
                cells = "  ".join(f"{r} {series[r].samples[-1][1]:6.0f} MB" for r in series
                                  if series[r].samples)
                print(f"  [{name}] wall {now - t0:7.1f} s  sim {t_sim:8.1f} s  {cells}",
                      flush=True)
                next_print = now + interval_s
            time.sleep(sample_s)
    finally:
        if joiner is not None:
            joiner.stop()
        if proc.returncode is None:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(10)
    wall = time.monotonic() - t0
    reader.join(5)
    text = "".join(out)
    found = FINISHED.findall(text)
    cpu = (usage.ru_utime + usage.ru_stime) if usage is not None else float("nan")
    if name == "simulate" and usage is not None:  # the kernel's peak of the whole process
        series.setdefault("simulate", Series()).peak_mb = max(
            series["simulate"].peak_mb, usage.ru_maxrss / 1024.0)
    return Flight(name, series, wall, cpu, float(found[-1]) if found else None,
                  proc.returncode, text)


def _ratio(value: float, target: float) -> str:
    return f"{value / target:5.2f}x of {target:g}" if np.isfinite(value) else "  n/a"


def report(flights: list[Flight], duration_s: float) -> None:
    """Per process: peak RSS, slope, against the targets; per flight: wall, CPU, finish."""
    print(f"\nsoak figures for {duration_s / 3600:g} simulated hour(s) "
          f"(target ratios: ≤ 1 meets the issue's target for the 1-h mission)")
    print(f"{'process':<22}{'peak RSS MB':>12}  {'(÷ target)':<16}{'slope MB/sim h':>15}  "
          f"{'(÷ target)':<14}")
    for f in flights:
        for r, s in f.series.items():
            slope = s.slope_mb_per_h(duration_s)
            print(f"{f.name + ' / ' + r:<22}{s.peak_mb:>12.0f}  "
                  f"{_ratio(s.peak_mb, TARGET_PEAK_MB):<16}{slope:>15.1f}  "
                  f"{_ratio(max(slope, 0.0), TARGET_SLOPE_MB_H):<14}")
    print(f"\n{'flight':<10}{'wall s':>9}{'CPU s':>9}{'files after flight s':>22}  exit")
    for f in flights:
        finish = f"{f.finish_s:.2f}" if f.finish_s is not None else "n/a"
        print(f"{f.name:<10}{f.wall_s:>9.1f}{f.cpu_s:>9.1f}{finish:>22}  {f.returncode}")
    sim = next((f for f in flights if f.name == "simulate"), None)
    run = next((f for f in flights if f.name == "run"), None)
    if sim is not None:
        ratio = _ratio(sim.wall_s, TARGET_SIMULATE_WALL_S)
        print(f"simulate end to end: {sim.wall_s:.1f} s wall ({ratio} s)")
    if run is not None and run.finish_s is not None:
        print(f"run files after the flight: {run.finish_s:.2f} s "
              f"({_ratio(run.finish_s, TARGET_FINISH_S)} s)")
    if sim is not None and run is not None:
        print(f"run ÷ simulate wall time: {run.wall_s / sim.wall_s:.1f}x")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--hours", type=float, default=1.0, help="simulated hours (default 1)")
    ap.add_argument("--smoke", action="store_true", help=f"a {SMOKE_S:g} s mission (checks)")
    ap.add_argument("--interval", type=float, default=10.0,
                    help="wall seconds between printed samples (default 10)")
    ap.add_argument("--no-telemetry", action="store_true", help="qfsitl run without telemetry")
    ap.add_argument("--only", choices=("simulate", "run"), default=None)
    ap.add_argument("--record-after", type=float, default=None, metavar="S",
                    help="start a qfsitl record S wall seconds into the run's flight (in its "
                         "network namespace), stopped when the flight ends")
    ap.add_argument("--keep", default=None, help="keep the outputs in this directory")
    ap.add_argument("--shared-network", action="store_true",
                    help="fly qfsitl run in this network namespace (default: a private "
                         "loopback-only one where the machine allows it, so that no other "
                         "zenoh peer on the machine — another run's router or tools — joins "
                         "its sessions mid-flight and steps its memory)")
    args = ap.parse_args()
    # a SIGTERM ends this process through its finally blocks: the flights it started stop
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(128 + signal.SIGTERM))
    duration = SMOKE_S if args.smoke else args.hours * 3600.0
    interval = 1.0 if args.smoke else args.interval
    tmp = None if args.keep else tempfile.TemporaryDirectory(prefix="qfsitl-soak-")
    folder = Path(args.keep or tmp.name)  # type: ignore[union-attr]
    folder.mkdir(parents=True, exist_ok=True)
    mission = mission_file(duration, folder)
    print(f"soak: {duration:g} s of simulated time, outputs in {folder}; machine: "
          f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}", flush=True)
    flights = []
    base = [sys.executable, "-m", "qfsitl"]
    if args.only in (None, "simulate"):
        out = folder / "simulate"
        flights.append(fly("simulate", [*base, "simulate", "--mission", str(mission), "--out",
                                        str(out), "--quiet"], out / "timeseries.csv",
                           duration, interval, 0.05))
    if args.only in (None, "run"):
        out = folder / "run"
        instance = ports.free_instance(itertools.count(40 + os.getpid() % 40))
        tel = ["--no-telemetry"] if args.no_telemetry else []
        netns = None if args.shared_network else netns_prefix()
        print("qfsitl run flies in " + ("a private loopback-only network namespace"
                                        if netns else "this machine's network namespace"),
              flush=True)
        joiner = None if args.record_after is None else Joiner(
            [*base, "record", "--out", str(folder / "record.mcap")], args.record_after,
            netns is not None)
        flights.append(fly("run", [*(netns or []), *base, "run", "--mission", str(mission),
                                   "--out", str(out), "--quiet", "--instance", str(instance),
                                   *tel],
                           out / "timeseries.csv", duration, interval, 0.25, joiner))
    for f in flights:
        if f.returncode != 0:
            print(f"{f.name} exited {f.returncode}:\n{f.output[-3000:]}")
    report(flights, duration)
    if tmp is not None:
        tmp.cleanup()
    return 0 if all(f.returncode == 0 for f in flights) else 1


if __name__ == "__main__":
    sys.exit(main())
