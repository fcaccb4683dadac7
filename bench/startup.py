"""Benchmark of start-up: where the wall time of what a user types goes, phase by phase.

Runs, each ``--repeat`` times (the median is printed), as a user would from the checkout:

- ``qfsitl --help``
- ``qfsitl simulate --mission missions/steps.yaml`` (Fig. 2, with its CSV, JSON and plots)
- ``qfsitl run --mission missions/steps.yaml`` (vehicle and offboard in lockstep)

with ``QFSITL_PHASES`` set (``qfsitl.runtime.phases``): every process of the run notes when
it ends a phase; the lines of all processes ordered by time give each interval to the phase
that ended it, and the time from the last note to the command's exit is the shutdown. The
table puts the three commands side by side, phase by phase, with the total, the targets
(``--help`` 0.3 s, ``simulate`` 1.5 s, ``run`` 3 s) and, for ``run``, the peak resident
memory of the launcher process (read from /proc while it runs; target 80 MB). Nothing here
fails on time.

Run: .venv/bin/python bench/startup.py [--repeat 3] [--smoke]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from qfsitl.mavlink.ports import ZENOH_INSTANCE_BASES
from qfsitl.runtime import phases, ports

ROOT = Path(__file__).resolve().parents[1]
MISSION = "missions/steps.yaml"
SMOKE_MISSION = "missions/steps_short.yaml"
TARGETS_S = {"--help": 0.3, "simulate": 1.5, "run": 3.0}
LAUNCHER_RSS_TARGET_MB = 80.0
INSTANCES = range(1, 10)
TCP_BASES = ZENOH_INSTANCE_BASES  # telemetry: vehicle and offboard zenoh listeners, + N
TIMEOUT_S = 300.0


def commands(mission: str, out: Path) -> dict[str, list[str]]:
    """The command lines, by the name of their column."""
    q = [sys.executable, "-m", "qfsitl"]
    inst = str(ports.free_instance(INSTANCES, TCP_BASES))
    return {
        "--help": [*q, "--help"],
        "simulate": [*q, "simulate", "--mission", mission, "--out", str(out / "sim"),
                     "--quiet"],
        "run": [*q, "run", "--mission", mission, "--out", str(out / "run"), "--quiet",
                "--instance", inst],
    }


def _peak_rss_mb(pid: int) -> float | None:
    """VmHWM of ``pid`` in MB (None once it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def time_once(cmd: list[str], marks: Path) -> tuple[dict[str, float], float, float]:
    """Run ``cmd`` once: seconds per phase, the total, the launcher's peak RSS (MB)."""
    marks.unlink(missing_ok=True)
    env = dict(os.environ, **{phases.ENV: str(marks)})
    t0 = time.time()
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    rss = 0.0
    try:
        while proc.poll() is None:
            rss = max(rss, _peak_rss_mb(proc.pid) or 0.0)
            if time.time() - t0 > TIMEOUT_S:
                raise RuntimeError(f"{' '.join(cmd)}: no end after {TIMEOUT_S} s")
            time.sleep(0.02)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, 9)
            proc.wait()
    t_end = time.time()
    err = proc.stderr.read() if proc.stderr else ""
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)}: exit {proc.returncode}\n{err[-2000:]}")
    lines = marks.read_text().split("\n") if marks.exists() else []
    notes = sorted((float(t), phase) for t, _pid, _proc, phase in
                   (line.split() for line in lines if line.strip()))
    out = dict.fromkeys(phases.PHASES, 0.0)
    prev = t0
    for t, phase in notes:
        out[phase] += max(t - prev, 0.0)
        prev = max(prev, t)
    # a process that notes nothing (``--help`` ends in its parser) spent it all starting
    out["shutdown" if notes else "imports"] += t_end - prev
    return out, t_end - t0, rss


def measure(cmd: list[str], repeat: int, marks: Path) -> tuple[dict[str, float], float, float]:
    """Median over ``repeat`` runs of each phase and of the total; the largest RSS."""
    runs = [time_once(cmd, marks) for _ in range(repeat)]
    med = {k: statistics.median(r[0][k] for r in runs) for k in phases.PHASES}
    return med, statistics.median(r[1] for r in runs), max(r[2] for r in runs)


def table(results: dict[str, tuple[dict[str, float], float, float]]) -> str:
    """The phases side by side (seconds), the totals, the targets."""
    names = list(results)
    w = max(len(v) for v in phases.PHASES.values()) + 2
    head = "phase".ljust(w) + "".join(n.rjust(11) for n in names)
    rows = [head, "-" * len(head)]
    for key, label in phases.PHASES.items():
        if any(results[n][0][key] > 0.0005 for n in names):
            rows.append(label.ljust(w) + "".join(f"{results[n][0][key]:11.3f}" for n in names))
    rows.append("-" * len(head))
    rows.append("total (s)".ljust(w) + "".join(f"{results[n][1]:11.3f}" for n in names))
    rows.append("target (s)".ljust(w) + "".join(f"{TARGETS_S[n]:11.1f}" for n in names))
    rows.append("total / target".ljust(w)
                + "".join(f"{results[n][1] / TARGETS_S[n]:11.2f}" for n in names))
    rows.append("peak RSS of the process (MB)".ljust(w)
                + "".join(f"{results[n][2]:11.0f}" for n in names))
    return "\n".join(rows)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=3, help="runs of each command (median)")
    ap.add_argument("--smoke", action="store_true",
                    help="tiny size: one run each of a short mission (checks the bench runs)")
    a = ap.parse_args()
    repeat = 1 if a.smoke else a.repeat
    mission = SMOKE_MISSION if a.smoke else MISSION
    with tempfile.TemporaryDirectory(prefix="qfsitl-startup-") as tmp:
        out = Path(tmp)
        results = {}
        for name, cmd in commands(mission, out).items():
            print(f"timing {name} ({repeat}x) ...", flush=True)
            results[name] = measure(cmd, repeat, out / "phases.txt")
    print(f"\nstart-up, phase by phase: {mission}, median of {repeat}, wall seconds "
          f"(load average {os.getloadavg()[0]:.2f})")
    print(table(results))
    rss = results["run"][2]
    print(f"\nqfsitl run launcher: peak RSS {rss:.0f} MB (target {LAUNCHER_RSS_TARGET_MB:.0f} MB, "
          f"ratio {rss / LAUNCHER_RSS_TARGET_MB:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
