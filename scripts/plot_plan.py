"""Fly a QGroundControl .plan in process and plot the track over its waypoints, geofence and
rally points: ``.venv/bin/python scripts/plot_plan.py [FILE.plan] [OUT.png]`` (default the
example of docs/ground-stations.md, ``missions/plans/square.plan`` -> ``docs/plan_square.png``).
Prints what it measured: each waypoint's closest approach, the flight time, where it landed."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from qfsitl.compose.vehicle import VehicleSetup
from qfsitl.mavlink.frames import DEFAULT_HOME, geodetic_to_nwu
from qfsitl.mavlink.px4_modes import AutoSubMode, MainMode
from sim_vehicle.flightstack.qgc_plan import load_plan

ROOT = Path(__file__).resolve().parents[1]


def nwu(lat: float, lon: float, alt: float = 0.0) -> tuple[float, float, float]:
    x, y, _ = geodetic_to_nwu(lat, lon, DEFAULT_HOME.alt_amsl_m, DEFAULT_HOME)
    return (x, y, alt)


def fly(plan_path: Path, limit_s: float = 120.0) -> tuple[dict, list, list]:
    plans = load_plan(plan_path, DEFAULT_HOME)
    setup = VehicleSetup()
    veh = setup.build_vehicle()
    fs = setup.build_flight_stack(veh)
    fs.missions.load(plans)
    fs.params.set("RTL_RETURN_ALT", 8.0)
    dt = 1.0 / setup.control_rate_hz
    n_sub = round(setup.physics_rate_hz / setup.control_rate_hz)
    fs.commander.arm(0.0)
    fs.commander.set_mode(MainMode.AUTO, AutoSubMode.MISSION, 0.0)
    rows, texts = [], []
    k = 0
    while k * dt < limit_s and (k == 0 or fs.commander.armed):
        t = k * dt
        texts += [e.text for e in fs.update(t, veh.on_ground)]
        veh.advance(fs.command(veh.measure(veh.y), t), n_sub)
        k += 1
        rows.append(((k * dt), veh.state().pos_m, fs.commander.mode_name))
    return plans, rows, texts


def main() -> int:
    plan_path = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "missions/plans/square.plan"
    out = Path(sys.argv[2]) if len(sys.argv) > 2 else ROOT / "docs/plan_square.png"
    plans, rows, texts = fly(plan_path)
    track = [p for _, p, _ in rows]
    wps = [(k, nwu(i.x, i.y, i.z)) for k, i in enumerate(plans[0]) if i.has_position()]
    for k, wp in wps:
        d = min(math.dist(p, wp) for p in track)
        print(f"item {k}: closest approach {d * 1000:.2f} mm")
    final = track[-1]
    print(f"flight {rows[-1][0]:.1f} s (to the disarm); landed at N {final[0]:.2f} m, "
          f"E {-final[1]:.2f} m; {texts[-3:]}")
    fig, ax = plt.subplots(figsize=(6.4, 6.0))
    east = [-p[1] for p in track]
    ax.plot(east, [p[0] for p in track], "-", color="tab:blue", lw=1.5, label="track (truth)")
    for k, wp in wps:
        ax.plot(-wp[1], wp[0], "o", color="tab:orange", ms=8)
        ax.annotate(f"{k}", (-wp[1], wp[0]), textcoords="offset points", xytext=(6, 6))
    fence = [nwu(i.x, i.y) for i in plans[1]]
    if fence:
        ring = [*fence, fence[0]]
        ax.plot([-p[1] for p in ring], [p[0] for p in ring], "--", color="tab:green",
                label="geofence (inclusion)")
    for i in plans[2]:
        p = nwu(i.x, i.y)
        ax.plot(-p[1], p[0], "^", color="tab:red", ms=9)
    ax.plot([], [], "^", color="tab:red", label="rally points")
    ax.plot(0, 0, "s", color="black", label="home")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(f"{plan_path.name}: AUTO.MISSION, then RTL to the nearest rally point")
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
