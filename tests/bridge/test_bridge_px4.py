"""PX4 simulator_mavlink peer: messages, units, flags, freewheel -> lockstep, disarm, bad input."""

from __future__ import annotations

import itertools
import math
import select
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.compose.vehicle import VehicleSetup, sensor_config
from qfsitl.mission import Sensors
from sim_vehicle.bridge import px4_hil
from sim_vehicle.bridge.environment import (
    PA_PER_HPA,
    Environment,
    NoiseConfig,
    isa_altitude_m,
    isa_pressure_pa,
)
from sim_vehicle.bridge.paramfiles import PX4_PARAMS_FILE, read_param_file
from sim_vehicle.bridge.tuning import hover_command
from sim_vehicle.params import load_params
from sim_vehicle.process import VehicleOptions
from sim_vehicle.vehicle import Vehicle
from tests.bridge.bridged import Recorder, bridged, px4_freewheel, px4_turn
from tests.sitl import QuietTelemetry, free_instance

PARAMS = load_params()
PHYSICS_RATE_HZ = VehicleSetup.physics_rate_hz  # the mission's default
MISSION_NOISE = NoiseConfig.from_sensors(sensor_config(Sensors()))  # the default mission's


def make_link(z_m=0.0, **cfg):
    v = Vehicle(PARAMS, physics_rate_hz=PHYSICS_RATE_HZ)
    if z_m:
        v.reset((0.0, 0.0, z_m), 0.0)
    env = Environment(seed=1, noise=MISSION_NOISE)
    return px4_hil.Px4HilClock(v, px4_hil.Px4HilConfig(**cfg), env)


class Px4Side:
    """PX4's end of the stream: packs our frames, parses the simulator's."""

    def __init__(self):
        self.tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.rx = mavlink.MAVLink(None)

    def parse(self, data):
        return self.rx.parse_buffer(data) or []

    def actuators(self, time_usec, controls, armed=True):
        c = list(controls) + [0.0] * (16 - len(controls))
        mode = 1 | (px4_hil.ARMED_FLAG if armed else 0)
        return mavlink.MAVLink_hil_actuator_controls_message(time_usec, c, mode, 1).pack(self.tx)

    def set_interval(self, msg_id, interval_us):
        return mavlink.MAVLink_command_long_message(
            1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, interval_us, 0, 0, 0, 0, 0
        ).pack(self.tx)


def of_type(msgs, name):
    return [m for m in msgs if m.get_type() == name]


def test_hil_sensor_fields_units_and_flags():
    link, px4 = make_link(), Px4Side()
    msgs = px4.parse(px4_freewheel(link)) + px4.parse(px4_freewheel(link))
    s = of_type(msgs, "HIL_SENSOR")
    assert [m.time_usec for m in s] == [4000, 8000]  # 250 Hz of simulated time
    m = s[1]
    assert m.id == 0
    assert m.fields_updated == 7167 == 0b1101111111111
    assert m.fields_updated & 0b10000000000 == 0  # no differential pressure (no airspeed)
    noise, k = MISSION_NOISE, 5.0  # within five standard deviations of the mission's noise
    assert (m.xacc, m.yacc, m.zacc) == pytest.approx((0.0, 0.0, -9.81),
                                                     abs=k * noise.accel_std_m_s2)  # FRD, at rest
    assert (m.xgyro, m.ygyro, m.zgyro) == pytest.approx((0.0, 0.0, 0.0),
                                                        abs=k * noise.gyro_std_rad_s)
    field = link.environment.mag_ned_gauss  # nose north, level: body FRD = NED
    assert (m.xmag, m.ymag, m.zmag) == pytest.approx(field, abs=k * noise.mag_std_gauss)
    p_hpa = isa_pressure_pa(488.0) / PA_PER_HPA
    assert m.abs_pressure == pytest.approx(p_hpa, abs=k * noise.baro_std_hpa)  # hPa
    alt_tol = isa_altitude_m((p_hpa - k * noise.baro_std_hpa) * PA_PER_HPA) - 488.0
    assert m.pressure_alt == pytest.approx(488.0, abs=alt_tol)
    assert m.temperature == pytest.approx(11.83, abs=0.01)
    assert m.diff_pressure == 0.0


def test_hil_gps_heartbeat_rates_and_fields():
    link, px4 = make_link(z_m=10.0), Px4Side()
    msgs = []
    for _ in range(250):  # one simulated second
        msgs += px4.parse(px4_freewheel(link))
    gps = of_type(msgs, "HIL_GPS")
    assert len(gps) == 10
    assert [g.time_usec for g in gps[:2]] == [4000, 104000]
    g = gps[0]
    assert g.fix_type == 3 and g.satellites_visible >= 10
    assert g.eph == 100 and g.epv == 100
    assert g.lat == pytest.approx(473977420, abs=20) and g.lon == pytest.approx(85455940, abs=30)
    assert len(of_type(msgs, "HEARTBEAT")) == 1
    assert not of_type(msgs, "HIL_STATE_QUATERNION")  # not requested yet
    # the vehicle falls in freewheel (rotors stopped): GPS altitude and vd follow (mm, cm/s)
    last = gps[-1]
    assert last.alt < 498000 - 1000
    assert last.vd > 500


def test_odometry_is_the_position_sensor_at_its_rate_after_each_hil_sensor():
    """``position_rate_hz``: ODOMETRY (the paper's position sensor for EKF2's external
    vision) at that rate, local NED from home with the mission's noise as its variance, no
    orientation, type VISION (simulator_mavlink's ``vehicle_visual_odometry``), each after
    the HIL_SENSOR whose clock stamps it; none without it."""
    link, px4 = make_link(z_m=10.0, position_rate_hz=50.0), Px4Side()
    msgs = []
    for _ in range(250):  # one simulated second of 4 ms samples
        msgs += px4.parse(px4_freewheel(link))
    odo = of_type(msgs, "ODOMETRY")
    assert len(odo) == 50 == link.counters["odometry_sent"]
    assert [o.time_usec for o in odo[:2]] == [4000, 24000]
    for o in odo:
        before = of_type(msgs[:msgs.index(o)], "HIL_SENSOR")
        assert before[-1].time_usec == o.time_usec
    o, noise, k = odo[0], MISSION_NOISE, 5.0
    assert o.frame_id == o.child_frame_id == mavlink.MAV_FRAME_LOCAL_NED
    assert o.estimator_type == mavlink.MAV_ESTIMATOR_TYPE_VISION
    assert (o.x, o.y, o.z) == pytest.approx((0.0, 0.0, -10.0), abs=k * noise.gps_pos_std_m)
    assert all(math.isnan(q) for q in o.q)
    var_p, var_v = noise.gps_pos_std_m ** 2, noise.gps_vel_std_m_s ** 2
    assert [o.pose_covariance[i] for i in (0, 6, 11)] == pytest.approx([var_p] * 3)
    assert [o.velocity_covariance[i] for i in (0, 6, 11)] == pytest.approx([var_v] * 3)
    assert odo[-1].vz > 1.0  # falling in freewheel: NED velocity down
    plain, px4b = make_link(), Px4Side()
    assert not of_type(px4b.parse(px4_freewheel(plain)), "ODOMETRY")


def test_hil_state_quaternion_honours_set_message_interval():
    link, px4 = make_link(), Px4Side()
    reply = px4.parse(px4_turn(link, px4.set_interval(mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION,
                                                  5000)))
    assert reply[0].get_type() == "COMMAND_ACK" and reply[0].result == mavlink.MAV_RESULT_ACCEPTED
    msgs = []
    for _ in range(250):
        msgs += px4.parse(px4_freewheel(link))
    hsq = of_type(msgs, "HIL_STATE_QUATERNION")
    assert len(hsq) == 125  # 5000 us asked, 4000 us steps: every second step (>= interval)
    assert hsq[0].attitude_quaternion[0] == pytest.approx(1.0)
    px4_turn(link, px4.set_interval(mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, -1))
    assert not of_type(px4.parse(px4_freewheel(link)), "HIL_STATE_QUATERNION")


def test_hand_over_in_process_and_stale_answers():
    link, px4 = make_link(), Px4Side()
    sent = []
    for _ in range(5):
        sent += of_type(px4.parse(px4_freewheel(link)), "HIL_SENSOR")
    assert not link.lockstep
    hover = [hover_command(PARAMS)] * 4
    # PX4 answers the first freewheel sample: lockstep starts, one step
    out = of_type(px4.parse(px4_turn(link, px4.actuators(sent[0].time_usec, hover))), "HIL_SENSOR")
    assert link.lockstep and [m.time_usec for m in out] == [24000]
    # answers to the older samples update the command but do not step
    for m in sent[1:]:
        assert px4_turn(link, px4.actuators(m.time_usec, hover)) == b""
    assert link.counters["stale_answers"] == 4
    # an answer to the newest one steps exactly once
    out = of_type(px4.parse(px4_turn(link, px4.actuators(24000, hover))), "HIL_SENSOR")
    assert [m.time_usec for m in out] == [28000]


def test_disarm_stops_the_rotors():
    link, px4 = make_link(z_m=5.0), Px4Side()
    t = 0
    for _ in range(50):
        out = of_type(px4.parse(px4_turn(link, px4.actuators(t, [0.6] * 4))), "HIL_SENSOR")
        t = out[0].time_usec
    assert link.vehicle.y[13:17] == pytest.approx([0.6 * 300.0] * 4, rel=1e-3)
    for _ in range(25):  # disarmed: nonzero controls are ignored too
        out = of_type(px4.parse(px4_turn(link, px4.actuators(t, [0.6] * 4, armed=False))),
                      "HIL_SENSOR")
        t = out[0].time_usec
    assert link.omega_cmd_rad_s == (0.0, 0.0, 0.0, 0.0)
    assert max(link.vehicle.y[13:17]) < 1.0  # 0.1 s = 20 motor time constants
    assert link.counters["disarmed_msgs"] == 25


def test_bad_controls_and_garbage_are_refused_and_counted():
    link, px4 = make_link(z_m=5.0), Px4Side()
    px4_turn(link, px4.actuators(0, [0.5] * 4))
    before = link.omega_cmd_rad_s
    t = link.last_sensor_usec
    out = px4.parse(px4_turn(link, px4.actuators(t, [math.nan, 0.5, 0.5, 0.5])))
    assert of_type(out, "HIL_SENSOR")  # still an answer: lockstep goes on
    out = px4.parse(px4_turn(link, px4.actuators(link.last_sensor_usec, [5.0, 0.5, 0.5, 0.5])))
    assert of_type(out, "HIL_SENSOR")
    assert link.omega_cmd_rad_s == before
    assert link.counters["refused_controls"] == 2
    assert px4_turn(link, b"\xfd\x05garbage\x00\x01\x02" * 5) == b""
    assert px4_turn(link, bytes(range(256))) == b""
    assert link.counters["bad_frames"] >= 1


def test_split_frames_are_reassembled():
    link, px4 = make_link(), Px4Side()
    frame = px4.actuators(0, [0.1] * 4)
    assert px4_turn(link, frame[:7]) == b""
    assert of_type(px4.parse(px4_turn(link, frame[7:])), "HIL_SENSOR")


def test_hover_command_from_the_param_file_holds_altitude():
    """With PX4's hover thrust (THR_MDL_FAC 1 => output = sqrt(thrust)) the vehicle holds z."""
    values = read_param_file(PX4_PARAMS_FILE)
    assert values["THR_MDL_FAC"] == 1.0
    c = math.sqrt(values["MPC_THR_HOVER"])

    def fly(cmd):
        link, px4 = make_link(z_m=2.0), Px4Side()
        t = 0
        for _ in range(500):  # 2 s
            out = of_type(px4.parse(px4_turn(link, px4.actuators(t, [cmd] * 4))), "HIL_SENSOR")
            t = out[0].time_usec
        return link.vehicle.y[2]

    assert fly(c) == pytest.approx(2.0, abs=0.02)
    assert fly(c * 1.05) > 2.5  # 10 % more thrust climbs: the check can fail
    assert fly(c * 0.95) < 1.5


# --- over a real loopback TCP socket, with PX4's side played by pymavlink ------------------


@pytest.fixture
def served():
    """The vehicle process with the PX4 bridge as its partner (lockstep timeout 0.5 s); at
    the end, its counters: two connections, and the timeouts counted by the process."""
    vehicle = Vehicle(PARAMS, physics_rate_hz=PHYSICS_RATE_HZ)
    clock = px4_hil.Px4HilClock(vehicle, px4_hil.Px4HilConfig(lockstep_timeout_s=0.5))
    bridge = px4_hil.Px4HilBridge(clock, port=0)
    with bridged(vehicle, bridge) as proc:
        yield vehicle, bridge.address, proc
    c = proc.counters_report()
    assert c["connections"] == 2 and c["lockstep_timeouts"] >= 1
    # a timeout is the process's lockstep timeout, and the partner's fallback step
    assert proc.counters["lockstep_timeouts"] == c["timeout_steps"]


def read_sensors(sock, px4, wait_s):
    """HIL_SENSOR messages that arrive within ``wait_s``."""
    out = []
    end = time.monotonic() + wait_s
    while True:
        left = end - time.monotonic()
        if left <= 0:
            return out
        r, _, _ = select.select([sock], [], [], left)
        if r:
            data = sock.recv(65536)
            if not data:
                return out
            out += of_type(px4.parse(data), "HIL_SENSOR")


def test_freewheel_to_lockstep_over_tcp_and_reconnect(served):
    vehicle, addr, _ = served
    px4 = Px4Side()
    sock = socket.create_connection(addr, timeout=5.0)
    # freewheel: real-time paced sensor stream without any answer (~25 in 0.1 s)
    free = read_sensors(sock, px4, 0.2)
    assert 20 <= len(free) <= 80
    assert all(b.time_usec - a.time_usec == 4000 for a, b in itertools.pairwise(free))
    # first answer: lockstep. From now on exactly one sensor message per answer, none ahead
    hover = [hover_command(PARAMS)] * 4
    sock.sendall(px4.actuators(free[-1].time_usec, hover))
    got = read_sensors(sock, px4, 0.1)
    newest = got[-1].time_usec if got else free[-1].time_usec
    # the backlog of freewheel samples sent meanwhile is answered as stale: no extra steps
    for _ in range(100):
        sock.sendall(px4.actuators(newest, hover))
        got = read_sensors(sock, px4, 0.02)
        assert len(got) == 1, len(got)
        assert got[0].time_usec == newest + 4000
        newest = got[0].time_usec
    # silence: nothing is sent ahead of an answer until the 0.5 s lockstep timeout
    assert read_sensors(sock, px4, 0.3) == []
    assert len(read_sensors(sock, px4, 0.4)) == 1
    assert vehicle.y[13:17] == pytest.approx([hover[0] * 300.0] * 4, rel=1e-3)
    sock.close()
    # PX4 restarts: accept again, freewheel again
    time.sleep(0.2)
    sock = socket.create_connection(addr, timeout=5.0)
    again = read_sensors(sock, px4, 0.2)
    assert len(again) >= 10 and again[0].time_usec > newest
    sock.close()
    time.sleep(0.1)


def test_freewheel_never_outruns_real_time():
    """Before PX4's first answer the sensor stream is paced at real time at most, whatever
    the speed-up: PX4 boots meanwhile, and 8x as many sensor messages as it can take left
    its estimator wrong (home 0.4-1 m off, "High Accelerometer Bias"). Lockstep then runs
    as fast as PX4 answers."""
    vehicle = Vehicle(PARAMS, physics_rate_hz=PHYSICS_RATE_HZ)
    bridge = px4_hil.Px4HilBridge(px4_hil.Px4HilClock(vehicle), port=0, speed=8.0)
    with bridged(vehicle, bridge):
        px4 = Px4Side()
        sock = socket.create_connection(bridge.address, timeout=5.0)
        t0 = time.monotonic()
        free = read_sensors(sock, px4, 0.4)
        wall = time.monotonic() - t0
        sim = (free[-1].time_usec - free[0].time_usec) * 1e-6
        assert sim <= wall + 0.02  # real time: 250 Hz, not the 2000 Hz of speed 8
        assert len(free) >= 40
        # lockstep after the first answer: many steps in little wall time
        newest = free[-1].time_usec
        sock.sendall(px4.actuators(newest, [0.0] * 4, armed=False))
        got = read_sensors(sock, px4, 0.05)  # the step it answered (+ freewheel in flight)
        newest = got[-1].time_usec if got else newest
        t0 = time.monotonic()
        steps = 0
        while time.monotonic() - t0 < 0.5:
            sock.sendall(px4.actuators(newest, [0.0] * 4, armed=False))
            got = []
            while not got and select.select([sock], [], [], 0.5)[0]:  # answered at once
                got = of_type(px4.parse(sock.recv(65536)), "HIL_SENSOR")
            newest = got[-1].time_usec
            steps += len(got)
        assert steps * 0.004 > 0.5  # lockstep: faster than real time (not freewheel-paced)
        sock.close()


@pytest.mark.parametrize(("msg_id", "interval"), [
    (math.nan, 5000.0), (math.inf, 5000.0), (mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, math.nan),
    (mavlink.MAVLINK_MSG_ID_HIL_GPS, math.inf), (1e12, -1e12)])
def test_set_message_interval_with_any_value_is_acked_not_fatal(msg_id, interval):
    link, px4 = make_link(), Px4Side()
    reply = px4.parse(px4_turn(link, px4.set_interval(msg_id, interval)))
    assert reply and reply[0].get_type() == "COMMAND_ACK"
    assert reply[0].result == mavlink.MAV_RESULT_UNSUPPORTED
    assert px4.parse(px4_freewheel(link))  # still stepping


def test_link_decodes_answers_into_typed_rotor_commands_and_never_steps():
    """The link is the wire only: HIL_ACTUATOR_CONTROLS become ``RotorCommand``s in the
    paper's rotor order (Ω_i/Ω_max, clamped to [0, 1]), bad controls a ``RefusedControls``
    that still answers; decoding advances no physics (the clock does)."""
    from sim_vehicle.bridge.geometry import PAPER_PLUS, PX4_PLUS_QFSITL, rotor_map
    from sim_vehicle.links.contract import RotorCommand

    cfg = px4_hil.Px4HilConfig()
    link, px4 = px4_hil.Px4HilLink(cfg), Px4Side()
    mapping = rotor_map(PX4_PLUS_QFSITL, PAPER_PLUS)
    outputs = [0.1, 0.2, 0.3, -0.5]
    answers, reply = link.decode(px4.actuators(12000, outputs)
                                 + px4.actuators(16000, [math.inf, 0.0, 0.0, 0.0])
                                 + px4.actuators(20000, [0.7] * 4, armed=False))
    assert reply == b""
    want = [0.0] * 4
    for i, j in enumerate(mapping):
        want[j] = max(outputs[i], 0.0)
    cmd, bad, off = answers
    assert isinstance(cmd, RotorCommand) and (cmd.stamp, cmd.unit_us, cmd.armed) == (12000, 1, True)
    assert cmd.controls == pytest.approx(want)
    assert isinstance(bad, px4_hil.RefusedControls) and bad.stamp == 16000 and bad.armed
    assert isinstance(off, RotorCommand) and off.controls == (0.0,) * 4 and not off.armed
    assert link.counters["refused_controls"] == 1 and link.counters["disarmed_msgs"] == 1
    assert set(link.counters) == set(px4_hil.LINK_COUNTER_NAMES)


def test_the_partner_accepts_in_its_poll_and_steps_only_when_connected():
    """The bridge is the process's partner, not a loop: without PX4 its poll accepts and
    no step is taken (time stands still); connected, a freewheel period gives one step
    (the process advances the physics, then the sensor data goes out); after PX4 left, a
    poll hangs up and the partner is back to accepting."""
    clock = make_link()
    bridge = px4_hil.Px4HilBridge(clock, port=0)
    px4 = Px4Side()
    try:
        assert bridge.command() is None and not bridge.lockstep
        sock = socket.create_connection(bridge.address, timeout=5.0)
        bridge.poll(1.0)
        assert bridge.conn is not None and clock.counters["connections"] == 1
        step = bridge.command()
        assert step == (clock.omega_cmd_rad_s, clock.physics_steps)
        assert clock.counters["freewheel_steps"] == 1 and clock.vehicle.t_s == 0.0
        clock.vehicle.advance(*step)
        bridge.send_state()
        bridge.send_state()  # once per step
        assert [m.time_usec for m in read_sensors(sock, px4, 0.1)] == [4000]
        sock.close()
        bridge.poll(1.0)  # EOF: hung up
        assert bridge.conn is None and not clock.lockstep and bridge.answered()
        assert bridge.command() is None
    finally:
        bridge.close()


def test_the_bridged_process_publishes_status_through_its_loop():
    """The process's status topic (its counters, the partner's lockstep) while PX4 is in
    lockstep: the same path as the onboard flight stack's."""
    vehicle = Vehicle(PARAMS, physics_rate_hz=PHYSICS_RATE_HZ)
    tm = Recorder()
    bridge = px4_hil.Px4HilBridge(px4_hil.Px4HilClock(vehicle, telemetry=tm), port=0)
    with bridged(vehicle, bridge, tm):
        px4 = Px4Side()
        sock = socket.create_connection(bridge.address, timeout=5.0)
        newest = read_sensors(sock, px4, 0.1)[-1].time_usec
        end = time.monotonic() + 1.5  # the status is due once a wall second
        while time.monotonic() < end:
            sock.sendall(px4.actuators(newest, [0.0] * 4, armed=False))
            got = read_sensors(sock, px4, 0.01)
            newest = got[-1].time_usec if got else newest
        sock.close()
    status = [f for topic, _, f in tm.samples if topic == "status"]
    assert len(status) >= 2
    first, last = status[0]["link"], status[-1]["link"]
    assert (first["lockstep"], first["armed"]) == (False, False)  # before PX4 came
    assert first["bridge"]["connections"] == 0
    assert last["lockstep"] is True and last["bridge"]["lockstep_steps"] > 0
    assert status[-1]["counters"]["periods"] > 0
    assert "lockstep_timeouts" in status[-1]["counters"]


@pytest.mark.parametrize("rate_hz", [None, 250.0])
def test_the_bridge_process_sends_odometry_at_the_rate_it_is_given(rate_hz):
    """``VehicleSetup.build_bridge_process(..., px4_position_rate_hz=)`` reaches the link."""
    proc = VehicleSetup().build_bridge_process(
        VehicleOptions(instance=free_instance()), QuietTelemetry(), "px4", port=0,
        px4_imu_rate_hz=500.0, px4_position_rate_hz=rate_hz)
    try:
        cfg = proc.partner.clock.config
        assert cfg.position_rate_hz == rate_hz and cfg.imu_rate_hz == 500.0
    finally:
        proc.partner.close()
