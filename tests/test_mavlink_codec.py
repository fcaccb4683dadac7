"""Codec: MAVLink 2 packing, datagram decoding that never raises, counters."""

from __future__ import annotations

import random

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.codec import COUNTER_NAMES, MavCodec
from tests.fuzzing import mutate

_OUTCOMES = ("decoded", "bad_crc", "malformed", "unknown", "truncated", "empty")


def _outcomes(c: MavCodec) -> int:
    return sum(c.counters[k] for k in _OUTCOMES)


def _hil_state() -> mavlink.MAVLink_message:
    return mavlink.MAVLink_hil_state_quaternion_message(
        42_000_000, [1.0, 0.0, 0.0, 0.0], 0.1, -0.2, 0.3,
        473977420, 85455940, 498000, 100, -200, 300, 0, 374, 1, -2, -1000,
    )  # fmt: skip


def _heartbeat() -> mavlink.MAVLink_message:
    return mavlink.MAVLink_heartbeat_message(2, 12, 129, 393216, 4, 3)


def test_pack_is_mavlink2_with_our_ids_and_sequence() -> None:
    tx = MavCodec(sysid=7, compid=1)
    a, b = tx.pack(_heartbeat()), tx.pack(_heartbeat())
    assert a[0] == 0xFD and b[0] == 0xFD
    assert (a[4], b[4]) == (0, 1)  # seq
    assert (a[5], a[6]) == (7, 1)  # sysid, compid
    rx = MavCodec()
    (m,) = rx.decode(a)
    assert (m.get_srcSystem(), m.get_srcComponent()) == (7, 1)


def test_round_trip_fields() -> None:
    tx, rx = MavCodec(), MavCodec()
    (m,) = rx.decode(tx.pack(_hil_state()))
    assert m.get_type() == "HIL_STATE_QUATERNION"
    assert m.time_usec == 42_000_000 and m.alt == 498000 and m.zacc == -1000
    assert list(m.attitude_quaternion) == [1.0, 0.0, 0.0, 0.0]
    assert rx.counters["decoded"] == 1 and rx.error_count() == 0


def test_several_frames_per_datagram() -> None:
    tx, rx = MavCodec(), MavCodec()
    msgs = rx.decode(tx.pack_many([_heartbeat(), _hil_state(), _heartbeat()]))
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "HIL_STATE_QUATERNION", "HEARTBEAT"]
    assert rx.counters["received"] == 1 and rx.counters["decoded"] == 3


def test_bad_crc_is_counted_and_dropped() -> None:
    tx, rx = MavCodec(), MavCodec()
    frame = bytearray(tx.pack(_hil_state()))
    frame[-1] ^= 0xFF
    assert rx.decode(bytes(frame)) == []
    assert rx.counters["bad_crc"] == 1
    # the parser is not stuck: the next good datagram decodes
    assert len(rx.decode(tx.pack(_heartbeat()))) == 1


def test_truncated_frame_does_not_swallow_the_next_datagram() -> None:
    tx, rx = MavCodec(), MavCodec()
    frame = tx.pack(_hil_state())
    assert rx.decode(frame[:20]) == []
    assert rx.counters["truncated"] == 1
    assert [m.get_type() for m in rx.decode(tx.pack(_heartbeat()))] == ["HEARTBEAT"]


def test_unknown_message_id_is_counted() -> None:
    tx, rx = MavCodec(), MavCodec()
    frame = bytearray(tx.pack(_heartbeat()))
    frame[7], frame[8], frame[9] = 0x34, 0x12, 0x00  # msgid 0x1234, not in common
    assert rx.decode(bytes(frame)) == []
    assert rx.counters["unknown"] == 1


def test_junk_and_empty_datagrams() -> None:
    rx = MavCodec()
    assert rx.decode(b"") == [] and rx.counters["empty"] == 1
    assert rx.decode(b"hello world, not mavlink") == []
    assert rx.counters["malformed"] >= 1
    good = MavCodec().pack(_heartbeat())
    # junk in front of a good frame: the frame is still found
    assert [m.get_type() for m in rx.decode(b"\x00\x11junk" + good)] == ["HEARTBEAT"]


def test_mavlink1_frames_are_decoded_and_counted() -> None:
    tx, rx = MavCodec(), MavCodec()
    frame = _heartbeat().pack(tx.mav, force_mavlink1=True)
    assert frame[0] == 0xFE
    (m,) = rx.decode(frame)
    assert m.get_type() == "HEARTBEAT" and rx.counters["mavlink1"] == 1


def test_fuzz_10000_random_and_mutated_datagrams() -> None:
    rng = random.Random(20240501)
    tx, rx = MavCodec(), MavCodec()
    good = [
        tx.pack(m)
        for m in (
            _heartbeat(),
            _hil_state(),
            mavlink.MAVLink_statustext_message(4, b"fuzz"),
            mavlink.MAVLink_param_value_message(b"SIM_MASS", 0.5, 9, 18, 3),
            mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
            mavlink.MAVLink_hil_actuator_controls_message(1, [0.5] * 16, 0, 0),
        )
    ]
    n = 10_000
    for i in range(n):
        base = rng.choice(good)
        if rng.random() < 0.3:
            base += rng.choice(good)
        before = _outcomes(rx)
        rx.decode(mutate(base, rng) if rng.random() < 0.9 else base)
        assert _outcomes(rx) > before, f"datagram {i} not counted"
    c = rx.counters
    assert c["received"] == n
    assert set(c) == set(COUNTER_NAMES)
    assert c["decoded"] > 0 and c["bad_crc"] > 0 and c["malformed"] > 0 and c["truncated"] > 0
    assert [m.get_type() for m in rx.decode(good[0])] == ["HEARTBEAT"]
