"""The lean lockstep codec against pymavlink, both ways: byte-identical frames (header,
zero-truncation, CRC extra, sequence, signing) and the same fields decoded."""

from __future__ import annotations

import math
import random

import pytest
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink import lean
from qfsitl.mavlink.codec import MavCodec

KEY = bytes(range(32))


def random_message(layout: lean.Layout, rng: random.Random) -> mavlink.MAVLink_message:
    """A message of ``layout`` with random field values of the right types (arrays too),
    some fields zero so that truncation matters."""
    values = []
    fmt = layout.struct.format.lstrip("<")
    kinds = []
    i = 0
    while i < len(fmt):  # expand "4f" etc. into one kind per wire value
        j = i
        while fmt[j].isdigit():
            j += 1
        count = int(fmt[i:j]) if j > i else 1
        kinds += [fmt[j]] * count
        i = j + 1
    limits = {"B": (0, 255), "b": (-128, 127), "H": (0, 65535), "h": (-32768, 32767),
              "I": (0, 2**32 - 1), "i": (-(2**31), 2**31 - 1), "Q": (0, 2**64 - 1)}
    for k in kinds:
        if rng.random() < 0.3:
            values.append(0.0 if k in "fd" else 0)
        elif k in "fd":
            values.append(rng.choice([rng.uniform(-1e3, 1e3), math.nan, math.inf, -0.0]))
        else:
            values.append(rng.randint(*limits[k]))
    raw = layout.struct.pack(*values)
    msg = layout.cls.__new__(layout.cls)
    mavlink.MAVLink_message.__init__(msg, layout.msgid, layout.name)
    for name, value in layout.fields(layout.struct.unpack(raw)).items():
        setattr(msg, name, value)
    return msg, values


def link(sign: bool) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=7, srcComponent=42)
    if sign:
        mav.signing.secret_key = KEY
        mav.signing.link_id = 3
        mav.signing.timestamp = 123456789
        mav.signing.sign_outgoing = True
    return mav


@pytest.mark.parametrize("sign", [False, True])
@pytest.mark.parametrize("layout", list(lean.LAYOUTS.values()), ids=lambda lay: lay.name)
def test_pack_is_byte_identical_to_pymavlink(layout, sign):
    rng = random.Random(layout.msgid)
    ours, theirs = link(sign), link(sign)
    ours.seq = theirs.seq = 250  # the sequence wraps inside the loop
    for _ in range(50):
        msg, values = random_message(layout, rng)
        expected = msg.pack(theirs)
        theirs.seq = (theirs.seq + 1) & 0xFF
        assert lean.pack(ours, layout, *values) == expected
        assert ours.seq == theirs.seq
        assert ours.signing.timestamp == theirs.signing.timestamp


@pytest.mark.parametrize("lazy", [False, True], ids=["eager", "lazy"])
@pytest.mark.parametrize("layout", list(lean.LAYOUTS.values()), ids=lambda lay: lay.name)
def test_parse_gives_pymavlink_fields(layout, lazy):
    """Every field as pymavlink decodes it; a lazy id (``parse_frames``' ``lazy``) comes
    unpacked when its first field is read, with the same values."""
    rng = random.Random(1000 + layout.msgid)
    sender = link(False)
    frames = []
    for _ in range(30):
        msg, _ = random_message(layout, rng)
        frames.append(msg.pack(sender))
        sender.seq = (sender.seq + 1) & 0xFF
    datagram = b"".join(frames)
    reference = mavlink.MAVLink(None)
    theirs = reference.parse_buffer(datagram)
    ours = lean.parse_frames(datagram, lambda chunk: pytest.fail("fallback used"),
                             lazy=frozenset({layout.msgid}) if lazy else frozenset())
    assert len(ours) == len(theirs) == 30
    for a, b in zip(ours, theirs, strict=True):
        assert isinstance(a, lean.LeanMessage)
        assert isinstance(a, lean.LazyLeanMessage) == lazy
        assert ("_payload" in vars(a)) == lazy  # not unpacked until a field is read
        assert a.get_type() == b.get_type() and a.get_msgId() == b.get_msgId()
        assert (a.get_srcSystem(), a.get_srcComponent(), a.get_seq()) == (
            b.get_srcSystem(), b.get_srcComponent(), b.get_seq())
        for name in layout.wire_fields:
            va, vb = getattr(a, name), getattr(b, name)
            assert repr(va) == repr(vb), name  # NaN == NaN by repr; -0.0 kept


def test_other_frames_go_to_the_fallback_in_order():
    sender = link(False)
    hb = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(sender)
    act = mavlink.MAVLink_hil_actuator_controls_message(5, [0.5] * 16, 128, 0).pack(sender)
    seen = []

    def fallback(chunk: bytes) -> list:
        seen.append(chunk)
        return mavlink.MAVLink(None).parse_buffer(chunk) or []

    out = lean.parse_frames(hb + act + hb, fallback)
    assert [m.get_type() for m in out] == ["HEARTBEAT", "HIL_ACTUATOR_CONTROLS", "HEARTBEAT"]
    assert seen == [hb, hb] and isinstance(out[1], lean.LeanMessage)


def test_codec_counts_bad_crc_truncated_and_signed_frames_like_pymavlink():
    sender = link(False)
    good = mavlink.MAVLink_hil_actuator_controls_message(5, [0.25] * 16, 128, 0).pack(sender)
    bad = bytearray(good)
    bad[12] ^= 0xFF  # payload byte: CRC no longer matches
    codec = MavCodec()
    assert codec.decode(bytes(bad)) == []
    assert codec.counters["bad_crc"] == 1
    assert codec.decode(good[:-3]) == [] and codec.counters["truncated"] == 1
    assert len(codec.decode(good + good)) == 2 and codec.counters["decoded"] == 2
    signed = mavlink.MAVLink_hil_actuator_controls_message(5, [0.25] * 16, 128, 0).pack(link(True))
    out = codec.decode(signed)  # pymavlink decides: no key here, accepted as pymavlink does
    assert len(out) == 1 and not isinstance(out[0], lean.LeanMessage)


def test_a_receiver_that_checks_signatures_refuses_unsigned_lean_ids():
    from qfsitl.mavlink.signing import SigningStreams

    codec = MavCodec()
    codec.enable_signing(KEY, 0, SigningStreams(), timestamp=0)
    msg = mavlink.MAVLink_hil_actuator_controls_message(5, [0.25] * 16, 128, 0)
    assert codec.decode(msg.pack(link(False))) == []
    assert codec.counters["unsigned"] == 1
    signed = msg.pack(link(True))
    out = codec.decode(signed)
    assert [m.get_type() for m in out] == ["HIL_ACTUATOR_CONTROLS"]
    assert isinstance(out[0], lean.LeanMessage)  # a verified signed frame stays lean
    assert out[0].controls == mavlink.MAVLink(None).parse_buffer(signed)[0].controls


def test_state_link_encoders_equal_pymavlink_messages():
    from qfsitl.mavlink import frames
    from qfsitl.mavlink.gcs_messages import (
        empty_hil_state_quaternion,
        fill_hil_state_quaternion,
    )
    from qfsitl.mavlink.state_link import (
        ActuatorEncoder,
        AttitudeTargetEncoder,
        StateEncoder,
        StateSample,
    )

    s = StateSample((1.0, -2.0, 3.0), (0.1, 0.2, -0.3), (0.9, 0.1, -0.2, 0.3),
                    (0.01, -0.02, 0.5))
    ours, theirs = link(True), link(True)
    enc = StateEncoder(ours)
    ned = mavlink.MAV_FRAME_LOCAL_NED
    cov = [math.nan] + [0.0] * 20

    def odometry(est: int) -> bytes:
        m = mavlink.MAVLink_odometry_message(
            1_234_000, ned, ned, *frames.pos_nwu_to_ned(s.pos_m),
            list(frames.quat_nwu_flu_to_ned_frd(s.quat_wxyz)),
            *frames.vel_nwu_to_ned(s.vel_m_s), *frames.rates_flu_to_frd(s.omega_body_rad_s),
            cov, cov, 0, est, 100)
        out = m.pack(theirs)
        theirs.seq = (theirs.seq + 1) & 0xFF
        return out

    assert enc.encode_estimate(1.234, s) == odometry(mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT)
    h = empty_hil_state_quaternion()
    fill_hil_state_quaternion(h, 1_234_000, s.pos_m, s.vel_m_s, s.quat_wxyz,
                              s.omega_body_rad_s, (0.0, 0.0, 9.8), frames.DEFAULT_HOME)
    hil = h.pack(theirs)
    theirs.seq = (theirs.seq + 1) & 0xFF
    assert enc.encode_truth(1.234, s, (0.0, 0.0, 9.8)) == hil + odometry(
        mavlink.MAV_ESTIMATOR_TYPE_MOCAP)

    act = ActuatorEncoder(ours, 200.0).encode(1_234_000, (100.0, 50.0, 0.0, 200.0), True)
    ref = mavlink.MAVLink_hil_actuator_controls_message(
        1_234_000, [0.5, 0.25, 0.0, 1.0] + [0.0] * 12, mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 0)
    assert act == ref.pack(theirs)
    theirs.seq = (theirs.seq + 1) & 0xFF
    att = AttitudeTargetEncoder(ours, 10.0, 3, 1).encode(1_234_567, s.quat_wxyz, 5.0)
    mask = (mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
            | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
            | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
    ref = mavlink.MAVLink_set_attitude_target_message(
        1234, 3, 1, mask, list(frames.quat_nwu_flu_to_ned_frd(s.quat_wxyz)), 0.0, 0.0, 0.0, 0.5)
    assert att == ref.pack(theirs)


def test_the_truths_hil_state_quaternion_is_pymavlinks_pack_of_the_filled_message():
    """The lockstep packs HIL_STATE_QUATERNION from its wire values; byte for byte what
    pymavlink packs from a message filled by ``fill_hil_state_quaternion`` (random states,
    the int16 fields saturated too)."""
    from qfsitl.mavlink.frames import DEFAULT_HOME
    from qfsitl.mavlink.gcs_messages import (
        empty_hil_state_quaternion,
        fill_hil_state_quaternion,
        hil_state_quaternion_values,
    )

    rng = random.Random(3)
    for _ in range(500):
        pos = tuple(rng.uniform(-500.0, 500.0) for _ in range(3))
        vel = tuple(rng.uniform(-400.0, 400.0) for _ in range(3))  # beyond ±327 m/s: saturated
        q = [rng.gauss(0.0, 1.0) for _ in range(4)]
        n = math.sqrt(sum(c * c for c in q))
        quat = tuple(c / n for c in q)
        omega = tuple(rng.uniform(-10.0, 10.0) for _ in range(3))
        force = tuple(rng.uniform(-400.0, 400.0) for _ in range(3))
        t_us = rng.randrange(0, 2**40)
        msg = empty_hil_state_quaternion()
        fill_hil_state_quaternion(msg, t_us, pos, vel, quat, omega, force, DEFAULT_HOME)
        theirs = msg.pack(mavlink.MAVLink(None, 1, 1))
        ours = lean.pack(mavlink.MAVLink(None, 1, 1), lean.HIL_STATE_QUATERNION,
                         *hil_state_quaternion_values(t_us, pos, vel, quat, omega, force,
                                                      DEFAULT_HOME))
        assert ours == theirs


@pytest.mark.parametrize("layout", list(lean.LAYOUTS.values()), ids=lambda lay: lay.name)
def test_a_whole_frame_reads_as_parse_frames_decodes_it(layout):
    """``whole_frame_values`` (the lockstep datagram's fast read) gives the wire values that
    ``parse_frames`` decodes for every whole unsigned frame, and None for everything it does
    not take: a truncated payload, a signature, a bad CRC, two frames, another id, a cut."""
    rng = random.Random(2000 + layout.msgid)
    sender, signer = link(False), link(True)
    taken = 0
    for _ in range(60):
        msg, values = random_message(layout, rng)
        frame = msg.pack(sender)
        sender.seq = (sender.seq + 1) & 0xFF
        got = lean.whole_frame_values(layout, frame)
        if frame[1] < layout.size:  # MAVLink 2 truncated the trailing zeros: not whole
            assert got is None
            continue
        taken += 1
        decoded = lean.parse_frames(frame, lambda chunk: pytest.fail("fallback used"))[0]
        assert repr(list(got)) == repr(lean.message_values(layout, decoded))
        assert repr(list(got)) == repr(list(layout.struct.unpack(layout.struct.pack(*values))))
        bad = bytearray(frame)
        bad[-1] ^= 0x01
        assert lean.whole_frame_values(layout, bytes(bad)) is None  # CRC
        bad = bytearray(frame)
        bad[lean.HEADER_LEN + 3] ^= 0x10
        assert lean.whole_frame_values(layout, bytes(bad)) is None  # payload changed
        assert lean.whole_frame_values(layout, frame + frame) is None
        assert lean.whole_frame_values(layout, frame[:-1]) is None
        assert lean.whole_frame_values(layout, msg.pack(signer)) is None
        signer.seq = (signer.seq + 1) & 0xFF
        others = [lay for lay in lean.LAYOUTS.values() if lay is not layout]
        assert all(lean.whole_frame_values(other, frame) is None for other in others)
    assert taken >= 20  # the random messages did give whole frames to read


def test_codec_reads_a_whole_frame_counted_and_never_past_a_signature_check():
    from qfsitl.mavlink.signing import SigningStreams

    msg = mavlink.MAVLink_hil_actuator_controls_message(5, [0.25] * 16, 128, 0)
    frame = msg.pack(link(False))
    codec = MavCodec()
    values = codec.decode_whole(lean.HIL_ACTUATOR_CONTROLS, frame)
    assert values is not None and values[0] == 5
    general = MavCodec()
    general.decode(frame)
    assert codec.counters == general.counters  # counted as decode counts it
    assert codec.decode_whole(lean.ODOMETRY, frame) is None  # another id: decode decides
    checking = MavCodec()
    checking.enable_signing(KEY, 0, SigningStreams(), timestamp=0)
    assert checking.decode_whole(lean.HIL_ACTUATOR_CONTROLS, frame) is None
    assert checking.decode_whole(lean.HIL_ACTUATOR_CONTROLS, msg.pack(link(True))) is None


def _truths(rng: random.Random) -> list[tuple[str, bytes]]:
    """Truth-shaped datagrams (HIL_STATE_QUATERNION then ODOMETRY) and their damaged kin,
    each with what it is."""
    sender, signer = link(False), link(True)
    other = mavlink.MAVLink(None, srcSystem=8, srcComponent=42)
    hil, _ = random_message(lean.HIL_STATE_QUATERNION, rng)
    odo, _ = random_message(lean.ODOMETRY, rng)
    odo.estimator_type = rng.choice((mavlink.MAV_ESTIMATOR_TYPE_MOCAP, 0))
    a, b = hil.pack(sender), odo.pack(sender)
    good = a + b
    flipped = bytearray(good)
    flipped[rng.randrange(len(good))] ^= 1 << rng.randrange(8)
    return [("whole", good), ("bit flipped", bytes(flipped)),
            ("cut", good[:rng.randrange(len(good))]), ("a byte more", good + b"\0"),
            ("reordered", b + a), ("one frame", a), ("three frames", good + b),
            ("signed", hil.pack(signer) + odo.pack(signer)), ("half signed", a + odo.pack(signer)),
            ("two senders", a + odo.pack(other)), ("the ODOMETRY twice", b + b)]


def _periods(rng: random.Random) -> list[tuple[str, bytes]]:
    """Period-shaped datagrams (an estimate's ODOMETRY, then ``_truths``' frames, the
    estimate from the truths' first sender), each with what it is."""
    est, _ = random_message(lean.ODOMETRY, rng)
    est.estimator_type = mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT
    first = est.pack(link(False))
    return [(kind, first + data) for kind, data in _truths(rng)]


def test_whole_frames_read_as_decode_reads_and_counts_them():
    """``MavCodec.decode_whole_frames`` (the period's datagram read without message objects)
    on the same bytes as ``decode``: exactly the three whole unsigned frames from one sender,
    in order, good CRCs, give the ODOMETRYs' values ``decode`` gives, counted as ``decode``
    counts them; everything else (damaged, cut, reordered, signed, a MAVLink 2 payload
    truncated of its trailing zeros, another sender) None and nothing counted, so that
    ``decode`` decides; and always None on a link that checks signatures."""
    from qfsitl.mavlink.signing import SigningStreams
    from qfsitl.mavlink.state_link import PERIOD_ESTIMATE, PERIOD_FRAMES, PERIOD_TRUTH

    rng = random.Random(17)
    taken: dict[str, int] = {}
    both = (PERIOD_ESTIMATE, PERIOD_TRUTH)
    for _ in range(200):
        for kind, data in _periods(rng):
            fast, general = MavCodec(), MavCodec()
            got = fast.decode_whole_frames(PERIOD_FRAMES, data, both)
            msgs = general.decode(data)
            if got is None:
                assert fast.counters == MavCodec().counters, kind  # untouched
                continue
            taken[kind] = taken.get(kind, 0) + 1
            assert fast.counters == general.counters, kind
            assert [m.get_type() for m in msgs] == ["ODOMETRY", "HIL_STATE_QUATERNION",
                                                    "ODOMETRY"]
            assert len({(m.get_srcSystem(), m.get_srcComponent()) for m in msgs}) == 1
            assert repr([list(v) for v in got]) == repr(
                [lean.message_values(lean.ODOMETRY, m) for m in (msgs[0], msgs[2])])
            checking = MavCodec()
            checking.enable_signing(KEY, 0, SigningStreams(), timestamp=0)
            assert checking.decode_whole_frames(PERIOD_FRAMES, data, both) is None
    assert set(taken) == {"whole"}  # ... and nothing else
    assert 50 < taken["whole"] < 200  # some whole ones truncated trailing zeros: decode's


def test_the_period_datagram_is_whole_frames():
    """The period's datagram as the vehicle packs it (``StateEncoder.encode_period``) is what
    ``PERIOD_FRAMES`` reads: its ODOMETRYs' values, the frames' lengths and order."""
    from qfsitl.mavlink.state_link import (
        AUTOPILOT,
        MOCAP,
        PERIOD_ESTIMATE,
        PERIOD_FRAMES,
        PERIOD_TRUTH,
        StateEncoder,
        StateSample,
    )

    s = StateSample((0.1, 0.2, 1.0), (0.01, 0.02, 0.03), (1.0, 0.0, 0.0, 0.0), (0.1, 0.0, 0.0))
    data = StateEncoder(link(False)).encode_period(2.5, s, s, (0.0, 0.0, 9.81))
    got = PERIOD_FRAMES.values(data, (PERIOD_ESTIMATE, PERIOD_TRUTH))
    assert got is not None
    t, kind = lean.ODOMETRY.index["time_usec"], lean.ODOMETRY.index["estimator_type"]
    assert [(v[t], v[kind]) for v in got] == [(2_500_000, AUTOPILOT), (2_500_000, MOCAP)]
    assert PERIOD_FRAMES.length == len(data)


def test_odometry_read_from_values_equals_the_message_read():
    """The offboard's fast read of an ODOMETRY equals its read of the decoded message:
    stamp, estimator type, the usable check and the paper-frame state, NaN and all."""
    from qfsitl.mavlink.state_link import odometry_of, odometry_of_values

    rng = random.Random(7)
    sender = link(False)
    layout = lean.ODOMETRY
    usable = unusable = 0
    for _ in range(300):
        msg, _ = random_message(layout, rng)
        if rng.random() < 0.5:  # finite, a unit quaternion: usable
            msg.q = [0.5, -0.5, 0.5, 0.5]
            for name in ("x", "y", "z", "vx", "vy", "vz", "rollspeed", "pitchspeed",
                         "yawspeed"):
                setattr(msg, name, rng.uniform(-50.0, 50.0))
        frame = msg.pack(sender)
        sender.seq = (sender.seq + 1) & 0xFF
        decoded = lean.parse_frames(frame, lambda chunk: [])
        if not decoded:
            continue
        a = odometry_of(decoded[0])
        b = odometry_of_values(lean.message_values(layout, decoded[0]),
                               frame[lean.SRC_SYSTEM_AT])
        assert b.get_srcSystem() == decoded[0].get_srcSystem() == 7
        assert repr(a) == repr(b)
        usable += a.usable
        unusable += not a.usable
    assert usable > 10 and unusable > 10  # both kinds were read


@pytest.mark.parametrize("sign", [False, True])
def test_a_fixed_tail_frame_is_packs_frame(sign):
    """``FixedTail.pack`` (the per-period frames: the estimate's and the truth's ODOMETRY,
    the armed HIL_ACTUATOR_CONTROLS) gives ``pack``'s bytes, sequence and signing state."""
    from qfsitl.mavlink.state_link import _ODOMETRY_TAILS, ARMED_ACTUATOR_TAIL

    rng = random.Random(11)
    for fixed in (*_ODOMETRY_TAILS.values(), ARMED_ACTUATOR_TAIL):
        ours, theirs = link(sign), link(sign)
        ours.seq = theirs.seq = 254  # the sequence wraps inside the loop
        n_head = len(fixed.layout.value_codes) - len(fixed.tail)
        for i in range(20):
            _, values = random_message(fixed.layout, rng)
            head = values[:n_head]
            if i % 5 == 0:
                ours.srcSystem = theirs.srcSystem = rng.randint(1, 254)  # a reboot's new id
            assert fixed.pack(ours, *head) == lean.pack(theirs, fixed.layout, *head,
                                                         *fixed.tail)
            assert ours.seq == theirs.seq
            assert ours.signing.timestamp == theirs.signing.timestamp


def test_a_fixed_tail_ending_in_zero_is_refused():
    with pytest.raises(ValueError, match="truncated"):
        lean.FixedTail(lean.HIL_ACTUATOR_CONTROLS, (0.0,) * 12 + (0,))
