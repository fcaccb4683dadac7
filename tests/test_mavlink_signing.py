"""MAVLink 2 signing (in process, no vehicle loop): keys as MAVProxy makes them, frames signed
and checked the same way as pymavlink, every unsigned, badly signed or replayed frame refused
and counted, replays across links, and the vehicle's links and SETUP_SIGNING."""

from __future__ import annotations

import socket
import sys
from pathlib import Path

import pytest
from MAVProxy.modules.mavproxy_signing import SigningModule
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.compose.vehicle import VehicleSetup
from qfsitl.mavlink import lean, signing
from qfsitl.mavlink.codec import MavCodec
from qfsitl.mavlink.ids import GCS_COMPID, GCS_SYSID
from qfsitl.mavlink.ports import LOOPBACK, offboard_port
from qfsitl.mavlink.signing import SigningKeyError, SigningStreams
from sim_vehicle.process import VehicleOptions
from tests.sitl import QuietTelemetry, free_instance

M = mavlink
KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
#: a signing time stamp a few seconds ago (each test's "now": a new stream is accepted if
#: it is at most a minute behind the receiver's, and a vehicle built later starts at its now)
T0 = 0


@pytest.fixture(autouse=True)
def _now(monkeypatch) -> None:
    monkeypatch.setattr(sys.modules[__name__], "T0", signing.timestamp_now() - 500_000)


def sender(key: bytes | None = KEY, link_id: int = 3, timestamp: int | None = None,
           ids: tuple[int, int] = (GCS_SYSID, GCS_COMPID)) -> M.MAVLink:
    """A pymavlink link that signs as ``mavutil.setup_signing`` sets it up (time stamp
    default: ``T0``)."""
    mav = M.MAVLink(None, srcSystem=ids[0], srcComponent=ids[1])
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.link_id = link_id
        mav.signing.timestamp = T0 if timestamp is None else timestamp
        mav.signing.sign_outgoing = True
    return mav


def receiver(streams: SigningStreams | None = None, key: bytes = KEY) -> MavCodec:
    codec = MavCodec(1, 1)
    codec.enable_signing(key, 0, streams or SigningStreams(), timestamp=T0)
    return codec


def command() -> M.MAVLink_message:
    return M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1.0, 0.0,
                                          0.0, 0.0, 0.0, 0.0, 0.0)


def actuators() -> M.MAVLink_message:
    return M.MAVLink_hil_actuator_controls_message(5, [0.25] * 16, 128, 0)


# --- keys ------------------------------------------------------------------------------------


def test_a_passphrase_file_gives_mavproxys_key_and_hex_is_the_key_itself(tmp_path: Path):
    f = tmp_path / "key"
    f.write_text("qfsitl-secret\n")
    assert signing.load_key(f) == SigningModule.passphrase_to_key(None, "qfsitl-secret")
    f.write_text(KEY.hex().upper() + "\n")
    assert signing.load_key(f) == KEY


@pytest.mark.parametrize("text", ["", "  \n", "two words", "naïve"])
def test_a_key_file_without_a_key_is_refused_naming_the_file(tmp_path: Path, text: str):
    f = tmp_path / "key"
    f.write_text(text, encoding="utf-8")
    with pytest.raises(SigningKeyError, match=str(f)):
        signing.load_key(f)
    with pytest.raises(SigningKeyError, match="cannot read"):
        signing.load_key(tmp_path / "missing")


# --- frames: the same as pymavlink both ways ------------------------------------------------


@pytest.mark.parametrize("msg", [command, actuators], ids=["pymavlink id", "lean id"])
def test_pymavlinks_signed_frames_are_accepted_and_ours_accepted_by_pymavlink(msg):
    codec = receiver()
    out = codec.decode(msg().pack(sender()))
    assert [m.get_type() for m in out] == [msg().get_type()]
    assert codec.counters["signed"] == 1 and codec.error_count() == 0
    # ours, through pymavlink's own check with the same key
    theirs = sender(timestamp=0)
    frames = codec.pack(command()) + lean.pack_message(codec.mav, lean.HIL_ACTUATOR_CONTROLS,
                                                       actuators())
    got = theirs.parse_buffer(frames)
    assert [m.get_type() for m in got] == ["COMMAND_LONG", "HIL_ACTUATOR_CONTROLS"]
    assert all(m._signed for m in got) and theirs.signing.goodsig_count == 2


@pytest.mark.parametrize("msg", [command, actuators], ids=["pymavlink id", "lean id"])
def test_unsigned_badly_signed_and_replayed_frames_are_refused_and_counted(msg):
    codec = receiver()
    assert codec.decode(msg().pack(sender(key=None))) == []
    assert codec.decode(msg().pack(sender(key=None), force_mavlink1=True)) == []
    assert codec.decode(msg().pack(sender(key=OTHER_KEY))) == []
    good = msg().pack(sender())
    assert len(codec.decode(good)) == 1
    assert codec.decode(good) == []  # the same frame again
    assert codec.decode(msg().pack(sender(timestamp=T0 - 1))) == []  # older, well signed
    tampered = bytearray(msg().pack(sender(timestamp=T0 + 5)))
    tampered[-7] ^= 0x01  # the time stamp's top byte: the signature no longer matches
    assert codec.decode(bytes(tampered)) == []
    c = codec.counters
    assert (c["unsigned"], c["bad_signature"], c["replayed"], c["signed"]) == (2, 2, 2, 1)
    assert codec.error_count() == 6 and c["decoded"] == 1


def test_a_new_stream_more_than_a_minute_behind_is_a_recording():
    codec = receiver()
    old = T0 - signing.NEW_STREAM_WINDOW - 1
    assert codec.decode(command().pack(sender(timestamp=old))) == []
    assert codec.counters["replayed"] == 1
    assert len(codec.decode(command().pack(sender(timestamp=T0 - 100)))) == 1


def test_a_forged_frame_changes_nothing_for_the_real_sender():
    codec = receiver()
    forged = command().pack(sender(key=OTHER_KEY, timestamp=signing.MAX_TIMESTAMP - 10))
    assert codec.decode(forged) == []
    assert codec.counters["bad_signature"] == 1
    assert codec.mav.signing.timestamp < T0 + 10  # our time stamp did not jump either
    assert len(codec.decode(command().pack(sender()))) == 1


def test_a_frame_accepted_on_one_link_is_a_replay_on_the_other():
    streams = SigningStreams()
    a, b = receiver(streams), receiver(streams)
    frame = command().pack(sender())
    assert len(a.decode(frame)) == 1
    assert b.decode(frame) == [] and b.counters["replayed"] == 1


def test_our_time_stamp_follows_the_newest_accepted_and_radio_status_may_be_unsigned():
    codec = receiver()
    codec.decode(command().pack(sender(timestamp=T0 + 1000)))
    assert codec.mav.signing.timestamp == T0 + 1000
    radio = M.MAVLink_radio_status_message(1, 2, 3, 4, 5, 6, 7).pack(sender(key=None))
    assert [m.get_type() for m in codec.decode(radio)] == ["RADIO_STATUS"]
    assert codec.counters["accepted_unsigned"] == 1


# --- the vehicle's links -----------------------------------------------------------------------


@pytest.fixture
def client():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((LOOPBACK, 0))
    s.settimeout(2.0)
    yield s
    s.close()


def _proc(key: bytes | None):
    return VehicleSetup().build_process(
        VehicleOptions(instance=free_instance(), signing_key=key), QuietTelemetry())


def _replies(s: socket.socket, key: bytes | None) -> list:
    """What came back to ``s`` (checked with ``key`` as a pymavlink client would)."""
    rx = sender(key, timestamp=0)
    rx.signing.sign_outgoing = False
    out = []
    s.settimeout(0.3)
    try:
        while True:
            out += [m for m in rx.parse_buffer(s.recv(65535)) or [] if m.get_type() != "BAD_DATA"]
    except TimeoutError:
        return out


def test_the_vehicle_obeys_only_signed_commands_and_signs_its_replies(client):
    p = _proc(KEY)
    addr = client.getsockname()
    try:
        p.gcs.take(command().pack(sender(key=None)), addr)
        p.gcs.take(command().pack(sender(key=OTHER_KEY)), addr)
        assert _replies(client, None) == [] and not p.flight.commander.armed
        good = command().pack(sender())
        p.gcs.take(good, addr)
        (ack,) = [m for m in _replies(client, KEY) if m.get_type() == "COMMAND_ACK"]
        assert ack._signed and ack.result == M.MAV_RESULT_ACCEPTED
        assert p.flight.commander.armed
        p.offboard.take(good, addr)  # replayed on the other link
        c = p.counters_report()
        assert c["gcs_link"]["unsigned"] == 1 and c["gcs_link"]["bad_signature"] == 1
        assert c["offboard_link"]["replayed"] == 1 and p.undecodable() == 3
    finally:
        for link in p.links:
            link.close()


def test_setup_signing_turns_signing_on_and_only_a_signed_one_turns_it_off(client):
    p = _proc(None)
    addr = client.getsockname()
    try:
        setup = M.MAVLink_setup_signing_message(1, 1, list(KEY), T0)
        p.gcs.take(setup.pack(sender(key=None)), addr)  # as MAVProxy's "signing setup"
        assert all(link.codec.signing_on for link in p.links)
        assert p.offboard.codec.mav.signing.secret_key == KEY
        off = M.MAVLink_setup_signing_message(1, 1, [0] * 32, 0)
        p.gcs.take(off.pack(sender(key=None)), addr)  # unsigned: refused
        assert p.gcs.codec.signing_on and p.gcs.codec.counters["unsigned"] == 1
        p.gcs.take(off.pack(sender()), addr)
        assert not any(link.codec.signing_on for link in p.links)
        p.gcs.take(command().pack(sender(key=None)), addr)  # unsigned is fine again
        assert p.flight.commander.armed
    finally:
        for link in p.links:
            link.close()


def test_a_lockstep_resend_is_signed_anew_and_none_of_its_frames_is_a_replay():
    from qfsitl.mavlink.state_link import StateSample

    n = free_instance()
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind((LOOPBACK, offboard_port(n)))  # the offboard's port
    peer.settimeout(2.0)
    p = VehicleSetup().build_process(VehicleOptions(instance=n, signing_key=KEY),
                                     QuietTelemetry())
    try:
        s = StateSample((1.0, 2.0, 3.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0,) * 3)
        force = (0.0, 0.0, 9.81)
        y = [*s.pos_m, *s.vel_m_s, *s.quat_wxyz, *s.omega_body_rad_s]
        previous, current = (0.0, s, y, force), (0.004, s, y, force)
        p.offboard.send_period(0.004, s, s, force)
        p.offboard.resend(previous, current)  # the answer is late: ask again
        rx = receiver()
        got = [m for _ in range(2) for m in rx.decode(peer.recv(65535))]
        assert [m.get_type() for m in got] == ["ODOMETRY", "HIL_STATE_QUATERNION", "ODOMETRY",
                                               "HIL_STATE_QUATERNION", "ODOMETRY", "ODOMETRY",
                                               "HIL_STATE_QUATERNION", "ODOMETRY"]
        assert rx.error_count() == 0 and rx.counters["signed"] == 8
    finally:
        peer.close()
        for link in p.links:
            link.close()


def test_signing_cannot_start_where_its_six_bytes_would_wrap():
    """A signer adds one to its stamp per frame: started at ``MAX_TIMESTAMP`` its next frame
    would carry 0 (pymavlink packs the low 48 bits), a replay to every peer; the latest
    start leaves a year of ticks."""
    mav = M.MAVLink(None)
    with pytest.raises(ValueError):
        signing.enable(mav.signing, KEY, 1, signing.MAX_TIMESTAMP)
    signing.enable(mav.signing, KEY, 1, signing.MAX_START_TIMESTAMP)
    assert signing.MAX_TIMESTAMP - mav.signing.timestamp == 365 * 24 * 3600 * signing.TICKS_PER_S
