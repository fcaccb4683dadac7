"""AUTO.MISSION, AUTO.LAND, rally points: the vehicle's own flight of an uploaded waypoint
plan, in process (the flight stack and the physics stepped as the vehicle process does; the
plan goes through the real mission protocol and codec).

Tolerance of a waypoint "passed": the navigator ends every leg at the waypoint, at rest, and
takes the next item only when the reference has arrived and the vehicle is within the
acceptance radius; so the track comes within the loop's tracking error of each waypoint:
the transient bound of the acceleration steps (``transient_tol_m``, on each axis, so √3 of
it in 3-D) plus the go-to tolerance (``tests/flight_tolerances.py``).
"""

from __future__ import annotations

import itertools
import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.frames import DEFAULT_HOME, nwu_to_geodetic
from qfsitl.mavlink.px4_modes import AutoSubMode, MainMode
from qfsitl.mission.schema import PositionLoop
from tests.flight_tolerances import (
    ATTITUDE_LAG_S,
    GOTO_TOL_M,
    stop_overshoot_m,
    transient_tol_m,
)
from tests.test_navigator import Flight, command_long, wire

M = mavlink
NAN = math.nan
POSITION_LOOP = PositionLoop()


def pass_tol_m(f: Flight) -> float:
    c = f.stack.navigator.config
    return math.sqrt(3.0) * transient_tol_m(max(c.acc_xy_m_s2, c.acc_z_m_s2)) + GOTO_TOL_M


def item(seq: int, cmd: int, pos=(0.0, 0.0, 0.0), p1=0.0, p2=0.0, p4=NAN,
         mission_type: int = 0) -> M.MAVLink_message:
    lat, lon, _ = nwu_to_geodetic((pos[0], pos[1], 0.0), DEFAULT_HOME)
    frame = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    if cmd in (M.MAV_CMD_DO_JUMP, M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_CMD_NAV_DELAY,
               M.MAV_CMD_NAV_RETURN_TO_LAUNCH):
        frame, lat, lon = M.MAV_FRAME_MISSION, 0.0, 0.0
    return wire(M.MAVLink_mission_item_int_message(
        1, 1, seq, frame, cmd, 0, 1, p1, p2, 0.0, p4, round(lat * 1e7), round(lon * 1e7),
        pos[2], mission_type))


def upload(f: Flight, items: list, mission_type: int = 0) -> int:
    """Upload through the stack's mission protocol; the MISSION_ACK result."""
    reply = f.stack.handle(wire(M.MAVLink_mission_count_message(1, 1, len(items),
                                                                mission_type)), f.t_s)
    for it in items:
        reply = f.stack.handle(it, f.t_s)
    (ack,) = [x for x in reply.messages if x.get_type() == "MISSION_ACK"]
    return ack.type


def start(f: Flight) -> None:
    assert f.send(command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)).result == 0
    ack = f.send(command_long(M.MAV_CMD_DO_SET_MODE, 1.0, MainMode.AUTO, AutoSubMode.MISSION))
    assert ack.result == M.MAV_RESULT_ACCEPTED and f.mode == "AUTO.MISSION"


def closest(rows, target) -> float:
    return min(math.dist(p, target) for _, p, *_ in rows)


WP = [(0.0, 0.0, 5.0), (20.0, 0.0, 5.0), (20.0, 15.0, 8.0), (0.0, 15.0, 8.0)]


def test_mission_takeoff_waypoints_hold_land_passes_each_within_the_loop_error() -> None:
    f = Flight()
    items = [item(0, M.MAV_CMD_NAV_TAKEOFF, WP[0]), item(1, M.MAV_CMD_NAV_WAYPOINT, WP[1]),
             item(2, M.MAV_CMD_NAV_WAYPOINT, WP[2], p1=2.0, p4=90.0),
             item(3, M.MAV_CMD_NAV_WAYPOINT, WP[3]), item(4, M.MAV_CMD_NAV_LAND, WP[3])]
    assert upload(f, items) == M.MAV_MISSION_ACCEPTED
    start(f)
    rows = f.run(75.0)
    tol = pass_tol_m(f)
    for wp in WP:
        assert closest(rows, wp) <= tol, (wp, closest(rows, wp))
    # the hold time of item 2: at least 2 s within the tolerance of it
    near = [t for t, p, *_ in rows if math.dist(p, WP[2]) <= tol]
    assert near[-1] - near[0] >= 2.0
    # the plan ends with the land: on the ground at item 4's point, disarmed
    assert not f.stack.commander.armed and f.mode == "AUTO.MISSION"
    final = rows[-1][1]
    assert math.hypot(final[0] - WP[3][0], final[1] - WP[3][1]) <= tol
    p = f.stack.missions.store.progress
    assert p.finished and p.reached_seq == 4
    assert "Mission finished" in f.texts


def test_pause_in_hold_resume_jump_and_change_speed() -> None:
    f = Flight()
    items = [item(0, M.MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 4.0)),
             item(1, M.MAV_CMD_DO_CHANGE_SPEED, p1=1.0, p2=2.0),
             item(2, M.MAV_CMD_NAV_WAYPOINT, (10.0, 0.0, 4.0)),
             item(3, M.MAV_CMD_NAV_WAYPOINT, (10.0, 10.0, 4.0)),
             item(4, M.MAV_CMD_DO_JUMP, p1=2.0, p2=1.0),
             item(5, M.MAV_CMD_NAV_LOITER_TIME, (0.0, 10.0, 4.0), p1=1.0)]
    assert upload(f, items) == M.MAV_MISSION_ACCEPTED
    start(f)
    rows = f.run(6.0)  # climbed, under way to item 2 at 2 m/s
    assert f.send(command_long(M.MAV_CMD_DO_SET_MODE, 1.0, MainMode.AUTO,
                               AutoSubMode.LOITER)).result == 0
    paused_at = rows[-1][1]
    held = f.run(4.0)
    # paused: held where it was, carried past by the loop's overshoot from 2 m/s at most
    stop_m = stop_overshoot_m(2.0) + pass_tol_m(f)
    assert all(math.dist(p, paused_at) <= stop_m for _, p, *_ in held)
    assert f.stack.missions.store.progress.current_seq == 2
    start_again = command_long(M.MAV_CMD_DO_SET_MODE, 1.0, MainMode.AUTO, AutoSubMode.MISSION)
    assert f.send(start_again).result == 0
    rows = f.run(60.0)
    speeds = [math.hypot(v[0], v[1]) for _, _, v, *_ in rows]
    # DO_CHANGE_SPEED 2 m/s; the vehicle's velocity lags the reference's acceleration steps
    # by the attitude loop's lag: at most a * lag above it (tests/flight_tolerances.py)
    acc = f.stack.navigator.config.acc_xy_m_s2
    assert 1.9 <= max(speeds) <= 2.0 + acc * ATTITUDE_LAG_S + 0.01
    tol = pass_tol_m(f)
    # the jump flies 2 -> 3 twice: item 3 is approached twice (away from it in between)
    t_near3 = [t for t, p, *_ in rows if math.dist(p, (10.0, 10.0, 4.0)) <= tol]
    gaps = [b - a for a, b in itertools.pairwise(t_near3) if b - a > 5.0]
    assert len(gaps) == 1, gaps
    assert closest(rows, (0.0, 10.0, 4.0)) <= tol
    p = f.stack.missions.store.progress
    assert p.finished and f.mode == "AUTO.MISSION" and f.stack.commander.armed
    # the end of the plan: holding at the last item
    end = f.run(3.0)
    assert max(math.dist(pp, (0.0, 10.0, 4.0)) for _, pp, *_ in end) <= tol


def test_set_current_item_flies_there_and_no_plan_refuses_mission_mode() -> None:
    f = Flight()
    ack = f.send(command_long(M.MAV_CMD_DO_SET_MODE, 1.0, MainMode.AUTO, AutoSubMode.MISSION))
    assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert any("no mission plan" in t for t in f.texts)
    items = [item(0, M.MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 3.0)),
             item(1, M.MAV_CMD_NAV_WAYPOINT, (8.0, 0.0, 3.0)),
             item(2, M.MAV_CMD_NAV_LOITER_UNLIM, (0.0, 8.0, 3.0))]
    assert upload(f, items) == M.MAV_MISSION_ACCEPTED
    start(f)
    f.run(2.0)  # climbing (item 0)
    assert f.send(command_long(M.MAV_CMD_DO_SET_MISSION_CURRENT, 2.0)).result == 0
    assert f.send(command_long(M.MAV_CMD_DO_SET_MISSION_CURRENT, 7.0)).result == (
        M.MAV_RESULT_DENIED)
    rows = f.run(20.0)
    assert closest(rows, (8.0, 0.0, 3.0)) > 4.0  # item 1 skipped
    assert closest(rows, (0.0, 8.0, 3.0)) <= pass_tol_m(f)
    assert f.stack.missions.store.progress.reached_seq == 2  # loiter reached, and stays


def test_unflyable_item_refused_at_upload_with_its_seq() -> None:
    f = Flight()
    bad = wire(M.MAVLink_mission_item_int_message(1, 1, 1, 6, 31999, 0, 1, 0, 0, 0, 0, 0, 0,
                                                  5.0, 0))
    assert upload(f, [item(0, M.MAV_CMD_NAV_TAKEOFF, (0, 0, 3.0)), bad]) == (
        M.MAV_MISSION_UNSUPPORTED)
    assert f.stack.missions.store.items[0] == ()


def test_auto_land_holds_its_horizontal_position() -> None:
    f = Flight()
    f.takeoff(6.0)
    f.stack.vehicle._y[3] = 1.5  # a push north at 1.5 m/s as the landing begins (the state)
    x0, y0, _ = f.stack.navigator._pos_m
    assert f.send(command_long(M.MAV_CMD_NAV_LAND)).result == 0
    rows = f.run(15.0)
    assert not f.stack.commander.armed
    final = rows[-1][1]
    # the land loop brings the push back (AUTO.LAND used to only level: 15.7 m of drift):
    # it touches down where the descent began, within the go-to tolerance
    assert math.hypot(final[0] - x0, final[1] - y0) <= GOTO_TOL_M, final


def test_rtl_goes_to_the_nearest_of_home_and_the_rally_points() -> None:
    f = Flight()
    rally = [item(0, M.MAV_CMD_NAV_RALLY_POINT, (40.0, 0.0, 0.0), mission_type=2),
             item(1, M.MAV_CMD_NAV_RALLY_POINT, (12.0, 12.0, 0.0), mission_type=2)]
    assert upload(f, rally, 2) == M.MAV_MISSION_ACCEPTED
    assert f.stack.params.set("RTL_RETURN_ALT", 6.0)
    f.takeoff(5.0)
    f.send(wire(M.MAVLink_command_int_message(
        1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_DO_REPOSITION, 0, 0, NAN, 1.0,
        NAN, NAN, *[round(v * 1e7) for v in nwu_to_geodetic((10.0, 8.0, 0.0), DEFAULT_HOME)[:2]],
        5.0)))
    f.run(12.0)
    assert f.send(command_long(M.MAV_CMD_NAV_RETURN_TO_LAUNCH)).result == 0
    rows = f.run(40.0)
    assert not f.stack.commander.armed
    final = rows[-1][1]
    assert math.hypot(final[0] - 12.0, final[1] - 12.0) <= GOTO_TOL_M, final
    assert "RTL: returning to rally point" in f.texts


def goto(f: Flight, north_m: float, east_m: float, alt_m: float) -> None:
    lat, lon, _ = nwu_to_geodetic((north_m, -east_m, 0.0), DEFAULT_HOME)
    ack = f.send(wire(M.MAVLink_command_int_message(
        1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_DO_REPOSITION, 0, 0, NAN, 1.0,
        NAN, NAN, round(lat * 1e7), round(lon * 1e7), alt_m)))
    assert ack.result == M.MAV_RESULT_ACCEPTED


def test_fence_circle_breach_triggers_rtl_and_sys_status_shows_it() -> None:
    f = Flight()
    circle = [item(0, M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, (0.0, 0.0, 0.0), p1=15.0,
                   mission_type=1)]
    assert upload(f, circle, 1) == M.MAV_MISSION_ACCEPTED
    assert f.stack.params.set("GF_ACTION", 3) and f.stack.params.set("RTL_RETURN_ALT", 6.0)
    assert f.stack.fence_status() == (True, True)
    f.takeoff(4.0)
    goto(f, 30.0, 0.0, 4.0)
    rows = f.run(40.0)
    breach = next(t for t, p, *_ in rows if math.hypot(p[0], p[1]) > 15.0)
    modes = [(t, mode) for t, _, _, mode, _ in rows if t >= breach]
    # the check reads the estimate the last command was computed from (a period old when the
    # period's update runs): the mode changes within three control periods, and stays RTL
    assert modes[3][1] == "AUTO.RTL" and all(mode == "AUTO.RTL" for _, mode in modes[3:])
    assert any(t.startswith("Geofence breached: outside the inclusion") for t in f.texts)
    assert f.stack.fence.breaches == 1
    final = rows[-1][1]
    assert not f.stack.commander.armed and math.hypot(final[0], final[1]) <= GOTO_TOL_M


def test_fence_exclusion_polygon_holds_and_max_distance_warns() -> None:
    f = Flight()
    square = [(10.0, -5.0), (20.0, -5.0), (20.0, 5.0), (10.0, 5.0)]
    fence = [item(k, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, (*v, 0.0), p1=4.0,
                  mission_type=1) for k, v in enumerate(square)]
    assert upload(f, fence, 1) == M.MAV_MISSION_ACCEPTED  # GF_ACTION default: Hold
    f.takeoff(4.0)
    goto(f, 30.0, 0.0, 4.0)
    rows = f.run(20.0)
    assert f.mode == "AUTO.LOITER"
    # it stopped past the edge at 10 m by the position loop's overshoot from cruise speed
    # at most (the breach seen within three control periods)
    c = f.stack.navigator.config
    late_m = 3 * c.cruise_speed_m_s * f.dt_s
    far = max(p[0] for _, p, *_ in rows)
    assert 10.0 <= far <= 10.0 + late_m + stop_overshoot_m(c.cruise_speed_m_s) + pass_tol_m(f)
    assert f.stack.fence_status() == (True, False)
    # a distance limit with GF_ACTION 1: a warning only, the flight goes on
    f.send(wire(M.MAVLink_mission_clear_all_message(1, 1, 1)))
    assert f.stack.params.set("GF_ACTION", 1) and f.stack.params.set("GF_MAX_HOR_DIST", 25.0)
    f.run(0.1)
    assert f.stack.fence_status() == (True, True)
    goto(f, 0.0, 35.0, 4.0)
    rows = f.run(14.0)
    assert f.mode == "AUTO.LOITER" and f.stack.fence.breaches == 2
    assert any("from home (max 25)" in t for t in f.texts)
    final = rows[-1][1]
    assert math.dist(final, (0.0, -35.0, 4.0)) <= pass_tol_m(f)  # warned, went on


def test_plans_survive_a_mode_change_preflight_storage_and_a_reboot() -> None:
    f = Flight()
    assert upload(f, [item(0, M.MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 3.0))]) == 0
    assert upload(f, [item(0, M.MAV_CMD_NAV_RALLY_POINT, (9.0, 9.0, 0.0), mission_type=2)],
                  2) == 0
    f.send(command_long(M.MAV_CMD_DO_SET_MODE, 1.0, MainMode.AUTO, AutoSubMode.LAND))
    for p1, p2, result in ((1.0, 1.0, 0), (0.0, 0.0, 0), (2.0, 0.0, M.MAV_RESULT_DENIED)):
        assert f.send(command_long(M.MAV_CMD_PREFLIGHT_STORAGE, p1, p2)).result == result
    assert f.send(command_long(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1.0)).result == 0
    f.stack.reboot(f.t_s)
    store = f.stack.missions.store
    assert len(store.items[0]) == 1 and len(store.items[2]) == 1
    ack = f.send(command_long(M.MAV_CMD_DO_SET_MODE, 1.0, MainMode.AUTO, AutoSubMode.MISSION))
    assert ack.result == M.MAV_RESULT_ACCEPTED  # the rebooted commander knows the plan


def test_delay_then_waypoint_yaw_then_loiter_unlimited() -> None:
    f = Flight()
    items = [item(0, M.MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 3.0)),
             item(1, M.MAV_CMD_NAV_DELAY, p1=3.0),
             item(2, M.MAV_CMD_NAV_WAYPOINT, (6.0, 0.0, 3.0), p4=90.0),
             item(3, M.MAV_CMD_NAV_LOITER_UNLIM, (6.0, 0.0, 3.0))]
    assert upload(f, items) == M.MAV_MISSION_ACCEPTED
    start(f)
    rows = f.run(20.0)
    tol = pass_tol_m(f)
    # the delay: it stays over the takeoff point at least 3 s after arriving there
    at_top = [t for t, p, *_ in rows if math.dist(p, (0.0, 0.0, 3.0)) <= tol]
    assert at_top[-1] - at_top[0] >= 3.0
    # the waypoint's heading 90 deg (east; the paper's psi -90 deg, NWU), kept by the
    # loiter over the same point; the loiter is reached and holds there
    assert f.vehicle.state().euler_rad[2] == pytest.approx(math.radians(-90), abs=0.01)
    assert math.dist(rows[-1][1], (6.0, 0.0, 3.0)) <= tol
    p = f.stack.missions.store.progress
    assert p.reached_seq == 3 and not p.finished and f.mode == "AUTO.MISSION"


def test_a_waypoint_is_reached_only_within_its_acceptance_radius() -> None:
    """A push west at 3 m/s, timed so that the position loop's overshoot from it
    (``stop_overshoot_m``, 0.72 m) peaks as the reference arrives at waypoint 1: the vehicle
    is then outside the waypoint's 0.3 m acceptance radius, and the item is reached only once
    the loop has brought it back inside (the estimate the check reads: within the go-to
    tolerance of the true position)."""
    radius_m, push_m_s = 0.3, 3.0
    wp1 = (20.0, 0.0, 5.0)
    f = Flight()
    items = [item(0, M.MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 5.0)),
             item(1, M.MAV_CMD_NAV_WAYPOINT, wp1, p2=radius_m),
             item(2, M.MAV_CMD_NAV_WAYPOINT, (20.0, 15.0, 5.0))]
    assert upload(f, items) == M.MAV_MISSION_ACCEPTED
    start(f)
    nav, progress = f.stack.navigator, f.stack.missions.store.progress
    wn, zeta = POSITION_LOOP.natural_frequency_rad_s, POSITION_LOOP.damping
    wd = wn * math.sqrt(1.0 - zeta * zeta)
    t_peak_s = math.atan2(wd, zeta * wn) / wd  # the overshoot's peak after the push
    pushed, off_at_arrival_m = False, None
    while f.t_s < 60.0 and progress.reached_seq < 1:
        seg = nav._segment
        leg = nav.mission.seq == 1 and seg is not None and math.dist(seg.end_m, wp1) < 0.01
        if leg and not pushed and f.t_s >= seg.t0_s + seg.duration_s - t_peak_s:
            f.vehicle._y[4] = push_m_s
            pushed = True
        (_, pos, *_), = f.run(f.dt_s)
        if pushed and off_at_arrival_m is None and seg.done(f.t_s):
            off_at_arrival_m = math.hypot(pos[0] - wp1[0], pos[1] - wp1[1])
    assert pushed and off_at_arrival_m is not None
    assert off_at_arrival_m > radius_m + GOTO_TOL_M, off_at_arrival_m  # the push bit
    assert progress.reached_seq == 1
    assert math.hypot(pos[0] - wp1[0], pos[1] - wp1[1]) <= radius_m + GOTO_TOL_M, pos
