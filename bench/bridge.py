"""Benchmark of the flight-stack bridges: the real-time factor of ArduCopter SITL and PX4 SITL
flying the paper's quadrotor through ``qfsitl vehicle --bridge``, side by side in one run.

Each stack flies ``tests.flightstacks.scenario`` (boot to ready, arm, take off to 2 m, hold
10 s, a 2 m step north by the stack's own position control, land, disarm) inside a
loopback-only network namespace (the stacks bind every interface), once per speed-up asked
for. Printed per run: simulated time over wall time (RTF) for boot→ready, for the 10 s hold
(steady flight: the figure that matters) and for the whole flight, the CPU seconds the
bridge and the stack spent per simulated second, the ready time, the hold errors (true
position) and the step's overshoot and 10 cm settling time. ArduPilot paces itself at
``--speedup`` (so a high one shows the ceiling); PX4 runs in lockstep as fast as the bridge
and PX4 answer each other (PX4_SIM_SPEED_FACTOR only scales its timeouts and the bridge's
freewheel before lockstep). A stack without a build (``qfsitl.runtime.flightstacks.missing``)
is skipped with the reason. Nothing here fails on time; every process is stopped by its pid.

Run: .venv/bin/python bench/bridge.py [--speedup 8 --speedup 50] [--stack px4] [--smoke]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.flightstacks.runner import run_scenario, skip_reason

STACKS = ("ardupilot", "px4")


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
    """Fly each stack at each speed-up; print the table."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--stack", action="append", choices=STACKS, help="default: both")
    p.add_argument("--speedup", action="append", type=float,
                   help="speed-up(s) to fly at (default: 8, the tests', and 50)")
    p.add_argument("--timeout", type=float, default=300.0, help="wall s per flight")
    p.add_argument("--smoke", action="store_true",
                   help="tiny size: one flight per stack, at 50x (checks the bench runs)")
    args = p.parse_args(argv)
    stacks = args.stack or list(STACKS)
    speedups = args.speedup or ([50.0] if args.smoke else [8.0, 50.0])
    header = ["stack", "speedup", "ready s", "RTF boot", "RTF hold", "RTF all", "bridge cpu",
              "stack cpu", "hold dz m", "hold xy m", "step over m", "settle s", "sim s",
              "wall s", "result"]
    rows: list[list[str]] = []
    notes: list[str] = []
    with tempfile.TemporaryDirectory(prefix="qfsitl-bench-bridge-") as tmp:
        for stack in stacks:
            reason = skip_reason(stack)
            if reason:
                notes.append(f"{stack}: skipped: {reason}")
                continue
            for s in speedups:
                r = run_scenario(stack, Path(tmp) / f"{stack}-{s:g}", speedup=s,
                                 timeout_s=args.timeout, extra=("--step", "2"))
                rows.append(row(stack, s, r))
                if not r.get("ok"):
                    notes.append(f"{stack} x{s:g}: {r.get('error')}")
                print(" ".join(rows[-1]), file=sys.stderr, flush=True)
    widths = [max(len(h), *(len(x[i]) for x in rows)) if rows else len(h)
              for i, h in enumerate(header)]
    print("  ".join(h.rjust(w) for h, w in zip(header, widths, strict=True)))
    for x in rows:
        print("  ".join(c.rjust(w) for c, w in zip(x, widths, strict=True)))
    print("RTF: simulated / wall time. cpu: CPU s per simulated s (the stack's own process; "
          "its helper processes not counted). hold: max |dz| and horizontal drift over 10 s "
          "(true position). step: 2 m north, overshoot and time to stay within 10 cm.")
    for n in notes:
        print(n)
    return 0


if __name__ == "__main__":
    sys.exit(main())
