"""ArduPilot JSON backend: servo packets, replies parsed by SIM_JSON.cpp's rules, resets."""

from __future__ import annotations

import functools
import math
import re
import socket
import struct

import numpy as np
import pytest

from qfsitl.analysis.recording import NEAREST_STATE_US
from qfsitl.compose.blocks import controller_config
from qfsitl.compose.paper import INTEGRAL_OFFSET_TOL_M
from qfsitl.control.gains import position_gains
from qfsitl.mavlink.ports import ARDUPILOT_INSTANCE_STEP, ARDUPILOT_JSON_PORT_BASE, LOOPBACK
from qfsitl.mission import load_mission
from qfsitl.telemetry.publisher import TelemetryPublisher
from sim_vehicle.bridge import ardupilot_json as apj
from sim_vehicle.bridge import tuning
from sim_vehicle.bridge.paramfiles import ARDUPILOT_PARM_FILE, read_param_file
from sim_vehicle.bridge.tuning import ARDUPILOT_PWM_MAX_US, ARDUPILOT_PWM_MIN_US
from sim_vehicle.params import load_params
from sim_vehicle.vehicle import Vehicle
from tests.bridge.bridged import Recorder, ap_turn, bridged
from tests.sitl import MISSIONS

PARAMS = load_params()

# libraries/SITL/SIM_JSON.h keytable: (section, key, type, required), in its order
KEYTABLE = [
    ("", "timestamp", "double", True), ("", "latitude", "double", False),
    ("", "longitude", "double", False), ("", "altitude", "double", False),
    ("imu", "gyro", "vec3", True), ("imu", "accel_body", "vec3", True),
    ("", "position", "vec3", False), ("", "attitude", "vec3", False),
    ("", "quaternion", "quat", False), ("", "velocity", "vec3", True),
    *[("", f"rng_{i}", "float", False) for i in range(1, 7)],
    ("", "velocity_wind", "vec3", False), ("windvane", "direction", "float", False),
    ("windvane", "speed", "float", False), ("", "airspeed", "float", False),
    ("", "no_time_sync", "bool", False), ("", "no_lockstep", "bool", False),
    *[("rc", f"rc_{i}", "float", False) for i in range(1, 13)],
    ("battery", "voltage", "float", False), ("battery", "current", "float", False),
]


#: the start of a number as C's strtod reads it (leading white space, sign, decimal digits with
#: an optional point and exponent, or inf / infinity / nan; SIM_JSON's replies hold no hex)
_C_FLOAT = re.compile(r"\s*[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|(?i:inf(?:inity)?|nan))")


def strtod(s):
    """C strtod on the start of ``s`` (0.0 when nothing parses), within its first 40
    characters. (Trying every prefix with ``float`` cost 29 µs a number: 10 s of the suite's
    CPU in ``test_sitl_clock_advances_whole_frames``; it also took ``1_0`` for 10.)"""
    m = _C_FLOAT.match(s[:40])
    return float(m.group()) if m else 0.0


def parse_array(p, count):
    """SIM_JSON.cpp parse_array: skip to a digit or '-', strtod, expect ',' between numbers."""
    out, i = [], 0
    for k in range(count):
        while i < len(p) and p[i] != "-" and not p[i].isdigit():
            i += 1
        if i >= len(p):
            return None
        out.append(strtod(p[i:]))
        while i < len(p) and p[i] not in ",]":
            i += 1
        if k < count - 1:
            if i >= len(p) or p[i] != ",":
                return None
            i += 1
    return out


def parse_sensors(line):
    """SIM_JSON::parse_sensors: strstr for the section, then for the key, value at key + 2."""
    got = {}
    for section, key, kind, required in KEYTABLE:
        p = line.find(section)
        if p < 0:
            if required:
                return None
            continue
        p += len(section) + 1
        q = line.find(key, p)
        if q < 0:
            if required:
                return None
            continue
        v = line[q + len(key) + 2:]
        if kind in ("double", "float"):
            got[key] = strtod(v.lstrip())
        elif kind == "vec3":
            got[key] = parse_array(v, 3)
        elif kind == "quat":
            got[key] = parse_array(v, 4)
        else:
            got[key] = v[:4].lower() == "true" or (v[:5].lower() != "false" and strtod(v) != 0)
    return got


class SitlBuffer:
    """recv_fdm's framing: every '\\n' -> NUL, parse between the last two NULs."""

    def __init__(self):
        self.buf = b""

    def receive(self, data):
        self.buf += data.replace(b"\n", b"\0")
        p2 = self.buf.rfind(b"\0")
        if p2 <= 0:
            return None
        p1 = self.buf.rfind(b"\0", 0, p2)
        if p1 < 0:
            return None
        line = self.buf[p1 + 1:p2].decode()
        self.buf = self.buf[p2:]
        return parse_sensors(line)


def make_link(rate_hz=1200.0):
    return apj.ArduPilotJsonClock(Vehicle(PARAMS, physics_rate_hz=rate_hz))


#: steps of the shipped PWM range
RANGE_US = ARDUPILOT_PWM_MAX_US - ARDUPILOT_PWM_MIN_US


def pwm_for(c):
    return round(ARDUPILOT_PWM_MIN_US + c * RANGE_US)


def test_servo_packet_sizes_and_magics():
    assert apj.SERVO16.size == 40 and apj.SERVO32.size == 72
    p16 = apj.encode_servo_packet(1200, 7, [1500] * 4)
    p32 = apj.encode_servo_packet(1200, 7, [1500] * 20)
    assert len(p16) == 40 and struct.unpack_from("<H", p16)[0] == 18458
    assert len(p32) == 72 and struct.unpack_from("<H", p32)[0] == 29569
    assert apj.decode_servo_packet(p16).pwm_us[:4] == (1500,) * 4
    d32 = apj.decode_servo_packet(p32)
    assert d32.frame_count == 7 and len(d32.pwm_us) == 32 and d32.frame_rate_hz == 1200


def test_reply_parses_by_sitl_rules_at_rest():
    link, sitl = make_link(), SitlBuffer()
    reply = ap_turn(link, apj.encode_servo_packet(1200, 0, [1000] * 4))
    assert reply.startswith(b"\n") and reply.endswith(b"\n") and reply.count(b"\n") == 2
    assert b": " not in reply and b", " not in reply  # compact: `": true` would parse false
    s = sitl.receive(reply)  # the very first reply is parsed (leading newline)
    assert s is not None
    assert s["timestamp"] == pytest.approx(1 / 1200)
    assert s["accel_body"] == pytest.approx([0.0, 0.0, -9.81], abs=1e-9)
    assert s["gyro"] == pytest.approx([0.0, 0.0, 0.0])
    assert s["quaternion"] == pytest.approx([1.0, 0.0, 0.0, 0.0])
    assert s["position"] == pytest.approx([0.0, 0.0, 0.0])
    assert s["velocity"] == pytest.approx([0.0, 0.0, 0.0])
    for absent in ("velocity_wind", "attitude", "latitude", "altitude", "no_lockstep"):
        assert absent not in s  # no key is a prefix trap for another


def test_trailing_newline_only_would_lose_the_first_reply():
    sitl = SitlBuffer()
    line = ap_turn(make_link(), apj.encode_servo_packet(1200, 0, [1000] * 4)).strip(b"\n")
    assert sitl.receive(line + b"\n") is None  # why the bridge also sends a leading "\n"


def test_keys_are_found_where_we_wrote_them():
    link = make_link()
    link.vehicle.reset((1.0, 2.0, 3.0), 0.3)
    line = ap_turn(link, apj.encode_servo_packet(1200, 0, [1000] * 4)).decode().strip()
    for section, key, _, _ in KEYTABLE:
        start = line.find(section) + len(section) + 1 if section else 1
        q = line.find(key, start)
        if q >= 0:
            assert line[q - 1] == '"' and line[q + len(key):q + len(key) + 2] == '":', key
    s = parse_sensors(line)
    assert s["position"] == pytest.approx([1.0, -2.0, -3.0], abs=1e-3)  # NED from NWU
    w, _, _, z = s["quaternion"]
    assert 2 * math.atan2(z, w) == pytest.approx(-0.3, abs=1e-6)  # NED yaw = -NWU yaw


def test_motor_order_and_pwm_mapping():
    assert apj.pwm_to_command(0) == 0.0  # not driven
    assert apj.pwm_to_command(900) == 0.0
    assert apj.pwm_to_command(ARDUPILOT_PWM_MIN_US) == 0.0  # stopped (spool down, idle)
    assert apj.pwm_to_command(pwm_for(0.5)) == pytest.approx(0.5, abs=1 / RANGE_US)
    assert apj.pwm_to_command(ARDUPILOT_PWM_MAX_US) == 1.0
    assert apj.pwm_to_command(ARDUPILOT_PWM_MAX_US + 300) == 1.0
    link = make_link()
    ap_turn(link, apj.encode_servo_packet(1200, 0, [ARDUPILOT_PWM_MIN_US, ARDUPILOT_PWM_MIN_US,
                                                    pwm_for(0.8), 0]))  # M3 only
    # PLUSREV M3 = front CCW = the paper's rotor 1 (index 0)
    assert link.omega_cmd_rad_s == pytest.approx((0.8 * 300.0, 0.0, 0.0, 0.0),
                                                 abs=300.0 / RANGE_US)


def _output_to_pwm(actuator: float) -> int:
    """ArduCopter's AP_MotorsMulticopter::output_to_pwm: PWM_MIN + range·actuator, to an
    int16_t (C++ truncates toward zero)."""
    return int(ARDUPILOT_PWM_MIN_US + RANGE_US * actuator)


@pytest.mark.parametrize("pwm_max_us", [2000, ARDUPILOT_PWM_MAX_US])
def test_pwm_reads_the_truncated_interval_without_bias(pwm_max_us):
    """Actuators spread over many PWM steps, truncated as ArduCopter does, read back as
    the middle of each step: no bias (reading p as the interval's lower end would be half
    a step low on average), every error within half a step."""
    rng = np.random.default_rng(1)
    a = rng.uniform(0.3, 0.6, 20_000)
    n = pwm_max_us - ARDUPILOT_PWM_MIN_US
    pwm = (ARDUPILOT_PWM_MIN_US + n * a).astype(int)
    back = np.array([apj.pwm_to_command(int(p), ARDUPILOT_PWM_MIN_US, pwm_max_us)
                     for p in pwm])
    err = back - a
    assert np.max(np.abs(err)) <= 0.5 / n + 1e-12
    assert abs(float(np.mean(err))) < 0.02 / n  # unbiased (≈ 1/√N of a step)
    lower_end = (pwm - ARDUPILOT_PWM_MIN_US) / n - a
    assert float(np.mean(lower_end)) == pytest.approx(-0.5 / n, rel=0.05)


def test_pwm_range_resolves_the_paper_s_tolerances():
    """One µs of one motor at hover moves the paper's PD z equilibrium by
    g·ΔT/T / kp (kp of the position design): with the shipped range a quarter of Fig. 5's
    1 mm tolerance even when all four motors share the step; with the stock 1000–2000 µs
    one motor's step alone was 3.9 mm."""
    mission = load_mission(MISSIONS / "mass_low_pid.yaml")
    kp = position_gains(controller_config(mission.controller).position, integral=False).kp

    def z_shift_m(pwm_max_us: int) -> float:
        return (PARAMS.gravity_m_s2 * tuning.ardupilot_pwm_step_thrust_fraction(
            PARAMS, ARDUPILOT_PWM_MIN_US, pwm_max_us) / kp)
    assert 4 * z_shift_m(ARDUPILOT_PWM_MAX_US) <= 0.5 * INTEGRAL_OFFSET_TOL_M
    assert z_shift_m(2000) > 3 * INTEGRAL_OFFSET_TOL_M
    assert ARDUPILOT_PWM_MAX_US == 2**15 - 1  # the largest output_to_pwm's int16_t holds
    assert _output_to_pwm(1.0) == ARDUPILOT_PWM_MAX_US


def test_frame_count_reset_duplicate_and_skips():
    link, sitl = make_link(), SitlBuffer()
    for fc in range(600):  # 0.5 s at full thrust: climbs
        last = ap_turn(link, apj.encode_servo_packet(1200, fc, [ARDUPILOT_PWM_MAX_US] * 4))
    s = sitl.receive(last)
    assert s["position"][2] < -1.0
    # duplicate frame_count: the same reply again, no step
    steps = link.counters["steps"]
    assert ap_turn(link, apj.encode_servo_packet(1200, 599, [1000] * 4)) == last
    assert link.counters["steps"] == steps and link.counters["duplicates"] == 1
    # SITL restarted: frame_count back to 0 -> the vehicle is back at its start pose
    s = sitl.receive(ap_turn(link, apj.encode_servo_packet(1200, 0, [1000] * 4)))
    assert link.counters["resets"] == 1
    assert s["timestamp"] == pytest.approx(1 / 1200)  # backwards: SITL's "physics reset"
    assert s["position"] == pytest.approx([0.0, 0.0, 0.0]) and s["velocity"] == [0.0] * 3
    ap_turn(link, apj.encode_servo_packet(1200, 5, [1000] * 4))
    assert link.counters["frames_skipped"] == 4


def test_malformed_packets_are_counted_and_dropped():
    link = make_link()
    good = apj.encode_servo_packet(1200, 0, [1500] * 4)
    bad = [
        good[:-1], good + b"\0", b"", b"x" * 100,
        struct.pack("<H", 1234) + good[2:],  # wrong magic, right size
        struct.pack("<H", apj.MAGIC16) + apj.encode_servo_packet(1200, 0, [0] * 20)[2:],
        apj.encode_servo_packet(0, 0, [1500] * 4),  # zero frame rate
    ]
    for b in bad:
        assert ap_turn(link, b) is None
    assert link.counters["malformed"] == len(bad)
    assert link.counters["steps"] == 0
    assert ap_turn(link, good) is not None


def test_step_length_follows_frame_rate():
    link = make_link(rate_hz=1200.0)
    ap_turn(link, apj.encode_servo_packet(400, 0, [1000] * 4))  # 3 physics steps
    assert link.vehicle.t_s == pytest.approx(3 / 1200)


def test_hover_pwm_from_the_parm_file_holds_altitude():
    values = read_param_file(ARDUPILOT_PARM_FILE)
    assert values["MOT_THST_EXPO"] == 1.0 and values["MOT_SPIN_MIN"] == 0.0
    c = math.sqrt(values["MOT_THST_HOVER"])  # thrust_to_actuator with expo 1

    def fly(cmd):
        link = make_link()
        link.vehicle.reset((0.0, 0.0, 2.0), 0.0)
        link.start_pos_m = (0.0, 0.0, 2.0)
        for fc in range(2400):  # 2 s
            ap_turn(link, apj.encode_servo_packet(1200, fc, [pwm_for(cmd)] * 4))
        return link.vehicle.y[2]

    assert fly(c) == pytest.approx(2.0, abs=0.15)  # 1 µs PWM resolution: < 0.5 % thrust
    assert fly(c * 1.05) > 3.0
    assert fly(c * 0.95) < 1.0


def _sitl_socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((LOOPBACK, 0))
    sock.settimeout(2.0)
    return sock


def test_over_udp():
    """SITL over loopback, the vehicle process the loop: one reply per new frame, junk
    counted, the counters the process's and the bridge's together."""
    vehicle = Vehicle(PARAMS, physics_rate_hz=1200.0)
    bridge = apj.ArduPilotJsonBridge(apj.ArduPilotJsonClock(vehicle), port=0)
    sock, sitl = _sitl_socket(), SitlBuffer()
    with bridged(vehicle, bridge) as proc:
        for fc in range(10):
            sock.sendto(apj.encode_servo_packet(1200, fc, [1000] * 4), bridge.address)
            s = sitl.receive(sock.recvfrom(4096)[0])
            assert s["timestamp"] == pytest.approx((fc + 1) / 1200)
        sock.sendto(b"junk", bridge.address)
        sock.sendto(apj.encode_servo_packet(1200, 10, [1000] * 4), bridge.address)
        assert sitl.receive(sock.recvfrom(4096)[0]) is not None
    sock.close()
    c = proc.counters_report()
    assert c["malformed"] == 1 and c["replies"] == 11 and c["steps"] == 11
    assert c["lockstep_timeouts"] == 0  # SITL is the clock: the wait has no timeout
    assert apj.ArduPilotJsonConfig(instance=2).port == (ARDUPILOT_JSON_PORT_BASE
                                                       + 2 * ARDUPILOT_INSTANCE_STEP)


def test_a_lost_reply_is_sent_again_for_the_repeated_frame_without_a_step():
    """SITL resends a frame whose reply it did not get: the process answers it with the
    reply sent last, and its period count (one per step) does not move."""
    vehicle = Vehicle(PARAMS, physics_rate_hz=1200.0)
    bridge = apj.ArduPilotJsonBridge(apj.ArduPilotJsonClock(vehicle), port=0)
    sock = _sitl_socket()
    with bridged(vehicle, bridge) as proc:
        sock.sendto(apj.encode_servo_packet(1200, 0, [1000] * 4), bridge.address)
        first = sock.recvfrom(4096)[0]
        sock.sendto(apj.encode_servo_packet(1200, 0, [ARDUPILOT_PWM_MAX_US] * 4),
                    bridge.address)
        assert sock.recvfrom(4096)[0] == first
        sock.sendto(apj.encode_servo_packet(1200, 1, [1000] * 4), bridge.address)
        assert sock.recvfrom(4096)[0] != first
    sock.close()
    c = proc.counters_report()
    assert c["duplicates"] == 1 and c["steps"] == 2
    # the process's loop took the two steps, one period each (+ the one the stop ended)
    assert c["periods"] in (2, 3)


def test_the_bridged_process_publishes_its_status_and_state():
    """The status topic comes from the process's loop (its counters, the partner's link
    status), the state from the bridge's clock."""
    vehicle = Vehicle(PARAMS, physics_rate_hz=1200.0)
    tm = Recorder()
    bridge = apj.ArduPilotJsonBridge(apj.ArduPilotJsonClock(vehicle, telemetry=tm), port=0)
    sock = _sitl_socket()
    with bridged(vehicle, bridge, tm):
        for fc in range(8):
            sock.sendto(apj.encode_servo_packet(1200, fc, [1000] * 4), bridge.address)
            sock.recvfrom(4096)
    sock.close()
    status = [f for topic, _, f in tm.samples if topic == "status"]
    assert status and status[0]["link"]["lockstep"] is True
    assert set(status[0]["link"]["bridge"]) == set(apj.COUNTER_NAMES)
    assert set(status[0]["counters"]) >= {"periods", "lockstep_timeouts"}
    assert [t for t, _, _ in tm.samples].count("state") == 8 // bridge.clock.config.telemetry_every


def test_reply_is_json_and_the_same_as_json_dumps():
    """The orjson reply (the link's hot path) reads back exactly as json.dumps of
    the same values would; non-finite values are written as 0."""
    import json

    link = make_link()
    link.vehicle.reset((1.0, -2.0, 3.0), 0.7)
    for fc in range(50):
        reply = ap_turn(link, apj.encode_servo_packet(1200, fc, [pwm_for(c) for c in
                                                                 (0.4, 0.5, 0.45, 0.55)]))
    doc = json.loads(reply)
    y = link.vehicle.y
    assert doc["timestamp"] == apj.sitl_timestamp(link.vehicle.t_s)
    assert doc["position"] == [y[0], -y[1], -y[2]] and doc["velocity"] == [y[3], -y[4], -y[5]]
    assert doc["imu"]["gyro"] == [y[10], -y[11], -y[12]]
    assert doc["quaternion"] == [y[6], y[7], -y[8], -y[9]]
    assert list(doc) == ["timestamp", "imu", "position", "velocity", "quaternion"]
    bad = list(y)
    bad[0], bad[4], bad[10] = math.nan, math.inf, -math.inf
    doc = json.loads(apj.state_json(1.5, bad, (0.0, 0.0, 0.0), 9.81))
    assert doc["position"][0] == 0.0 and doc["velocity"][1] == 0.0 and doc["imu"]["gyro"][0] == 0.0
    assert doc["timestamp"] == 1.5


class _Recorder:
    def __init__(self, subscribed=True):
        self.subscribed = subscribed
        self.samples = []

    def wants(self, topic):
        return self.subscribed

    def publish(self, topic, t_s, **fields):
        self.samples.append((topic, t_s))

    def event(self, t_s, kind, text):
        pass


def _sent_to(sent: list[str], topic: str, t_s: float, **fields: object) -> None:
    sent.append(topic)


def test_state_telemetry_every_n_packets_and_none_when_disabled_or_unwanted():
    on = _Recorder()
    link = apj.ArduPilotJsonClock(Vehicle(PARAMS, physics_rate_hz=1200.0), telemetry=on)
    for fc in range(60):
        ap_turn(link, apj.encode_servo_packet(1200, fc, [1000] * 4))
    assert [t for t, _ in on.samples] == ["state"] * (60 // link.config.telemetry_every)
    spacing_us = link.config.telemetry_every / 1200 * 1e6
    assert spacing_us / 2 + 500 <= NEAREST_STATE_US  # recordings still join (ms stamps)
    for off in (_Recorder(subscribed=False),  # telemetry on, nobody subscribed to state
                TelemetryPublisher(None, "v", "test")):  # an app's --no-telemetry
        sent: list[str] = []
        off.publish = functools.partial(_sent_to, sent)  # type: ignore[method-assign]
        link = apj.ArduPilotJsonClock(Vehicle(PARAMS, physics_rate_hz=1200.0), telemetry=off)
        for fc in range(60):
            ap_turn(link, apj.encode_servo_packet(1200, fc, [1000] * 4))
        assert sent == []  # not even built


def test_udp_receive_times_out_without_a_python_socket_timeout():
    """The bridge's socket blocks in the kernel (SO_RCVTIMEO) instead of a Python timeout,
    which polls before every call; poll() still returns after about 0.1 s."""
    import time

    server = apj.ArduPilotJsonBridge(make_link(), port=0)
    try:
        assert server.sock.gettimeout() in (None, 0.1)
        t0 = time.monotonic()
        server.poll(10.0)  # the kernel's timeout, whatever the argument
        assert not server.answered()
        assert 0.05 < time.monotonic() - t0 < 1.0
    finally:
        server.close()


def test_hot_path_commands_equal_the_reference_mapping():
    """The link maps PWM inline; it agrees with pwm_to_command + outputs_to_rotor_commands."""
    import random

    from sim_vehicle.bridge.geometry import outputs_to_rotor_commands

    rng = random.Random(3)
    link = make_link()
    for fc in range(300):
        top = ARDUPILOT_PWM_MAX_US
        pwm = [rng.choice([0, 900, 1000, 1001, top, top + 100, rng.randint(0, top + 200)])
               for _ in range(4)]
        ap_turn(link, apj.encode_servo_packet(1200, fc, pwm + [1500] * 10))
        want = outputs_to_rotor_commands([apj.pwm_to_command(p) for p in pwm], link.mapping,
                                         PARAMS.omega_max_rad_s)
        assert link.omega_cmd_rad_s == pytest.approx(want, abs=1e-12)


def test_link_decodes_servo_packets_into_typed_frames_and_never_steps():
    """The link is the wire only: a servo packet becomes a ``ServoFrame`` (frame rate, frame
    count, Ω_i/Ω_max in the paper's rotor order); a malformed one None, counted. It holds no
    vehicle: the clock steps."""
    link = apj.ArduPilotJsonLink(apj.ArduPilotJsonConfig())
    sent = [ARDUPILOT_PWM_MIN_US, pwm_for(0.25), pwm_for(0.8), 0]
    frame = link.decode(apj.encode_servo_packet(400, 7, sent))
    assert frame is not None
    rate_hz, frame_count, controls = frame
    assert (rate_hz, frame_count) == (400, 7)
    want = [0.0] * 4
    for i, j in enumerate(link.mapping):
        want[j] = apj.pwm_to_command(sent[i])
    assert controls == pytest.approx(want, abs=1e-12)
    assert link.decode(b"junk") is None
    assert link.counters == {"packets": 2, "malformed": 1}
    y = list(Vehicle(PARAMS, physics_rate_hz=1200.0).y)
    reply = link.encode_state(0.5, y, (0.0, 0.0, 0.0), 9.81)
    assert reply.startswith(b"\n") and reply.endswith(b"\n")
    assert SitlBuffer().receive(reply)["timestamp"] == 0.5


@pytest.mark.parametrize("rate_hz", [800, 400])
def test_sitl_clock_advances_whole_frames(rate_hz):
    """SITL's clock is whole µs, advanced by the truncated difference of two stamps
    (SIM_JSON.cpp ``recv_fdm``: ``time_now_us += deltat * 1.0e6``, a ``uint64_t``): every
    frame of a µs-whole period (800 Hz: 1250 µs, the rate ``run --stack`` gives ArduCopter;
    400 Hz: its main loop's 2500 µs) must advance it by exactly that period, and the stamp
    stays within 10⁻⁷ of the simulated time. The plain time k·h came out 1 µs short on 7 %
    of the frames, which the 400 Hz main loop saw as a late sample."""
    link = make_link(rate_hz=float(rate_hz))
    sitl = SitlBuffer()
    period_us = 10**6 // rate_hz
    pwm = [pwm_for(0.4)] * 4
    now_us, last_s, short, long_ = 0, 0.0, 0, 0
    for fc in range(20 * rate_hz):  # 20 simulated seconds
        stamp = sitl.receive(ap_turn(link, apj.encode_servo_packet(rate_hz, fc, pwm)))
        t_s = stamp["timestamp"]
        step_us = int(now_us + (t_s - last_s) * 1.0e6) - now_us  # C: double, truncated
        short += step_us < period_us
        long_ += step_us > period_us
        now_us, last_s = now_us + step_us, t_s
        assert t_s == pytest.approx(link.vehicle.t_s, rel=1e-7)
    assert (short, long_) == (0, 0)
    assert now_us == 20 * rate_hz * period_us


def _sitl_dcm(q):
    """``Quaternion::rotation_matrix`` (AP_Math/quaternion.cpp): q1..q4 = w, x, y, z -> the
    body -> earth matrix SIM_JSON puts in ``dcm``."""
    q1, q2, q3, q4 = q
    return np.array([
        [1 - 2 * (q3 * q3 + q4 * q4), 2 * (q2 * q3 - q1 * q4), 2 * (q2 * q4 + q1 * q3)],
        [2 * (q2 * q3 + q1 * q4), 1 - 2 * (q2 * q2 + q4 * q4), 2 * (q3 * q4 - q1 * q2)],
        [2 * (q2 * q4 - q1 * q3), 2 * (q3 * q4 + q1 * q2), 1 - 2 * (q2 * q2 + q3 * q3)],
    ])


def test_reply_fields_follow_sim_json_s_conventions_tilted_and_accelerating():
    """The reply of a rolled, pitched, yawed, rotating and accelerating vehicle, read the way
    SITL reads it: ``dcm`` from ``quaternion`` maps body FRD to NED, its Euler angles
    (``Matrix3::to_euler``) are the vehicle's (roll right-wing-down, pitch nose-up, yaw from
    north to east: the NWU/FLU roll, −pitch, −yaw); ``accel_body``
    is the specific force, so ``dcm · accel_body + (0, 0, g)`` is the vehicle's acceleration in
    NED (``SIM_Aircraft::update_dynamics``: ``accel_body = dcmᵀ (accel_earth − g_down)``);
    ``gyro`` is the body rate in FRD; ``position`` and ``velocity`` are NED."""
    from qfsitl.math.rotations import euler_to_quat
    g = PARAMS.gravity_m_s2
    q_nwu = euler_to_quat(0.4, -0.3, 1.2)
    y = [1.0, 2.0, 3.0, 0.5, -0.7, 0.9, *q_nwu, 0.5, -0.2, 0.3, 0.0, 0.0, 0.0, 0.0]
    a_nwu = (1.0, -2.0, 3.0)
    s = parse_sensors(apj.state_json(0.01, y, a_nwu, g))
    flip = np.diag([1.0, -1.0, -1.0])  # NWU <-> NED and FLU <-> FRD
    dcm = _sitl_dcm(s["quaternion"])
    roll, pitch, yaw = (math.atan2(dcm[2, 1], dcm[2, 2]), -math.asin(dcm[2, 0]),
                        math.atan2(dcm[1, 0], dcm[0, 0]))
    assert (roll, pitch, yaw) == pytest.approx((0.4, 0.3, -1.2), abs=1e-6)
    a_ned = dcm @ np.array(s["accel_body"]) + np.array([0.0, 0.0, g])
    assert a_ned == pytest.approx(flip @ np.array(a_nwu), abs=1e-5)  # float32 on the wire
    assert s["gyro"] == pytest.approx([0.5, 0.2, -0.3], abs=1e-6)
    assert s["position"] == pytest.approx([1.0, -2.0, -3.0])
    assert s["velocity"] == pytest.approx([0.5, 0.7, -0.9], abs=1e-6)
    # a physical reading of the same: yawed 90° to the west (NWU yaw +90°), the nose is at
    # NED (0, −1, 0)
    nose = _sitl_dcm(parse_sensors(apj.state_json(
        0.0, [0.0] * 6 + list(euler_to_quat(0.0, 0.0, math.pi / 2)) + [0.0] * 7, (0, 0, 0), g
    ))["quaternion"])[:, 0]
    assert nose == pytest.approx([0.0, -1.0, 0.0], abs=1e-9)
