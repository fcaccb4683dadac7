"""The paper's position sensor as ArduCopter's external navigation
(``sim_vehicle.bridge.ardupilot_extnav``): the ODOMETRY as ArduPilot's ``handle_odometry``
reads it, one fix per EKF3 interval, the TCP transport, the parameters of the ``paper``
profile, and the bridge sending each fix before the reply SITL's loop reads it with.

Figures (ArduPilot 46ae78597c): EKF3 drops a fix closer than 20 ms to the one before
(``extNavIntervalMin_ms``); SITL's serial port takes (10⁷ / baud) µs per byte, in integer
arithmetic, off each stamp (``UARTDriver::receive_time_constraint_us``): at the 57 600 baud
of a default SERIAL2 that is 173 µs × ≈ 230 bytes ≈ 40 ms, which EKF3 fused as the fix's age
(its estimate ran 0.22 m ahead of the vehicle on Fig. 3's 5 m steps, seen).
"""

from __future__ import annotations

import itertools
import math
import socket

import pytest
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.math.rotations import euler_to_quat, quat_rotate
from qfsitl.mavlink import ids, ports
from qfsitl.mavlink.frames import DEFAULT_HOME, quat_nwu_flu_to_ned_frd, vec_nwu_to_ned
from qfsitl.runtime import flightstacks
from sim_vehicle.bridge import rates
from sim_vehicle.bridge.ardupilot_extnav import EXTNAV_SERIAL, ExtNavLink, ExtNavSender
from sim_vehicle.bridge.environment import Environment
from sim_vehicle.bridge.rates import (
    DEFAULT_STACK_RATES,
    PAPER_STACK_RATES,
    STACK_RATE_PROFILES,
)

#: EKF3's ``extNavIntervalMin_ms`` [s]
EKF3_INTERVAL_MIN_S = 0.020
#: the fixes' period [s of simulated time]
PERIOD_S = 1.0 / rates.ARDUPILOT_EXTNAV_RATE_HZ


def _state(t_s: float = 0.0) -> list[float]:
    """A tilted, turning, moving state (NWU/FLU, ``Vehicle.y``)."""
    q = euler_to_quat(0.3, -0.5, 1.0)
    return [1.0 + t_s, -2.0, 3.0, 0.5, -1.5, 0.25, *q, 0.1, -0.2, 0.3]


def _decode(data: bytes) -> mavlink.MAVLink_odometry_message:
    mav = mavlink.MAVLink(None)
    (msg,) = mav.parse_buffer(data)
    return msg


def test_the_fix_is_what_handle_odometry_reads() -> None:
    """Frames LOCAL_FRD / BODY_FRD (any other pair is ignored), position NED from home,
    the velocity in body FRD that ``vel = q * vel`` turns back into the NED velocity, no
    covariance (VISO_POS_M_NSE says it), and a component of ArduCopter's own system that is
    not the autopilot (ArduPilot drops its own sysid/compid as a routing loop)."""
    link = ExtNavLink(Environment(DEFAULT_HOME, noise=None))
    y = _state()
    m = _decode(link.frame(0.0, y))
    assert (m.frame_id, m.child_frame_id) == (mavlink.MAV_FRAME_LOCAL_FRD,
                                              mavlink.MAV_FRAME_BODY_FRD)
    assert (m.get_srcSystem(), m.get_srcComponent()) == (ids.ARDUPILOT_SYSID, ids.EXTNAV_COMPID)
    assert m.get_srcComponent() != mavlink.MAV_COMP_ID_AUTOPILOT1
    assert (m.x, m.y, m.z) == pytest.approx(vec_nwu_to_ned(tuple(y[0:3])), abs=1e-6)
    q = tuple(m.q)
    assert q == pytest.approx(quat_nwu_flu_to_ned_frd(tuple(y[6:10])), abs=1e-6)
    vel_ned = quat_rotate(q, (m.vx, m.vy, m.vz))
    assert vel_ned == pytest.approx(vec_nwu_to_ned(tuple(y[3:6])), abs=1e-5)
    assert math.isnan(m.pose_covariance[0]) and m.quality == 100
    assert m.estimator_type == mavlink.MAV_ESTIMATOR_TYPE_VISION


def test_one_fix_per_period_as_fast_as_ekf3_takes_them() -> None:
    """Asked every 1 ms frame (the ``paper`` profile's), a fix goes out every period of
    simulated time, none less than 20 ms (EKF3's least interval) after the one before."""
    link = ExtNavLink(Environment(DEFAULT_HOME, noise=None))
    frame_s = 1.0 / STACK_RATE_PROFILES[PAPER_STACK_RATES].ardupilot_frame_rate_hz
    sent = [k * frame_s for k in range(1, 1001) if link.frame(k * frame_s, _state()) is not None]
    assert len(sent) == round(1.0 * rates.ARDUPILOT_EXTNAV_RATE_HZ)
    gaps = [b - a for a, b in itertools.pairwise(sent)]
    assert min(gaps) >= EKF3_INTERVAL_MIN_S - 1e-9
    assert max(gaps) == pytest.approx(1.0 / rates.ARDUPILOT_EXTNAV_RATE_HZ, abs=1e-9)
    assert link.frame(0.0, _state()) is not None  # SITL's physics reset: time back to 0
    assert link.frame(0.001, _state()) is None


def test_the_sensor_noise_is_the_missions_position_sensor() -> None:
    from sim_vehicle.bridge.environment import NoiseConfig

    std = 0.002
    noise = NoiseConfig(0.0, 0.0, 0.0, 0.0, std, std, 0.005)
    link = ExtNavLink(Environment(DEFAULT_HOME, noise=noise, seed=3))
    y = _state()
    errs = []
    for k in range(2000):
        data = link.frame(k / rates.ARDUPILOT_EXTNAV_RATE_HZ, y)
        m = _decode(data)
        errs.append(m.x - y[0])
    rms = math.sqrt(sum(e * e for e in errs) / len(errs))
    assert rms == pytest.approx(std, rel=0.1)


def test_the_sender_connects_sends_and_drains_and_never_raises() -> None:
    """Nothing listening: no fix, no exception. A listener (SITL's serial port): it
    connects, the fixes arrive whole, what SITL sends is read and dropped; SITL gone:
    counted, closed, connected again later."""
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind((ports.LOOPBACK, 0))
    port = server.getsockname()[1]
    server.close()
    sender = ExtNavSender(ExtNavLink(Environment(DEFAULT_HOME, noise=None)), port=port)
    sender.after_step(0.0, _state())  # nobody there
    assert sender.counters["extnav_sent"] == 0 and sender.sock is None
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind((ports.LOOPBACK, port))
    server.listen(1)
    try:
        sender._next_try = 0.0  # the next attempt now, not RECONNECT_S later
        sender.after_step(PERIOD_S, _state(PERIOD_S))
        peer, _ = server.accept()
        peer.settimeout(2.0)
        peer.sendall(b"\xfd" * 100)  # SITL's heartbeats, read and dropped
        for k in range(2, 6):
            sender.after_step(k * PERIOD_S, _state(k * PERIOD_S))
        got = b""
        while len(got) < 5 * len(ExtNavLink(Environment(noise=None)).frame(0.0, _state())):
            got += peer.recv(65536)
        msgs = mavlink.MAVLink(None).parse_buffer(got)
        assert [m.time_usec for m in msgs] == [round(k * PERIOD_S * 1e6) for k in range(1, 6)]
        assert sender.counters["extnav_connects"] == 1
        assert sender.counters["extnav_sent"] == 5
        assert sender.counters["extnav_bytes_in"] == 100
        peer.close()
        sender._next_try = math.inf  # no new attempt within this part
        for k in range(6, 40):  # SITL gone: a send fails or the drain sees the close
            sender.after_step(k * PERIOD_S, _state())
        assert sender.sock is None
        sender._next_try = 0.0  # the next due fix connects again
        sender.after_step(40 * PERIOD_S, _state())
        again, _ = server.accept()
        again.close()
        assert sender.counters["extnav_connects"] == 2
    finally:
        server.close()
        sender.close()


def test_the_port_is_sitls_serial2_of_the_instance() -> None:
    for n in (0, 1):
        s = ExtNavSender(ExtNavLink(Environment(noise=None)), instance=n)
        assert s.address == (ports.LOOPBACK, ports.ardupilot_mavlink_port(n, EXTNAV_SERIAL))
    assert EXTNAV_SERIAL == 2  # SERIAL0 the companion's, SERIAL1 a ground station's


def test_the_paper_profile_flies_ardupilot_on_the_position_sensor_and_fast_on_gps(
        tmp_path) -> None:
    """``paper --stack ardupilot``: the defaults file turns SERIAL2 into a MAVLink port at a
    baud whose transport time SITL computes as 0 µs a byte, and EKF3's source 1 to the
    external navigation; ``run --stack ardupilot`` keeps SITL's GPS and SERIAL2 off."""
    paper = STACK_RATE_PROFILES[PAPER_STACK_RATES]
    fast = STACK_RATE_PROFILES[DEFAULT_STACK_RATES]
    assert paper.ardupilot_extnav_rate_hz == rates.ARDUPILOT_EXTNAV_RATE_HZ
    assert fast.ardupilot_extnav_rate_hz is None
    text = flightstacks.ardupilot_rates_file(tmp_path, paper).read_text()
    given = dict(line.split() for line in text.splitlines())
    p = rates.ARDUPILOT_EXTNAV_PARAMS
    assert {k: float(v) for k, v in given.items() if k in p} == {k: float(v) for k, v in p.items()}
    baud = int(given[f"SERIAL{EXTNAV_SERIAL}_BAUD"])
    frame = ExtNavLink(Environment(DEFAULT_HOME, noise=None)).frame(0.0, _state())

    def transport_us(baud: int) -> int:  # receive_time_constraint_us, 10 bits a byte
        return (1_000_000 * 10 // baud) * len(frame)

    assert transport_us(baud) == 0
    assert transport_us(57_600) > 0.75 * 1e6 / rates.ARDUPILOT_EXTNAV_RATE_HZ  # the default
    assert given["EK3_SRC1_POSXY"] == given["EK3_SRC1_VELXY"] == "6"
    fast_text = flightstacks.ardupilot_rates_file(tmp_path, fast).read_text()
    assert not set(dict(line.split() for line in fast_text.splitlines())) & set(p)


class _Recorder:
    def __init__(self, clock) -> None:
        self.clock = clock
        self.calls: list[tuple[float, bool]] = []
        self.counters = {"extnav_sent": 0}

    def after_step(self, t_s: float, y: list[float]) -> None:
        self.calls.append((t_s, self.clock.stepped))  # stepped: its reply not yet made

    def close(self) -> None:
        pass


def test_the_bridge_sends_the_fix_of_the_step_before_its_reply() -> None:
    """SITL reads its serial ports in the loop the reply starts: the fix for the state
    of the reply goes out first, stamped with its time."""
    from sim_vehicle.bridge import ardupilot_json as apj
    from sim_vehicle.params import load_params
    from sim_vehicle.vehicle import Vehicle

    vehicle = Vehicle(load_params(), physics_rate_hz=1000.0)
    clock = apj.ArduPilotJsonClock(vehicle)
    rec = _Recorder(clock)
    bridge = apj.ArduPilotJsonBridge(clock, port=0, extnav=rec)  # type: ignore[arg-type]
    try:
        clock.take(apj.encode_servo_packet(1000, 1, [1000] * 4))
        assert clock.step() is not None
        bridge.send_state()
        assert rec.calls == [(vehicle.t_s, True)]  # before the reply was made
        assert not clock.stepped and clock.last_reply is not None
        assert "extnav_sent" in bridge.status()["bridge"]
    finally:
        bridge.close()


@pytest.mark.parametrize("name", sorted(STACK_RATE_PROFILES))
def test_the_vehicle_process_gives_ardupilot_the_profile_s_position_sensor(name) -> None:
    """``qfsitl vehicle --bridge ardupilot --stack-rates NAME``: the bridge sends the fixes
    at the profile's rate from the mission's position sensor (``paper``), or none
    (``fast``)."""
    import argparse

    from qfsitl.apps import vehicle as vehicle_app
    from tests.sitl import QuietTelemetry, free_instance

    parser = argparse.ArgumentParser()
    vehicle_app.register(parser.add_subparsers())
    args = parser.parse_args(["vehicle", "--bridge", "ardupilot", "--stack-rates", name,
                              "--instance", str(free_instance())])
    opts, setup = vehicle_app.options_from_args(args)
    rate_hz = STACK_RATE_PROFILES[name].ardupilot_extnav_rate_hz

    class Opening:
        def result(self) -> QuietTelemetry:
            return QuietTelemetry()

    proc = vehicle_app.build_process(args, opts, setup, Opening())
    try:
        extnav = proc.partner.extnav
        if rate_hz is None:
            assert extnav is None
        else:
            assert extnav.link.rate_hz == rate_hz
            noise = extnav.link.environment.noise
            assert noise.gps_pos_std_m == setup.sensors.position_std_m
            assert extnav.address[1] == ports.ardupilot_mavlink_port(opts.instance,
                                                                     EXTNAV_SERIAL)
    finally:
        proc.partner.close()
