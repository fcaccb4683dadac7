"""No input ends a process: property-based (Hypothesis) over every message of the common
dialect, fed to the receive paths in process (no sockets).

For each message id, frames with every field drawn (NaN, ±inf, huge, negative, out-of-enum,
wrong and right target ids, strings and payloads of any length; valid CRCs, MAVLink 2 and 1)
go to the vehicle's links (``MavlinkLink.take``: the entry point of every received datagram)
— the offboard link from its owner, so every handler is reached — and to the offboard app's
receive path (decode, note, classify, control, answer). Nothing may raise, no service
handler may fail (``handler_errors`` stays 0: a handler that raised would be a bug found),
and the state stays sane: rotor commands within 0..Ω_max, thrust within 0..U1_max, a unit
attitude target, finite rates, every parameter within its range, a known flight mode, every
stream still buildable; at the end the vehicle process still runs its loop.
"""

from __future__ import annotations

import contextlib
import math
import os
import socket
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.compose.vehicle import VehicleSetup
from qfsitl.mavlink.codec import MavCodec
from qfsitl.mavlink.ids import DEFAULT_SYSID, GCS_COMPID, GCS_SYSID, OFFBOARD_COMPID
from qfsitl.mavlink.ports import LOOPBACK
from qfsitl.mavlink.px4_modes import MainMode
from qfsitl.mavlink.signing import MAX_TIMESTAMP
from sim_vehicle.process import VehicleOptions
from tests.fuzzing import MESSAGE_CLASSES, frame, payloads
from tests.sitl import MISSIONS, free_instance

OWNER = (LOOPBACK, 40001)
OWNER_IDS = (DEFAULT_SYSID, OFFBOARD_COMPID)
GCS = (LOOPBACK, 40002)
#: examples per message id and receiver (QFSITL_FUZZ_EXAMPLES=500 for a deeper search)
EXAMPLES = int(os.environ.get("QFSITL_FUZZ_EXAMPLES", "10"))
IDS = list(MESSAGE_CLASSES)
FUZZ = settings(max_examples=EXAMPLES, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


class _Quiet:
    def publish(self, *a, **k) -> None: ...
    def event(self, *a, **k) -> None: ...
    def publish_status(self, *a, **k) -> None: ...
    def close(self) -> None: ...


@pytest.fixture(scope="module")
def proc():
    p = VehicleSetup().build_process(VehicleOptions(instance=free_instance()), _Quiet())
    p.offboard.take(MavCodec(*OWNER_IDS).pack(mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_ONBOARD_CONTROLLER, 0, 0, 0, 0, 3)), OWNER)  # the owner
    yield p
    for link in p.links:
        link.close()


def _assert_sane(p) -> None:
    """The vehicle process's state after any input."""
    v = p.vehicle.params
    ext = p.flight.pilot.external
    assert all(0.0 <= w <= v.omega_max_rad_s * (1 + 1e-3) for w in ext.omega_rad_s), ext
    assert 0.0 <= ext.u1_n <= v.u1_max_n * (1 + 1e-6), ext
    assert abs(math.sqrt(sum(q * q for q in ext.q_ref)) - 1.0) < 1e-6, ext
    assert all(math.isfinite(r) for r in ext.omega_ref_body_rad_s), ext
    assert ext.answered_us <= p.sent_us
    params = p.flight.params
    for name, value in params.values().items():
        spec = params.spec(name)
        assert spec.min_value <= value <= spec.max_value, (name, value)
    c = p.flight.commander
    assert c.main_mode in {int(m) for m in MainMode}, c.mode_name
    assert isinstance(c.armed, bool)
    streams = list(p.flight.streams.active())
    assert all(math.isfinite(hz) and hz > 0 for hz in p.flight.streams.active().values())
    p.build(streams)  # every stream still builds


def _feed(p, link, data: bytes, addr) -> None:
    errors = link.handler_errors
    link.take(data, addr)
    assert link.handler_errors == errors, "a handler raised (see the captured stderr)"
    _assert_sane(p)
    if any(lk.codec.signing_on for lk in p.links):  # a SETUP_SIGNING took: its key is in
        assert int.from_bytes(data[7:10], "little") == mavlink.MAVLINK_MSG_ID_SETUP_SIGNING
        assert all(lk.codec.mav.signing.timestamp <= MAX_TIMESTAMP for lk in p.links)
        p.set_signing(None)  # force; off again, so that every handler stays reachable


def _fuzz(p, msg_id: int, fuzzed: set[int]) -> None:
    """Any message ``msg_id`` (v1 and v2 frames, any sequence and lockstep stamp) to both
    links of ``p``: no handler raises, the state stays sane; ``msg_id`` joins ``fuzzed``."""
    cls = MESSAGE_CLASSES[msg_id]

    @FUZZ
    @given(payload=payloads(cls), seq=st.integers(0, 255), v1=st.booleans(),
           stamp=st.sampled_from((0, 4000, 8000, 2**40)))
    def check(payload: bytes, seq: int, v1: bool, stamp: int) -> None:
        p.sent_us = stamp  # the state sent last (lockstep's reference)
        v1 = v1 and msg_id < 256 and len(payload) <= 255
        _feed(p, p.offboard, frame(msg_id, payload, *OWNER_IDS, seq, v1), OWNER)
        _feed(p, p.gcs, frame(msg_id, payload, GCS_SYSID, GCS_COMPID, seq, v1), GCS)

    check()
    fuzzed.add(msg_id)


@pytest.fixture(scope="module")
def fuzzed_ids() -> set[int]:
    """The message ids fed to the module's vehicle process so far."""
    return set()


@pytest.mark.parametrize("msg_id", IDS, ids=[MESSAGE_CLASSES[i].msgname for i in IDS])
def test_any_message_to_the_vehicle_links(proc, fuzzed_ids: set[int], msg_id: int) -> None:
    _fuzz(proc, msg_id, fuzzed_ids)


@pytest.fixture(scope="module")
def fuzzed_proc(proc, fuzzed_ids: set[int]):
    """The module's vehicle process once every message id was fed to it: by the tests above
    when they ran first, else here (so the test below means the same run alone)."""
    for msg_id in IDS:
        if msg_id not in fuzzed_ids:
            _fuzz(proc, msg_id, fuzzed_ids)
    assert fuzzed_ids == set(IDS)
    return proc


def test_the_vehicle_still_runs_and_flies_after_the_fuzz(fuzzed_proc) -> None:
    """After every message id above: the loop runs, the physics stays finite."""
    proc = fuzzed_proc
    c = proc.flight.commander
    proc.flight.params.set("COM_OF_LOSS_T", 0.5)
    c.arm(proc.t_s, force=True)
    proc.opts.duration_s = proc.t_s + 50 * proc.dt_s
    proc._k = round(proc.t_s / proc.dt_s)
    proc.run()  # closes the links at the end (the fixture's teardown closes them again)
    assert proc.counters["periods"] >= 50
    assert all(math.isfinite(x) for x in proc.vehicle.y)


@pytest.mark.parametrize("at", [0, 3, 9, 12], ids=["x", "vx", "qz", "r"])
@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_a_state_not_finite_anywhere_is_an_emergency_not_the_end(at: int, bad: float) -> None:
    """A state value that is not finite, whichever (position, velocity, attitude, rates:
    every one the period's frames carry), is the physics diverged: the vehicle is reset
    and counts an emergency; the period's datagram goes out, nothing raises."""
    p = VehicleSetup().build_process(VehicleOptions(instance=free_instance()), _Quiet())
    try:
        p.vehicle._y[at] = bad
        p._send_state()
        assert p.counters["emergencies"] == 1
        assert all(math.isfinite(x) for x in p.vehicle.y)
    finally:
        for link in p.links:
            link.close()


# --- the offboard app's receive path ------------------------------------------------------------


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    from qfsitl.apps.offboard.app import OffboardApp, OffboardOptions
    from qfsitl.mission import load_mission

    mission = load_mission(MISSIONS / "mass_low_pid.yaml")  # with an integrator (on z)
    out = Path(tmp_path_factory.mktemp("offboard"))
    a = OffboardApp(OffboardOptions(mission, out, instance=free_instance(), progress=False))
    a.vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # hears the answers
    a.vehicle.bind(a.vehicle_addr)
    a.vehicle.setblocking(False)
    yield a
    a.vehicle.close()
    a.close()


def _good_state() -> bytes:
    """An estimate of the vehicle hovering at the origin, from the vehicle."""
    return MavCodec(1, 1).pack(mavlink.MAVLink_odometry_message(
        0, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, 0, 0, -1, [1, 0, 0, 0],
        0, 0, 0, 0, 0, 0, [math.nan] * 21, [math.nan] * 21, 0, mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT,
        0))


@pytest.mark.parametrize("msg_id", IDS, ids=[MESSAGE_CLASSES[i].msgname for i in IDS])
def test_any_message_to_the_offboard(app, msg_id: int) -> None:
    cls = MESSAGE_CLASSES[msg_id]
    good = _good_state()
    reader = MavCodec(GCS_SYSID)

    def answers() -> list:
        out: list = []
        with contextlib.suppress(BlockingIOError):
            while True:
                out += reader.decode(app.vehicle.recv(65535))
        return out

    @FUZZ
    @given(payload=payloads(cls), k=st.integers(0, app.side.n_steps - 1),
           sysid=st.sampled_from((1, 2, 255)), foreign=st.booleans())
    def check(payload: bytes, k: int, sysid: int, foreign: bool) -> None:
        data = frame(msg_id, payload, sysid, 1)
        decoded = MavCodec(GCS_SYSID).decode(data)
        flyable = not foreign and any(_flyable_estimate(m) for m in decoded)
        before = app.foreign_datagrams
        app.take(data, (LOOPBACK, 40003) if foreign else app.vehicle_addr, k)
        assert app.foreign_datagrams == before + foreign  # only the vehicle's are read
        assert len(answers()) == flyable  # answered: a flyable estimate, nothing else
        app.take(good, app.vehicle_addr, k)  # and the controller still answers sanely
        (answer,) = answers()
        assert all(math.isfinite(c) and 0.0 <= c <= 1.0 for c in answer.controls[:4]), answer

    check()


def _flyable_estimate(m) -> bool:
    """An estimate (ODOMETRY, not MOCAP) with finite fields and a unit quaternion (±10 %)."""
    if m.get_type() != "ODOMETRY" or m.estimator_type == mavlink.MAV_ESTIMATOR_TYPE_MOCAP:
        return False
    fields = (m.x, m.y, m.z, m.vx, m.vy, m.vz, m.rollspeed, m.pitchspeed, m.yawspeed, *m.q)
    return all(math.isfinite(f) for f in fields) and 0.9 <= math.hypot(*m.q) <= 1.1


def test_a_nan_estimate_is_dropped_not_answered_with_motors_off(app) -> None:
    """Regression: a NaN estimate was answered with all four rotors at 0 (finite, in range,
    flown). Now it is dropped unanswered and counted; a forged one from elsewhere unread."""
    codec = MavCodec(1, 1)
    nan = codec.pack(mavlink.MAVLink_odometry_message(
        8000, 1, 2, math.nan, 0, -1, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [0] * 21, [0] * 21, 0,
        mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT, 0))
    before, foreign = app.unusable_states, app.foreign_datagrams
    app.take(nan, app.vehicle_addr, 10)
    with pytest.raises(BlockingIOError):
        app.vehicle.recv(65535)  # no answer
    assert app.unusable_states == before + 1
    app.take(_good_state(), (LOOPBACK, 40003), 10)  # a good state, but not from the vehicle
    with pytest.raises(BlockingIOError):
        app.vehicle.recv(65535)
    assert app.foreign_datagrams == foreign + 1


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "python"])
def test_the_period_datagram_is_read_as_decode_reads_it(app, monkeypatch, compiled) -> None:
    """The period's datagram (the estimate's ODOMETRY, then HIL_STATE_QUATERNION + ODOMETRY
    MOCAP, as the vehicle packs it) is read without ``decode`` — compiled (the estimate
    answered, the truth behind it read by ``truth_read``) or not
    (``state_link.PERIOD_FRAMES``) — to the ``Odometry``s and the counters ``decode`` gives;
    a damaged truth takes the whole datagram the general way (``decode``): its ODOMETRY
    refused, counted as a bad CRC, the estimate read, nothing else."""
    from qfsitl.apps.offboard.compiled_period import Answered
    from qfsitl.mavlink.state_link import StateEncoder, StateSample, odometry_of

    assert app.compiled is not None
    if compiled:  # in flight: the period of t = 1 s answered compiled
        app.compiled.start(1_000_000, lambda k: True)
    else:  # the Python path's (no compiled period: attitude setpoints, impaired)
        monkeypatch.setattr(app, "compiled", None)

    vehicle = StateEncoder(mavlink.MAVLink(None, srcSystem=1, srcComponent=1))
    s = StateSample((0.1, -0.2, 1.0), (0.01, 0.02, -0.03), (0.6, 0.0, 0.0, 0.8), (0.1, 0.0, 0.2))
    truth = StateSample((0.2, -0.1, 1.1), (0.0, 0.02, -0.03), (0.8, 0.0, 0.0, 0.6), (0.0,) * 3)
    data = vehicle.encode_period(1.0, s, truth, (0.0, 0.0, 9.81))
    reference = MavCodec()
    want = [odometry_of(m) for m in reference.decode(data) if m.get_type() == "ODOMETRY"]
    decoded: list[bytes] = []
    decode = app.codec.decode
    monkeypatch.setattr(app.codec, "decode", lambda data: decoded.append(data) or decode(data))
    read_whole: list[bytes] = []
    whole = app.codec.decode_whole_frames
    monkeypatch.setattr(app.codec, "decode_whole_frames",
                        lambda frames, data, j: read_whole.append(data) or whole(frames, data, j))
    before = dict(app.codec.counters)
    got = app._accept(data, app.vehicle_addr)
    assert decoded == []
    if compiled:  # the estimate answered as it was read, its truth read behind it
        assert type(got[0]) is Answered and got[0].time_usec == 1_000_000
        assert repr(got[1:]) == repr(want[1:]) and read_whole == []
    else:
        assert repr(got) == repr(want) and read_whole == [data]
    assert {k: app.codec.counters[k] - before[k] for k in before} == reference.counters
    bad = bytearray(data)
    bad[-3] ^= 0x01  # in the truth's ODOMETRY's payload
    before = dict(app.codec.counters)
    got = app._accept(bytes(bad), app.vehicle_addr)
    assert decoded == [bytes(bad)]  # compiled too: a damaged truth is the general way's
    est, truths, other = app._classify(got)
    assert est is not None and truths == [] and not other  # the estimate, no truth
    assert app.codec.counters["bad_crc"] == before["bad_crc"] + 1
