"""Benchmark of lockstep over lossy links: missions/steps.yaml flown by ``qfsitl vehicle
--lockstep`` + ``qfsitl offboard --lockstep`` with ``--link-loss`` 0, 5 % and 20 % on both
processes, side by side (interleaved rounds, best of ``--repeat`` each).

Prints per loss: the real-time factor of the flight and its ratio to the clean one, the
vehicle's resends per period and the expected count (``expected_resends``), the fraction
dropped, and whether the metrics equal the clean flight's. Nothing here fails on time;
every process is stopped by its pid.

Run: .venv/bin/python bench/impaired.py [--repeat 2] [--losses 0,0.05,0.2] [--smoke]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.sitl_lockstep import MISSION, SMOKE_MISSION, fly_sitl
from tests.gcs import vehicle_counters


def expected_resends(p: float) -> float:
    """Resends per period at loss ``p`` each way. A period goes through at the first try if
    its datagram (the estimate and its truth, one datagram) and the answer get through, q²
    with q = 1 - p; a resend and its answer get through with q² too, so a period needs
    (1 - q²) / q² of them."""
    q2 = (1.0 - p) ** 2
    return (1.0 - q2) / q2


def fly(loss: float, mission: Path = MISSION) -> tuple[dict, dict]:
    """(the offboard's metrics, the vehicle's counters) of one flight of ``mission`` at
    ``loss``."""
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        both = ("--link-loss", str(loss)) if loss > 0 else ()
        metrics = fly_sitl(tmp, telemetry=False, both=both, mission=mission)
        return metrics, vehicle_counters(tmp / "vehicle.log")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--losses", default="0,0.05,0.2")
    ap.add_argument("--smoke", action="store_true",
                    help="tiny size: one flight of steps_short.yaml at no loss and one at "
                         "5 %% (checks the bench runs)")
    args = ap.parse_args()
    mission = MISSION
    if args.smoke:
        args.repeat, args.losses, mission = 1, "0,0.05", SMOKE_MISSION
    losses = [float(x) for x in args.losses.split(",")]
    best: dict[float, tuple[dict, dict]] = {}
    for _ in range(args.repeat):  # interleaved: a load change hits every case alike
        for p in losses:
            m, c = fly(p, mission)
            if p not in best or m["real_time_factor"] > best[p][0]["real_time_factor"]:
                best[p] = (m, c)
    clean = best[losses[0]][0]
    print(f"{'loss':>6} {'RTF':>7} {'vs clean':>9} {'resends/period':>15} {'expected':>9} "
          f"{'dropped':>8} {'same metrics':>13}")
    for p in losses:
        m, c = best[p]
        imp = c.get("impairment", {}).get("offboard", {"dropped": 0, "submitted": 1})
        same = all(m["axes"][a] == clean["axes"][a] for a in "xyz")
        ratio = m["real_time_factor"] / clean["real_time_factor"]
        print(f"{p:6.2f} {m['real_time_factor']:7.2f} {ratio:9.2f} "
              f"{c['lockstep_resends'] / c['periods']:15.3f} {expected_resends(p):9.3f} "
              f"{imp['dropped'] / imp['submitted']:8.3f} {same!s:>13}")


if __name__ == "__main__":
    main()
