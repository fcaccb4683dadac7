"""The scenario's flight, phase by phase: connect, streams, ready, arm, take off, climb,
hold (measured), the stack's hover thrust, an optional step north, land, disarm.

``fly`` runs the phases in order; each fills ``result`` as it goes (``phase`` = the last
one completed) and every wait is in the stack's simulated seconds (``Gcs.wait``).
ArduCopter: GUIDED, MAV_CMD_NAV_TAKEOFF to ``--alt``, LAND mode; PX4: MAV_CMD_NAV_TAKEOFF
with MIS_TAKEOFF_ALT (then its AUTO.LOITER), MAV_CMD_NAV_LAND.
"""

from __future__ import annotations

import argparse
import math
import subprocess
import time
from dataclasses import dataclass, field
from typing import Any

from pymavlink import mavutil

from qfsitl.apps.offboard.approach import SETTLE_S, START_VEL_M_S
from qfsitl.mavlink.ardupilot_modes import CopterMode
from qfsitl.mavlink.px4_modes import AutoSubMode, MainMode, decode_custom_mode
from qfsitl.runtime import flightstacks as fs
from tests.flightstacks.seen import EARTH_RADIUS_M, Seen
from tests.flightstacks.stack_gcs import Gcs

Position = tuple[float, float, float]


@dataclass
class Hold:
    """Errors over the hold window."""

    t_start: float | None = None
    start_truth: Position | None = None
    start_est: Position | None = None
    samples: int = 0
    max_dz_m: float = 0.0
    max_horiz_from_start_m: float = 0.0
    max_horiz_from_takeoff_m: float = 0.0
    est_max_dz_m: float = 0.0
    est_max_horiz_m: float = 0.0
    max_tilt_rad: float = 0.0
    rate_sq_sum: float = 0.0
    att_samples: int = 0
    yaw0: float | None = None
    max_yaw_dev_rad: float = 0.0
    dz: list[float] = field(default_factory=list)
    modes: set[int] = field(default_factory=set)


@dataclass
class Flight:
    """One flight: the ground station, the command line, the result being filled, and the
    positions the later phases measure from."""

    gcs: Gcs
    args: argparse.Namespace
    result: dict[str, Any]
    marks: dict[str, tuple[float, float]] = field(default_factory=dict)
    ground_truth: Position | None = None
    takeoff_truth: Position | None = None
    est0: Position | None = None
    t_takeoff: float = 0.0  # simulated s of the acked take-off command

    @property
    def seen(self) -> Seen:
        return self.gcs.seen

    @property
    def stack(self) -> str:
        return str(self.args.stack)

    def mark(self, name: str) -> None:
        """(simulated, wall) time of a phase boundary; the bench's real-time factors."""
        self.marks[name] = (round(self.seen.t_s, 3), round(time.monotonic(), 3))

    def phase(self, name: str) -> None:
        """The last phase completed."""
        self.result["phase"] = name


def _horiz(a: Position, b: Position) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


# --- the phases ---------------------------------------------------------------------------


def fly(gcs: Gcs, args: argparse.Namespace, result: dict[str, Any]) -> None:
    """The phases; fills ``result`` as it goes (``phase`` = the last one completed)."""
    f = Flight(gcs, args, result, marks=result.setdefault("marks", {}))
    request_streams = stream_requester(f)
    wait_connected(f)
    wait_streaming(f, request_streams)
    wait_ready(f, request_streams)
    arm(f)
    take_off(f)
    climb(f)
    hold(f)
    hover_thrust(f)
    if args.step > 0:
        result["step"] = fly_step(gcs, args, result)
        f.phase("stepped")
    land(f)
    result["rtf_segments"] = rtf_segments(f.marks)


def stream_requester(f: Flight) -> Any:
    """The function that asks for the streams the scenario needs (resent until they
    arrive; the stacks drop requests while booting)."""
    streams = {"LOCAL_POSITION_NED": (32, 20.0), "ATTITUDE": (30, 20.0), "SYS_STATUS": (1, 2.0),
               "EXTENDED_SYS_STATE": (245, 2.0)}
    if f.stack == "ardupilot":
        streams.update({"SIM_STATE": (108, 20.0), "EKF_STATUS_REPORT": (193, 2.0),
                        "SYSTEM_TIME": (2, 2.0)})
    else:
        streams.update({"HIL_STATE_QUATERNION": (115, 20.0), "ESTIMATOR_STATUS": (230, 2.0)})
    # PX4's GCS link streams these at 50 Hz (px4-rc.mavlink): slowed down, the GCS shares
    # the CPU with the stack and the bridge. POSITION_TARGET_LOCAL_NED, GLOBAL_POSITION_INT,
    # ATTITUDE_QUATERNION, ATTITUDE_TARGET, SERVO_OUTPUT_RAW.
    slow = (85, 33, 31, 83, 36) if f.stack == "px4" else ()

    def request_streams() -> None:
        for mid in slow:
            f.gcs.set_interval(mid, 1.0)
        for name, (mid, hz) in streams.items():
            if f.seen.counts.get(name, 0) < 3:
                f.gcs.set_interval(mid, hz)

    return request_streams


def wait_connected(f: Flight) -> None:
    """The stack's first HEARTBEAT."""
    f.gcs.wait("first heartbeat", lambda: f.seen.heartbeat is not None, sim_s=1e9)
    f.phase("connected")
    f.mark("connected")


def wait_streaming(f: Flight, request_streams: Any) -> None:
    """The streams the phases need (three messages each) and a true position."""
    seen = f.seen
    required = ("LOCAL_POSITION_NED", "SYS_STATUS", "SIM_STATE" if f.stack == "ardupilot"
                else "HIL_STATE_QUATERNION")  # the others are reported when they come

    def need_streams() -> bool:
        return all(seen.counts.get(n, 0) >= 3 for n in required) and seen.truth is not None

    f.gcs.wait("streams", need_streams, sim_s=60.0, every=request_streams, every_sim_s=3.0)
    f.ground_truth = seen.truth
    f.phase("streaming")


#: simulated s PX4's estimate may take to come to rest after its pre-arm checks pass (the
#: transient seen works off within seconds)
REST_TIMEOUT_S = 60.0


def wait_ready(f: Flight, request_streams: Any) -> None:
    """Pre-arm checks passed and the EKF has an absolute position; PX4's estimate also at
    rest, as the companion starts only on (below ``START_VEL_M_S`` for ``SETTLE_S``): a
    loaded machine can leave EKF2 booting with a vertical velocity the vehicle does not
    have (docs/flight-stacks.md, PX4's EKF2 and merged IMU samples; ci53 armed on −0.14 m/s
    and held 0.34 m high), which PX4's pre-arm checks let through and it works off on the
    ground within seconds."""
    seen = f.seen

    def ready() -> bool:  # (PX4: from ESTIMATOR_STATUS, GLOBAL_POSITION_INT only where
        # that never comes)
        if f.stack == "ardupilot":
            ekf: tuple[str, ...] = ("ekf_pos_abs", "ekf_using_gps")
        elif seen.counts.get("ESTIMATOR_STATUS"):
            ekf = ("ekf_pos_abs",)
        else:
            ekf = ("global_position",)
        return "prearm_ok" in seen.firsts and any(k in seen.firsts for k in ekf)

    f.gcs.wait("pre-arm checks and EKF position", ready, sim_s=f.args.ready_timeout,
               every=request_streams, every_sim_s=3.0)
    f.result["t_ready_s"] = round(seen.t_s, 3)
    f.result["est_speed_at_ready_m_s"] = seen.est_speed_m_s
    if f.stack == "px4":
        rest_since: float | None = None  # since when every estimate was below

        def sample(s: Seen, kind: str) -> None:
            nonlocal rest_since
            if kind != "LOCAL_POSITION_NED":
                return
            still = s.est_speed_m_s is not None and s.est_speed_m_s < START_VEL_M_S
            rest_since = (s.t_s if rest_since is None else rest_since) if still else None

        def at_rest() -> bool:
            return rest_since is not None and seen.t_s - rest_since >= SETTLE_S

        seen.watchers.append(sample)
        try:
            f.gcs.wait("EKF2's estimate at rest", at_rest, sim_s=REST_TIMEOUT_S,
                       every=request_streams, every_sim_s=3.0)
        finally:
            seen.watchers.remove(sample)
        f.result["t_at_rest_s"] = round(seen.t_s, 3)
    f.phase("ready")
    f.mark("ready")
    if f.stack == "px4":
        f.result["px4_check_before_arm"] = px4_tool(f.args, "commander", "check")
        f.result["px4_ekf2_status"] = px4_tool(f.args, "ekf2", "status")


def arm(f: Flight) -> None:
    """(ArduCopter: GUIDED first) arm, until the HEARTBEAT says armed."""
    gcs, seen, mav, result = f.gcs, f.seen, mavutil.mavlink, f.result
    if f.stack == "ardupilot":
        gcs.wait("GUIDED mode", lambda: seen.custom_mode == CopterMode.GUIDED, sim_s=20.0,
                 every=lambda: gcs.send_command(mav.MAV_CMD_DO_SET_MODE, 1, CopterMode.GUIDED),
                 every_sim_s=2.0)
        f.phase("guided")
    t_arm_cmd = seen.t_s
    result["t_arm_ack_s"] = gcs.command_acked("arm", mav.MAV_CMD_COMPONENT_ARM_DISARM, 1,
                                              sim_s=60.0)
    gcs.wait("armed heartbeat", lambda: seen.armed, sim_s=5.0)
    result["arm_attempt_s"] = round(result["t_arm_ack_s"] - t_arm_cmd, 3)
    f.phase("armed")
    f.takeoff_truth = seen.truth
    f.est0 = seen.est


def take_off(f: Flight) -> None:
    """MAV_CMD_NAV_TAKEOFF (ArduCopter: to ``--alt``; PX4: to its MIS_TAKEOFF_ALT)."""
    gcs, mav = f.gcs, mavutil.mavlink
    if f.stack == "ardupilot":
        gcs.command_acked("takeoff", mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, f.args.alt,
                          sim_s=10.0)
    else:
        nan = float("nan")
        gcs.command_acked("takeoff", mav.MAV_CMD_NAV_TAKEOFF, nan, 0, 0, nan, nan, nan, nan,
                          sim_s=10.0)
    f.t_takeoff = f.seen.t_s
    f.result["t_takeoff_cmd_s"] = round(f.t_takeoff, 3)
    f.phase("taking off")


def climb(f: Flight) -> None:
    """Until the true height is within ``--reach-tol`` of ``--alt``."""
    seen, alt = f.seen, f.args.alt

    def reached() -> bool:
        return seen.truth is not None and abs(seen.truth[2] - alt) <= f.args.reach_tol

    f.gcs.wait(f"reach {alt:g} m", reached, sim_s=f.args.climb_timeout)
    f.result["t_reached_s"] = round(seen.t_s, 3)
    f.result["climb_s"] = round(seen.t_s - f.t_takeoff, 3)
    f.phase("reached")


def hold(f: Flight) -> None:
    """``--hold`` simulated seconds, every truth, estimate, mode and attitude sample
    measured (``hold_sampler``); ``result["hold"]`` the summary."""
    seen = f.seen
    f.mark("hold_start")
    h = Hold(t_start=seen.t_s, start_truth=seen.truth, start_est=seen.est)
    sample = hold_sampler(h, f.args.alt, f.takeoff_truth, f.est0)
    seen.watchers.append(sample)
    t_hold_end = seen.t_s + f.args.hold
    f.gcs.wait("hold", lambda: seen.t_s >= t_hold_end, sim_s=f.args.hold + 5.0)
    seen.watchers.remove(sample)
    f.mark("hold_end")
    f.result["hold"] = hold_report(h, f.args.hold, seen.armed)
    if f.stack == "px4":
        loiter = (MainMode.AUTO, AutoSubMode.LOITER)
        f.result["hold"]["loiter"] = all(decode_custom_mode(m) == loiter for m in h.modes)
    else:
        f.result["hold"]["guided"] = h.modes == {CopterMode.GUIDED}
    f.phase("held")


def hold_sampler(hold: Hold, alt: float, takeoff_truth: Position | None,
                 est0: Position | None) -> Any:
    """The watcher that folds each message of the hold window into ``hold``."""

    def sample(s: Seen, kind: str) -> None:
        if kind in ("SIM_STATE", "HIL_STATE_QUATERNION") and s.truth is not None:
            hold.samples += 1
            hold.max_dz_m = max(hold.max_dz_m, abs(s.truth[2] - alt))
            hold.max_horiz_from_start_m = max(hold.max_horiz_from_start_m,
                                              _horiz(s.truth, hold.start_truth))
            hold.max_horiz_from_takeoff_m = max(hold.max_horiz_from_takeoff_m,
                                                _horiz(s.truth, takeoff_truth))
            hold.dz.append(s.truth[2] - alt)
        elif kind == "LOCAL_POSITION_NED" and s.est is not None and est0 is not None:
            hold.est_max_dz_m = max(hold.est_max_dz_m, abs(s.est[2] - est0[2] - alt))
            if hold.start_est is not None:
                hold.est_max_horiz_m = max(hold.est_max_horiz_m, _horiz(s.est, hold.start_est))
        elif kind == "HEARTBEAT":
            hold.modes.add(s.custom_mode)
        elif kind == "ATTITUDE" and s.att is not None:
            roll, pitch, yaw, p, q, r = s.att
            hold.att_samples += 1
            hold.max_tilt_rad = max(hold.max_tilt_rad, abs(roll), abs(pitch))
            hold.rate_sq_sum += p * p + q * q + r * r
            if hold.yaw0 is None:
                hold.yaw0 = yaw
            d = math.atan2(math.sin(yaw - hold.yaw0), math.cos(yaw - hold.yaw0))
            hold.max_yaw_dev_rad = max(hold.max_yaw_dev_rad, abs(d))

    return sample


def hold_report(hold: Hold, window_s: float, armed: bool) -> dict[str, Any]:
    """The hold window's numbers, as the result reports them (m, deg, deg/s)."""
    dz = hold.dz
    return {
        "window_s": window_s, "samples": hold.samples, "max_dz_m": round(hold.max_dz_m, 4),
        "max_horiz_from_start_m": round(hold.max_horiz_from_start_m, 4),
        "max_horiz_from_takeoff_m": round(hold.max_horiz_from_takeoff_m, 4),
        "est_max_dz_m": round(hold.est_max_dz_m, 4),
        "est_max_horiz_m": round(hold.est_max_horiz_m, 4),
        "modes": sorted(hold.modes), "armed_throughout": armed,
        # the stack's attitude estimate over the window: how calm the hover is
        "max_tilt_deg": round(math.degrees(hold.max_tilt_rad), 2),
        "rms_rate_deg_s": round(math.degrees(math.sqrt(hold.rate_sq_sum / hold.att_samples)), 3)
        if hold.att_samples else None,
        "max_yaw_change_deg": round(math.degrees(hold.max_yaw_dev_rad), 2),
        # where the max comes from: the approach (the window opens at alt - reach_tol when
        # climbing), an overshoot, or the hover itself (the second half of the window)
        "dz_first_m": round(dz[0], 4) if dz else None,
        "overshoot_m": round(max(dz), 4) if dz else None,
        "rms_dz_m": round(math.sqrt(sum(d * d for d in dz) / len(dz)), 4) if dz else None,
        "max_dz_second_half_m": round(max(abs(d) for d in dz[len(dz) // 2:]), 4)
        if dz else None,
    }


def hover_thrust(f: Flight) -> None:
    """The stack's own hover-thrust estimate after the hold (the thrust model's check:
    m g / (4 b Ω_max²) = 0.189 for Table I)."""
    gcs, seen = f.gcs, f.seen
    if f.stack == "ardupilot":
        seen.params.pop("MOT_THST_HOVER", None)
        gcs.wait("MOT_THST_HOVER", lambda: "MOT_THST_HOVER" in seen.params, sim_s=5.0,
                 every=lambda: gcs.conn.mav.param_request_read_send(
                     gcs.target_sys, gcs.target_comp, b"MOT_THST_HOVER", -1), every_sim_s=1.0)
        f.result["hover_thrust_learned"] = round(seen.params["MOT_THST_HOVER"], 4)
    else:
        f.result["px4_hover_thrust_estimate"] = px4_tool(f.args, "listener",
                                                         "hover_thrust_estimate")


def land(f: Flight) -> None:
    """ArduCopter LAND mode / PX4 MAV_CMD_NAV_LAND; touch-down (true height < 5 cm), then
    the stack disarms by itself."""
    gcs, seen, mav, result = f.gcs, f.seen, mavutil.mavlink, f.result
    if f.stack == "ardupilot":
        gcs.wait("LAND mode", lambda: seen.custom_mode == CopterMode.LAND, sim_s=10.0,
                 every=lambda: gcs.send_command(mav.MAV_CMD_DO_SET_MODE, 1, CopterMode.LAND),
                 every_sim_s=2.0)
    else:
        gcs.command_acked("land", mav.MAV_CMD_NAV_LAND, 0, 0, 0, float("nan"), float("nan"),
                          float("nan"), float("nan"), sim_s=10.0)
    t_land = seen.t_s
    f.phase("landing")
    gcs.wait("touch down", lambda: seen.truth is not None and seen.truth[2] < 0.05,
             sim_s=f.args.land_timeout)
    result["t_touchdown_s"] = round(seen.t_s, 3)
    result["descent_s"] = round(seen.t_s - t_land, 3)
    gcs.wait("disarm", lambda: not seen.armed, sim_s=f.args.land_timeout)
    result["t_disarm_s"] = round(seen.t_s, 3)
    result["landed_truth_m"] = [round(x, 3) for x in seen.truth] if seen.truth else None
    result["landed_from_takeoff_m"] = round(_horiz(seen.truth, f.takeoff_truth), 3)
    result["ground_truth_m"] = f.ground_truth
    f.phase("disarmed")
    f.mark("disarmed")


def rtf_segments(marks: dict[str, tuple[float, float]]) -> dict[str, float | None]:
    """Real-time factors (simulated over wall seconds) between phase marks."""
    rtf = {}
    for a, b in (("connected", "ready"), ("hold_start", "hold_end"), ("connected", "disarmed")):
        (s0, w0), (s1, w1) = marks[a], marks[b]
        rtf[f"{a}->{b}"] = round((s1 - s0) / (w1 - w0), 2) if w1 > w0 else None
    return rtf


# --- the step ------------------------------------------------------------------------------


def fly_step(gcs: Gcs, args: argparse.Namespace, result: dict[str, Any]) -> dict[str, Any]:
    """A ``--step`` m step north at constant height, by the stack's own position control
    (ArduCopter: GUIDED SET_POSITION_TARGET_LOCAL_NED; PX4: MAV_CMD_DO_REPOSITION in
    LOITER); the true response over ``--step-time`` s: overshoot, 10 cm settling time, the
    largest height change and tilt. How well the stack's loops fly this vehicle."""
    seen, mav, m = gcs.seen, mavutil.mavlink, args.step
    start = seen.truth
    assert start is not None and seen.est is not None
    t0 = seen.t_s
    if args.stack == "ardupilot":
        n, e, up = seen.est

        def send() -> None:
            gcs.conn.mav.set_position_target_local_ned_send(
                0, gcs.target_sys, gcs.target_comp, mav.MAV_FRAME_LOCAL_NED, 0b110111111000,
                n + m, e, -up, 0, 0, 0, 0, 0, 0, 0, 0)
    else:
        assert seen.gpos is not None
        lat, lon, alt = seen.gpos
        lat_t = lat + math.degrees(m / EARTH_RADIUS_M)

        def send() -> None:
            gcs.send_command(mav.MAV_CMD_DO_REPOSITION, -1, 1, 0, float("nan"), lat_t, lon, alt)
    send()
    rows: list[tuple[float, float, float, float]] = []  # t, north, |dz|, tilt

    def sample(s: Seen, kind: str) -> None:
        if kind in ("SIM_STATE", "HIL_STATE_QUATERNION") and s.truth is not None:
            tilt = max(abs(s.att[0]), abs(s.att[1])) if s.att else 0.0
            rows.append((s.t_s - t0, s.truth[0] - start[0], abs(s.truth[2] - start[2]), tilt))

    seen.watchers.append(sample)
    try:
        gcs.wait("step", lambda: seen.t_s - t0 >= args.step_time, sim_s=args.step_time + 5,
                 every=send if args.stack == "ardupilot" else None, every_sim_s=1.0)
    finally:
        seen.watchers.remove(sample)
    settled = None
    for t, north, _, _ in rows:
        if abs(north - m) > 0.1:
            settled = None
        elif settled is None:
            settled = t
    return {"step_m": m, "samples": len(rows),
            "overshoot_m": round(max(r[1] for r in rows) - m, 3) if rows else None,
            "t_settle_10cm_s": round(settled, 2) if settled is not None else None,
            "final_error_m": round(rows[-1][1] - m, 3) if rows else None,
            "max_dz_m": round(max(r[2] for r in rows), 3) if rows else None,
            "max_tilt_deg": round(math.degrees(max(r[3] for r in rows)), 1) if rows else None}


def px4_tool(args: argparse.Namespace, module: str, *cmd: str) -> str:
    """Output of ``px4/bin/px4-MODULE --instance N CMD`` (works inside the namespace)."""
    exe = fs.px4_dir() / "bin" / f"px4-{module}"
    try:
        r = subprocess.run([str(exe), "--instance", str(args.instance), *cmd],
                           capture_output=True, text=True, timeout=10)
        return (r.stdout + r.stderr).strip()[-4000:]
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"px4-{module} failed: {exc}"
