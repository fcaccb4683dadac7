"""The navigator: AUTO.TAKEOFF, AUTO.LOITER with reposition (go to), AUTO.RTL, flown in
process by the vehicle's own loops (no offboard), with the commands as MAVSDK and MAVProxy
send them, over a real codec (float32 fields, NaN where MAVSDK leaves a param unset).

Tolerances: ``tests/flight_tolerances.py`` (derived from the loop designs and the sensors).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import pytest
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.compose.vehicle import VehicleSetup
from qfsitl.mavlink.codec import MavCodec
from qfsitl.mavlink.frames import DEFAULT_HOME, nwu_to_geodetic
from qfsitl.mavlink.ids import GCS_COMPID, GCS_SYSID
from qfsitl.mavlink.px4_modes import AutoSubMode, MainMode
from sim_vehicle.flightstack.navigator import NAV_PARAMS, Phase
from sim_vehicle.flightstack.trajectory import Limits, Segment
from tests.flight_tolerances import (
    GOTO_TOL_M,
    HOLD_TOL_M,
    SETTLE_S,
    SPEED_TOL,
    transient_tol_m,
)

M = mavlink
NAN = math.nan
GCS = MavCodec(GCS_SYSID, GCS_COMPID)
VEHICLE = MavCodec(sysid=1, compid=1)


def wire(msg: mavlink.MAVLink_message) -> mavlink.MAVLink_message:
    """Through the codec, GCS to vehicle: real header, float32 fields."""
    (out,) = VEHICLE.decode(GCS.pack(msg))
    return out


def command_long(command: int, *params: float) -> mavlink.MAVLink_message:
    p = [*params, *([NAN] * 7)][:7]
    return wire(M.MAVLink_command_long_message(1, 1, command, 0, *p))


def reposition_int(pos_nwu_m: tuple[float, float, float], yaw_rad: float = NAN,
                   frame: int = M.MAV_FRAME_GLOBAL_INT, flags: float = 1.0
                   ) -> mavlink.MAVLink_message:
    """MAVSDK's goto_location(): COMMAND_INT, lat/lon degE7, z AMSL, param2 CHANGE_MODE,
    param4 yaw in radians, param1/param3 NaN."""
    lat, lon, alt = nwu_to_geodetic(pos_nwu_m, DEFAULT_HOME)
    if frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
        alt -= DEFAULT_HOME.alt_amsl_m
    return wire(M.MAVLink_command_int_message(1, 1, frame, M.MAV_CMD_DO_REPOSITION, 0, 0, NAN,
                                              flags, NAN, yaw_rad, round(lat * 1e7),
                                              round(lon * 1e7), alt))


@dataclass
class Flight:
    """The vehicle and its flight stack in one process, stepped as the vehicle process does."""

    setup: VehicleSetup = field(default_factory=VehicleSetup)
    t_s: float = 0.0
    k: int = 0
    texts: list[str] = field(default_factory=list)
    log: list[tuple[float, tuple, tuple, str, bool]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.vehicle = self.setup.build_vehicle()
        self.stack = self.setup.build_flight_stack(self.vehicle)
        self.dt_s = 1.0 / self.setup.control_rate_hz
        self.n_sub = round(self.setup.physics_rate_hz / self.setup.control_rate_hz)

    def send(self, msg: mavlink.MAVLink_message) -> mavlink.MAVLink_message | None:
        """Hand a message to the stack; its COMMAND_ACK (None if none)."""
        reply = self.stack.handle(msg, self.t_s)
        assert reply is not None
        self.texts += [m.text for m in reply.messages if m.get_type() == "STATUSTEXT"]
        self.texts += [e.text for e in reply.events]
        acks = [m for m in reply.messages if m.get_type() == "COMMAND_ACK"]
        return acks[0] if acks else None

    def run(self, duration_s: float) -> list[tuple[float, tuple, tuple, str, bool]]:
        """Fly ``duration_s``; per period (t, true position, true velocity, mode, armed)."""
        veh, fs = self.vehicle, self.stack
        start = len(self.log)
        end_k = self.k + round(duration_s / self.dt_s)
        while self.k < end_k:
            meas = veh.measure(veh.y)
            self.texts += [e.text for e in fs.update(self.t_s, veh.on_ground)]
            veh.advance(fs.command(meas, self.t_s), self.n_sub)
            self.k += 1
            self.t_s = self.k * self.dt_s
            s = veh.state()
            c = fs.commander
            self.log.append((self.t_s, s.pos_m, s.vel_m_s, c.mode_name, c.armed))
        return self.log[start:]

    @property
    def mode(self) -> str:
        return self.stack.commander.mode_name

    def takeoff(self, alt_m: float = 5.0) -> list:
        """MAVSDK's sequence: MIS_TAKEOFF_ALT, arm, NAV_TAKEOFF with every param NaN."""
        assert self.stack.params.set("MIS_TAKEOFF_ALT", alt_m)
        assert self.send(command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)).result == 0
        ack = self.send(command_long(M.MAV_CMD_NAV_TAKEOFF))
        assert ack.result == M.MAV_RESULT_ACCEPTED
        assert self.mode == "AUTO.TAKEOFF"
        rows = self.run(1.0)
        assert self.stack.landed_state() == M.MAV_LANDED_STATE_TAKEOFF  # PX4's, in the climb
        speed = self.stack.navigator.config.takeoff_speed_m_s
        return rows + self.run(alt_m / speed + 1 + SETTLE_S)


def _max_err(rows, target, t_from: float) -> float:
    return max(math.dist(p, target) for t, p, *_ in rows if t >= t_from)


def test_trajectory_respects_its_limits_and_arrives_at_rest() -> None:
    lim = Limits(5.0, 3.0, 1.5, 3.0, 3.0, math.radians(45))
    seg = Segment((0.0, 0.0, 1.0), (30.0, 40.0, 1.0), 2.0, lim, 0.0, math.radians(90))
    ts = [2.0 + i * 0.01 for i in range(1500)]
    samples = [seg.sample(t) for t in ts]
    speeds = [math.hypot(*v) for _, v, _ in samples]
    assert max(speeds) == pytest.approx(5.0)  # 50 m at 5 m/s: the cruise is reached
    assert max(math.hypot(*a) for *_, a in samples) == pytest.approx(3.0)
    # trapezoid: 5/3 s up, 50/5 - 5/3 s cruise, 5/3 s down
    assert seg.duration_s == pytest.approx(50.0 / 5.0 + 5.0 / 3.0)
    assert seg.sample(2.0 + seg.duration_s) == ((30.0, 40.0, 1.0), (0.0,) * 3, (0.0,) * 3)
    assert seg.psi_at(2.0 + 1.0) == pytest.approx(math.radians(45))  # 45 deg/s
    short = Segment((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 0.0, lim)  # triangle: 3 m/s not reached
    assert max(short.sample(i * 0.01)[1][2] for i in range(200)) == pytest.approx(
        math.sqrt(3.0 * 1.0), rel=1e-2)


def test_takeoff_as_mavsdk_sends_it_climbs_to_mis_takeoff_alt_then_holds() -> None:
    f = Flight()
    rows = f.takeoff(5.0)
    assert "Mode: AUTO.LOITER" in f.texts  # PX4: the takeoff ends in Hold
    arrived = next(t for t, *_, mode, _ in rows if mode == "AUTO.LOITER")
    # climb at MPC_TKO_SPEED, accelerating at QFS_ACC_Z: 5/1.5 + 1.5/3 s, and the vehicle
    # within NAV acceptance (0.3 m) of the reference meanwhile
    nav = f.stack.navigator.config
    assert arrived == pytest.approx(5.0 / nav.takeoff_speed_m_s + nav.takeoff_speed_m_s
                                    / nav.acc_z_m_s2, abs=0.05)
    assert max(v[2] for _, _, v, *_ in rows) <= nav.takeoff_speed_m_s * (1 + SPEED_TOL)
    assert _max_err(rows, (0.0, 0.0, 5.0), arrived + SETTLE_S) <= HOLD_TOL_M


def test_takeoff_param7_is_amsl_and_below_the_minimum_takes_mis_takeoff_alt() -> None:
    f = Flight()
    f.send(command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0))
    alt = DEFAULT_HOME.alt_amsl_m + 4.0
    assert f.send(command_long(M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 6, alt)).result == 0
    rows = f.run(9.0)
    assert rows[-1][1][2] == pytest.approx(4.0, abs=HOLD_TOL_M)
    g = Flight()
    g.send(command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0))
    assert g.send(command_long(M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 6, 5.0)).result == 0  # MAVProxy
    rows = g.run(8.0)
    default = NAV_PARAMS["MIS_TAKEOFF_ALT"][0]
    assert rows[-1][1][2] == pytest.approx(getattr(g.stack.navigator.config, default),
                                           abs=HOLD_TOL_M)
    assert any(t.startswith("Using minimum takeoff altitude") for t in g.texts)


def test_takeoff_disarmed_waits_and_climbs_when_armed() -> None:
    f = Flight()
    assert f.send(command_long(M.MAV_CMD_NAV_TAKEOFF)).result == M.MAV_RESULT_ACCEPTED
    rows = f.run(1.0)
    assert max(p[2] for _, p, *_ in rows) < 0.01 and f.mode == "AUTO.TAKEOFF"
    f.send(command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0))
    rows = f.run(6.0)
    assert rows[-1][1][2] == pytest.approx(2.5, abs=HOLD_TOL_M) and f.mode == "AUTO.LOITER"


def test_armed_on_the_ground_in_hold_it_stays_there_and_may_be_disarmed() -> None:
    """MAVProxy's ``arm throttle`` then ``disarm``: PX4 waits on the ground for a takeoff,
    motors idle, and a disarm is accepted (it does not hover at ground level)."""
    f = Flight()
    assert f.send(command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)).result == 0
    rows = f.run(2.0)
    assert f.mode == "AUTO.LOITER" and all(armed for *_, armed in rows)
    assert max(abs(p[2]) for _, p, *_ in rows) < 1e-3
    assert f.stack.landed_state() == M.MAV_LANDED_STATE_ON_GROUND
    assert f.send(command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)).result == 0
    assert not f.stack.commander.armed


def test_goto_as_mavsdk_sends_it_reaches_the_target_at_cruise_speed_and_yaw() -> None:
    f = Flight()
    f.takeoff(5.0)
    target = (10.0, -5.0, 6.0)  # 10 m north, 5 m east, 1 m up
    ack = f.send(reposition_int(target, yaw_rad=math.radians(90)))
    assert ack.result == M.MAV_RESULT_ACCEPTED and ack.command == M.MAV_CMD_DO_REPOSITION
    rows = f.run(4.0 + 2 * SETTLE_S)
    assert f.mode == "AUTO.LOITER"
    assert _max_err(rows, target, rows[-1][0] - SETTLE_S) <= GOTO_TOL_M
    cruise = f.stack.navigator.config.cruise_speed_m_s
    assert max(math.hypot(v[0], v[1]) for _, _, v, *_ in rows) <= cruise * (1 + SPEED_TOL)
    # the yaw (MAVSDK: degrees, sent as radians) is 90 deg: the paper's psi = -90 deg (NWU)
    assert f.vehicle.state().euler_rad[2] == pytest.approx(math.radians(-90), abs=0.01)


def test_goto_as_command_long_with_float_degrees_and_relative_frame() -> None:
    f = Flight()
    f.takeoff(3.0)
    lat, lon, alt = nwu_to_geodetic((4.0, 3.0, 4.0))
    ack = f.send(command_long(M.MAV_CMD_DO_REPOSITION, NAN, 1.0, NAN, NAN, lat, lon, alt))
    assert ack.result == M.MAV_RESULT_ACCEPTED
    rows = f.run(4.0 + SETTLE_S)
    # float32 degrees: 47.4 deg has a 4e-6 deg ulp = 0.4 m north, 0.3 m east
    assert _max_err(rows, (4.0, 3.0, 4.0), rows[-1][0] - 0.5) <= 0.5
    ack = f.send(reposition_int((0.0, 0.0, 2.0), frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT))
    assert ack.result == M.MAV_RESULT_ACCEPTED
    rows = f.run(4.0 + SETTLE_S)
    assert _max_err(rows, (0.0, 0.0, 2.0), rows[-1][0] - 0.5) <= GOTO_TOL_M


def test_rtl_climbs_returns_lands_and_disarms_at_home() -> None:
    f = Flight()
    f.takeoff(5.0)
    f.send(reposition_int((10.0, -5.0, 5.0)))
    f.run(5.0)
    assert f.stack.params.set("RTL_RETURN_ALT", 8.0)
    ack = f.send(command_long(M.MAV_CMD_NAV_RETURN_TO_LAUNCH, *[0.0] * 7))  # MAVProxy's rtl
    assert ack.result == M.MAV_RESULT_ACCEPTED and f.mode == "AUTO.RTL"
    rows = f.run(12.0)  # climb 3 m, return 11 m: landing from 6 s on
    assert f.stack.landed_state() == M.MAV_LANDED_STATE_LANDING
    rows += f.run(23.0)
    peak = max(p[2] for _, p, *_ in rows)
    assert peak == pytest.approx(8.0, abs=0.05)  # climbed to RTL_RETURN_ALT first
    # straight up: the return leaves once within the arrival radius of the return altitude
    top = next(i for i, (_, p, *_) in enumerate(rows)
               if p[2] >= 8.0 - f.stack.navigator.config.arrival_z_m)
    climbing = [p for _, p, *_ in rows[:top]]
    tol = transient_tol_m(f.stack.navigator.config.acc_z_m_s2)
    assert max(math.hypot(p[0] - 10.0, p[1] + 5.0) for p in climbing) <= GOTO_TOL_M + tol
    assert not f.stack.commander.armed and f.mode == "AUTO.RTL"
    final = rows[-1][1]
    assert math.hypot(final[0], final[1]) <= GOTO_TOL_M and final[2] == 0.0
    assert {"RTL: climbing", "RTL: returning home", "RTL: landing",
            "Landing detected: disarmed"} <= set(f.texts)


def test_rtl_from_above_the_return_altitude_returns_at_its_altitude() -> None:
    f = Flight()
    f.takeoff(5.0)
    f.stack.params.set("RTL_RETURN_ALT", 3.0)
    f.send(reposition_int((6.0, 0.0, 5.0)))
    f.run(5.0)
    f.send(wire(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0,
                                               M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                               MainMode.AUTO, AutoSubMode.RTL, 0, 0, 0, 0)))
    rows = f.run(4.0)
    tol = transient_tol_m(f.stack.navigator.config.acc_xy_m_s2)
    assert max(p[2] for _, p, *_ in rows) <= 5.0 + GOTO_TOL_M + tol
    assert f.stack.navigator.phase in (Phase.RTL_RETURN, Phase.RTL_LAND)


def test_reposition_rules_as_px4() -> None:
    f = Flight()
    # disarmed: ACCEPTED (the mode changes) but not flown
    ack = f.send(reposition_int((5.0, 0.0, 3.0)))
    assert ack.result == M.MAV_RESULT_ACCEPTED and f.mode == "AUTO.LOITER"
    f.run(0.01)  # the STATUSTEXT goes out with the next period's events
    assert "Reposition ignored: not armed" in f.texts
    f.takeoff(3.0)
    # refused: local frame, below ground, too far, infinite fields
    for msg in (reposition_int((5.0, 0.0, 3.0), frame=M.MAV_FRAME_LOCAL_NED),
                reposition_int((5.0, 0.0, -1.0)),
                reposition_int((20_000.0, 0.0, 3.0)),
                reposition_int((5.0, 0.0, 3.0), yaw_rad=math.inf),
                command_long(M.MAV_CMD_DO_REPOSITION, NAN, 1, NAN, NAN, math.inf, 8.5, 490)):
        assert f.send(msg).result == M.MAV_RESULT_DENIED
    # without CHANGE_MODE, outside Hold: accepted and ignored (PX4's navigator)
    f.send(command_long(M.MAV_CMD_NAV_RETURN_TO_LAUNCH))
    assert f.send(reposition_int((5.0, 0.0, 3.0), flags=0.0)).result == 0
    assert f.mode == "AUTO.RTL"
    # all NaN (MAVProxy-style "stop here") in Hold: hold where it is
    f.send(reposition_int((0.0, 0.0, 3.0)))
    ack = f.send(command_long(M.MAV_CMD_DO_REPOSITION, NAN, 1.0))
    assert ack.result == M.MAV_RESULT_ACCEPTED


@pytest.mark.parametrize("command", sorted(
    (M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_DO_REPOSITION)))
def test_any_value_in_any_field_gets_an_ack_never_an_exception(command: int) -> None:
    f = Flight()
    f.takeoff(2.0)
    values = (NAN, math.inf, -math.inf, 0.0, -1.0, 1e30, -1e30, 47.4, 490.0, 2**31)
    for i, v in enumerate(values):
        p = [values[(i + j) % len(values)] for j in range(7)]
        assert f.send(command_long(command, *p)) is not None
        xy = [int(max(min(v if math.isfinite(v) else 0, 2**31 - 1), -(2**31)))] * 2
        for frame in (0, 1, 3, 5, 6, 255):
            msg = wire(M.MAVLink_command_int_message(1, 1, frame, command, 0, 0, *p[:4], *xy,
                                                     p[6]))
            assert f.send(msg) is not None
        f.run(0.05)
    assert all(math.isfinite(c) for c in f.vehicle.y)


def test_commands_to_another_system_get_no_ack() -> None:
    f = Flight()
    msg = wire(M.MAVLink_command_long_message(7, 1, M.MAV_CMD_NAV_TAKEOFF, 0, *[NAN] * 7))
    assert f.send(msg) is None and f.mode == "AUTO.LOITER"
