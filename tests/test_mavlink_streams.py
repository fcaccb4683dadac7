"""Message-interval scheduler."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from sim_vehicle.flightstack.streams import DEFAULT_GCS_RATES_HZ, StreamScheduler

HB = mavlink.MAVLINK_MSG_ID_HEARTBEAT
ATT = mavlink.MAVLINK_MSG_ID_ATTITUDE
HOME = mavlink.MAVLINK_MSG_ID_HOME_POSITION
HIL = mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION


def count(s: StreamScheduler, t_end_s: float, dt_s: float = 0.001) -> dict[int, int]:
    n: dict[int, int] = {}
    for k in range(round(t_end_s / dt_s)):
        for mid in s.due(k * dt_s):
            n[mid] = n.get(mid, 0) + 1
    return n


def test_defaults() -> None:
    assert DEFAULT_GCS_RATES_HZ[HB] == 1.0 and DEFAULT_GCS_RATES_HZ[ATT] == 20.0
    assert DEFAULT_GCS_RATES_HZ[mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT] == 10.0
    assert DEFAULT_GCS_RATES_HZ[HOME] == 0.5
    s = StreamScheduler()
    first = s.due(0.0)
    assert first[0] == HB and set(first) == set(DEFAULT_GCS_RATES_HZ)
    assert s.due(0.0) == []


def test_rates_over_ten_seconds() -> None:
    n = count(StreamScheduler(), 10.0)
    assert n[HB] == 10 and n[ATT] == 200 and n[HOME] == 5
    assert n[mavlink.MAVLINK_MSG_ID_GPS_RAW_INT] == 50
    assert HIL not in n


def test_set_interval_semantics() -> None:
    s = StreamScheduler()
    assert s.set_interval(ATT, 100_000) and s.interval_us(ATT) == 100_000
    assert count(s, 10.0)[ATT] == 100
    assert s.set_interval(ATT, -1) and s.interval_s(ATT) is None and s.interval_us(ATT) == -1
    assert ATT not in count(s, 1.0)
    assert s.set_interval(ATT, 0) and s.interval_us(ATT) == 50_000
    assert s.set_interval(HIL, 4000) and s.active()[HIL] == 250.0
    assert not s.set_interval(9999, 1000) and s.interval_us(9999) == 0
    assert not s.set_interval(ATT, -7)
    assert s.set_rate_hz(ATT, 0.0) and s.interval_s(ATT) is None


def test_no_burst_after_a_time_jump() -> None:
    s = StreamScheduler({ATT: 20.0})
    s.due(0.0)
    assert s.due(5.0) == [ATT]
    assert s.due(5.01) == []
    assert s.due(5.05) == [ATT]
