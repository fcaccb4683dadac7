"""Benchmark of the flight-stack bridges: how fast ``qfsitl run --stack ardupilot|px4`` flies the
paper's Fig. 2 (``missions/steps.yaml``) through real ArduCopter SITL and PX4 SITL, and where
the CPU goes, per stack.

Each stack flies the mission the way a user runs it, at the default speed (as fast as the
slowest of bridge, stack and companion goes; ``--cap F`` adds ``--stack-speed F``), inside a
loopback-only network namespace (the stacks bind every interface). While it flies, the
bench samples the CPU time (/proc/PID/stat, user + system) of every process of the run,
by role: **bridge** (``qfsitl vehicle --bridge``), **stack** (``arducopter`` / ``px4``; PX4's
short-lived ``px4-*`` command clients are shown apart as ``helpers``), **companion**
(``qfsitl offboard --stack``) and the ``qfsitl run`` launcher. The companion records its
phases (``metrics.json`` ``phases``: wall time, stack time): boot (command start to the
stack's first estimate message), EKF ready (a local position estimate), takeoff (within
0.1 m of the start pose), settle (the settle rule), mission (Fig. 2's 60 s) and hand-over;
the processes' ``QFSITL_PHASES`` marks (``qfsitl.runtime.phases``) the rest of the command:
files (the companion's CSV, metrics and plots), stop (the companion's exit, the launcher
stopping the stack, then the bridge) and exit.

Printed per stack and phase: wall s, simulated s, real-time factor (simulated / wall) and
each role's CPU seconds per simulated second; then the whole command's wall time, and for
the mission the ceilings the CPU figures imply on this machine: the stack's own
(1 / stack CPU per simulated s: it cannot go faster even on a free core) and the lockstep's
(1 / (stack + bridge), the two take turns), with how close the mission came to the lower.
``--alone`` also flies ``tests.flightstacks.scenario`` (the stack's own take-off, hold and
step on the bridge, no companion) at ``--speedup``, the stack-alone table of before.
A stack without a build is skipped with the reason. Nothing here fails on time; every
process is stopped by its pid.

Run: .venv/bin/python bench/bridge.py [--stack px4] [--cap 4] [--alone] [--smoke]
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from qfsitl.runtime import flightstacks as fs
from qfsitl.runtime import phases
from tests.flightstacks.runner import free_instance, run_scenario, skip_reason
from tests.sitl import MISSIONS, qfsitl, spawn

STACKS = ("ardupilot", "px4")
ROLES = ("bridge", "stack", "companion", "helpers", "launcher")
PHASES = ("boot", "ekf_ready", "takeoff", "settle", "mission", "handover")
SAMPLE_S = 0.1
_TICK = os.sysconf("SC_CLK_TCK")


def _stat(pid: int) -> tuple[int, float] | None:
    """(parent pid, user + system CPU s) of a live process, or None."""
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return int(f[1]), (int(f[11]) + int(f[12])) / _TICK


def role_of(argv: list[str]) -> str | None:
    """Which part of a run a process is, from its command line (None: not counted)."""
    if not argv:
        return None
    exe = Path(argv[0]).name
    if exe == "arducopter" or exe == "px4":
        return "stack"
    if exe.startswith("px4-"):
        return "helpers"
    if "qfsitl" in argv:
        sub = argv[argv.index("qfsitl") + 1:argv.index("qfsitl") + 2]
        return {"vehicle": "bridge", "offboard": "companion", "run": "launcher"}.get(
            sub[0] if sub else "")
    return None


class CpuSampler:
    """CPU time per role of every descendant of ``root``, sampled every ``SAMPLE_S``."""

    def __init__(self, root: int, log: Path | None = None) -> None:
        self.root = root
        self.log = log  # the companion's streamed timeseries: when its rows were written
        self.log_rows: list[tuple[float, float]] = []  # (wall, mission time of the last row)
        self.samples: dict[int, list[tuple[float, float]]] = {}  # pid -> (wall, cpu s)
        self.roles: dict[int, str] = {}
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._done.is_set():
            self.sample()
            self._done.wait(SAMPLE_S)

    def sample(self) -> None:
        """One look at the process tree (and at the log's last row)."""
        now = time.time()
        if self.log is not None and self.log.exists():
            with contextlib.suppress(OSError, ValueError, IndexError), \
                    open(self.log, "rb") as fh:
                fh.seek(max(0, fh.seek(0, os.SEEK_END) - 4096))  # the tail only
                rows = fh.read().rstrip(b"\n").rsplit(b"\n", 2)
                if len(rows) > 2:  # the last complete row, not the header
                    self.log_rows.append((now, float(rows[-2].split(b",", 1)[0])))
        parent: dict[int, int] = {}
        cpu: dict[int, float] = {}
        for d in os.listdir("/proc"):
            if d.isdigit():
                st = _stat(int(d))
                if st is not None:
                    parent[int(d)], cpu[int(d)] = st
        tree = {self.root}
        grew = True
        while grew:
            new = {p for p, pp in parent.items() if pp in tree and p not in tree}
            tree |= new
            grew = bool(new)
        for pid in tree:
            if pid not in self.roles:
                try:
                    argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
                except OSError:
                    continue
                role = role_of([a.decode(errors="replace") for a in argv if a])
                if role is None:
                    continue
                self.roles[pid] = role
            if pid in cpu:
                self.samples.setdefault(pid, []).append((now, cpu[pid]))

    def stop(self) -> None:
        """Stop sampling (after one last look)."""
        self._done.set()
        self._thread.join()

    def cpu_at(self, role: str, wall: float) -> float:
        """CPU seconds the processes of ``role`` had spent by wall time ``wall``."""
        total = 0.0
        for pid, r in self.roles.items():
            if r != role:
                continue
            before = [c for t, c in self.samples.get(pid, []) if t <= wall]
            total += before[-1] if before else 0.0
        return total


def fly(stack: str, mission: Path, out: Path, cap: float | None, timeout_s: float
        ) -> dict[str, Any]:
    """One ``qfsitl run --stack`` flight; wall time, metrics and the CPU samples."""
    prefix = fs.netns_prefix()
    assert prefix is not None
    cmd = [*prefix, *qfsitl("run", "--stack", stack, "--instance", str(free_instance(stack)),
                            "--mission", str(mission), "--out", str(out), "--quiet")]
    if cap is not None:
        cmd += ["--stack-speed", f"{cap:g}"]
    marks = out.with_suffix(".phases")  # QFSITL_PHASES: the end of the command, per process
    t0 = time.time()
    proc = spawn(cmd, out.with_suffix(".log"), env={phases.ENV: str(marks)})
    sampler = CpuSampler(proc.pid, out / "timeseries.csv")
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(60)
    t1 = time.time()
    sampler.stop()
    metrics_file = out / "metrics.json"
    metrics = json.loads(metrics_file.read_text()) if metrics_file.exists() else {}
    return {"t0": t0, "t1": t1, "rc": proc.returncode, "metrics": metrics, "cpu": sampler,
            "marks": read_marks(marks)}


#: the end of the command after the companion's hand-over: (row, process, phase mark that ends
#: it; qfsitl.runtime.phases): its files (CSV, metrics, plots), then the companion's exit and
#: the launcher stopping the stack and the bridge; "exit" runs to the command's end
END_PHASES = (("files", "offboard", "files"), ("stop", "run", "shutdown"), ("exit", "", ""))


def read_marks(path: Path) -> dict[tuple[str, str], float]:
    """(process, phase) -> the wall time (time.time) of its first QFSITL_PHASES mark."""
    got: dict[tuple[str, str], float] = {}
    with contextlib.suppress(OSError):
        for line in path.read_text().splitlines():
            f = line.split(maxsplit=3)
            if len(f) == 4:
                with contextlib.suppress(ValueError):
                    got.setdefault((f[2], f[3]), float(f[0]))
    return got


def phase_table(stack: str, r: dict[str, Any]) -> tuple[list[list[str]], list[str]]:
    """Rows (per phase and the whole command) and notes of one flight."""
    m, cpu = r["metrics"], r["cpu"]
    marks = {p["phase"]: p for p in m.get("phases", []) if p.get("stack_s") is not None}
    bounds = [("", r["t0"], 0.0)] + [(n, marks[n]["wall_s"], marks[n]["stack_s"])
                                    for n in PHASES if n in marks]
    if not marks and cpu.log_rows:  # a companion that records no phases (an older one):
        (w0, s0), (w1, s1) = cpu.log_rows[0], cpu.log_rows[-1]  # the mission from its log
        w1 = min(w for w, t in cpu.log_rows if t == s1)
        bounds = [("", w0, s0), ("mission", w1, s1)]
    rows: list[list[str]] = []
    per_sim: dict[str, dict[str, float]] = {}

    def add(name: str, w0: float, s0: float, w1: float, s1: float) -> None:
        sim = s1 - s0
        figs = {role: (cpu.cpu_at(role, w1) - cpu.cpu_at(role, w0)) / sim if sim > 0 else
                float("nan") for role in ROLES}
        per_sim[name] = figs
        rtf = sim / (w1 - w0) if w1 > w0 else float("nan")
        rows.append([stack, name, f"{w1 - w0:.1f}", f"{sim:.1f}", f"{rtf:.1f}",
                     *(f"{figs[role]:.3f}" for role in ROLES)])

    for (_, w0, s0), (name, w1, s1) in itertools.pairwise(bounds):
        add(name, w0, s0, w1, s1)
    if marks:  # after the hand-over no simulated time passes: wall s only
        w0 = bounds[-1][1]
        for name, process, phase in END_PHASES:
            w1 = r["marks"].get((process, phase), r["t1"]) if process else r["t1"]
            if w1 >= w0:
                rows.append([stack, name, f"{w1 - w0:.1f}", "0.0", "-", *("-" for _ in ROLES)])
                w0 = w1
    if marks:
        add("whole command", r["t0"], 0.0, r["t1"], bounds[-1][2])
    notes = [f"{stack}: whole command {r['t1'] - r['t0']:.1f} s wall, exit {r['rc']}, "
             f"Fig. 2 complete: {m.get('complete')}; estimates skipped in the mission "
             f"{m.get('estimates_skipped_mission')} (periods flown {m.get('periods_flown')}), "
             f"streams stopped {m.get('streams_stopped')}"]
    axes = m.get("axes") or {}
    if axes:
        notes.append(f"{stack}: actual - ideal, RMS / max of the step: " + ", ".join(
            f"{a} {100 * axes[a]['rms_fraction']:.1f} / {100 * axes[a]['max_fraction']:.1f} %"
            for a in "xyz" if a in axes and axes[a].get("rms_fraction") is not None))
    mis = per_sim.get("mission")
    if mis and mis["stack"] > 0:
        own = 1.0 / mis["stack"]
        lock = 1.0 / (mis["stack"] + mis["bridge"])
        got = float(rows[[x[1] for x in rows].index("mission")][4])
        notes.append(f"{stack}: RTF mission {got:.1f}x; ceilings from its CPU: the stack's own "
                     f"{own:.1f}x, stack + bridge in turns {lock:.1f}x: the mission flew at "
                     f"{100 * got / min(own, lock):.0f} % of the lower"
                     + (" (below 8x: the stack's own CPU caps it)" if own < 8 else ""))
    return rows, notes


def print_table(header: list[str], rows: list[list[str]]) -> None:
    """Right-aligned columns."""
    widths = [max(len(h), *(len(x[i]) for x in rows)) if rows else len(h)
              for i, h in enumerate(header)]
    print("  ".join(h.rjust(w) for h, w in zip(header, widths, strict=True)))
    for x in rows:
        print("  ".join(c.rjust(w) for c, w in zip(x, widths, strict=True)))


def row(stack: str, speedup: float, r: dict) -> list[str]:
    """One table row from a scenario result."""
    seg = r.get("rtf_segments") or {}
    hold = r.get("hold") or {}

    def f(x: object, fmt: str = "{:.1f}") -> str:
        return fmt.format(x) if isinstance(x, (int, float)) else "-"

    step = r.get("step") or {}
    cpu = r.get("cpu_s") or {}
    sim = r.get("sim_s") or 0.0

    def per_sim(x: object) -> object:
        return x / sim if isinstance(x, (int, float)) and sim else None

    return [stack, f(speedup, "{:g}"), f(r.get("t_ready_s")),
            f(seg.get("connected->ready")), f(seg.get("hold_start->hold_end")),
            f(seg.get("connected->disarmed")), f(per_sim(cpu.get("bridge")), "{:.2f}"),
            f(per_sim(cpu.get("stack")), "{:.2f}"), f(hold.get("max_dz_m"), "{:.3f}"),
            f(hold.get("max_horiz_from_start_m"), "{:.3f}"), f(step.get("overshoot_m"), "{:.2f}"),
            f(step.get("t_settle_10cm_s")), f(sim), f(r.get("wall_s")),
            "ok" if r.get("ok") else f"FAILED at {r.get('phase')}"]


def main(argv: list[str] | None = None) -> int:
    """Fly each stack; print the phase table (and the stack-alone table with --alone)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--stack", action="append", choices=STACKS, help="default: both")
    p.add_argument("--mission", default=str(MISSIONS / "steps.yaml"),
                   help="default: Fig. 2, missions/steps.yaml")
    p.add_argument("--cap", type=float, default=None,
                   help="run --stack-speed F (default: none, as fast as it goes)")
    p.add_argument("--alone", action="store_true",
                   help="also the stack's own flight on the bridge (no companion)")
    p.add_argument("--speedup", action="append", type=float,
                   help="--alone: speed-up(s) to fly at (default 50)")
    p.add_argument("--timeout", type=float, default=300.0, help="wall s per flight")
    p.add_argument("--smoke", action="store_true",
                   help="tiny size: the short steps (missions/steps_short.yaml), no --alone")
    args = p.parse_args(argv)
    stacks = args.stack or list(STACKS)
    mission = MISSIONS / "steps_short.yaml" if args.smoke else Path(args.mission)
    header = ["stack", "phase", "wall s", "sim s", "RTF", *(f"{r} cpu/sim s" for r in ROLES)]
    rows: list[list[str]] = []
    alone: list[list[str]] = []
    notes: list[str] = []
    with tempfile.TemporaryDirectory(prefix="qfsitl-bench-bridge-") as tmp:
        for stack in stacks:
            reason = skip_reason(stack)
            if reason:
                notes.append(f"{stack}: skipped: {reason}")
                continue
            r = fly(stack, mission, Path(tmp) / stack, args.cap, args.timeout)
            more, text = phase_table(stack, r)
            rows += more
            notes += text
            for x in more:
                print(" ".join(x), file=sys.stderr, flush=True)
            for s in (args.speedup or [50.0]) if args.alone and not args.smoke else []:
                res = run_scenario(stack, Path(tmp) / f"{stack}-alone-{s:g}", speedup=s,
                                   timeout_s=args.timeout, extra=("--step", "2"))
                alone.append(row(stack, s, res))
                if not res.get("ok"):
                    notes.append(f"{stack} alone x{s:g}: {res.get('error')}")
    print(f"qfsitl run --stack, {mission.name}, "
          + ("uncapped" if args.cap is None else f"--stack-speed {args.cap:g}")
          + f", {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}")
    print_table(header, rows)
    print("RTF: simulated / wall time per phase (boot: from the command's start). cpu/sim s: "
          "CPU s of the role's processes per simulated s (helpers: PX4's px4-* clients).")
    if alone:
        print("\nthe stack alone on the bridge (tests.flightstacks.scenario, no companion):")
        print_table(["stack", "speedup", "ready s", "RTF boot", "RTF hold", "RTF all",
                     "bridge cpu", "stack cpu", "hold dz m", "hold xy m", "step over m",
                     "settle s", "sim s", "wall s", "result"], alone)
    for n in notes:
        print(n)
    return 0


if __name__ == "__main__":
    sys.exit(main())
