"""Test-only fuzz: randomly damaged copies of MAVLink datagrams (``mutate``); well-formed
frames of every message of the common dialect with any field values (``payloads``, a
Hypothesis strategy, and ``frame``); the seeded datagram plan of the process-level fuzz
(``fuzz_plan``: junk, damaged and unknown frames, bad commands, harmless requests)."""

from __future__ import annotations

import functools
import math
import random
import struct
from collections.abc import Iterator

from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink import ports
from qfsitl.mavlink.codec import MavCodec
from qfsitl.mavlink.ids import GCS_SYSID

#: the ports the process-level fuzz sends to, by name, each a function of the instance: the
#: vehicle's offboard and ground-station links, the offboard's own
TARGETS = {"offboard": ports.vehicle_offboard_port, "gcs": ports.vehicle_gcs_port,
           "companion": ports.offboard_port}


def target_ports(instance: int) -> dict[str, int]:
    """The fuzzed UDP ports of SITL ``instance``, by name (see ``TARGETS``)."""
    return {name: port(instance) for name, port in TARGETS.items()}


def mutate(datagram: bytes, rng: random.Random) -> bytes:
    """A randomly damaged copy of a datagram (bit flips, truncation, junk, splices).

    Used by the fuzz tests; deterministic for a seeded ``rng``.
    """
    b = bytearray(datagram)
    kind = rng.randrange(6)
    if kind == 0 and b:
        for _ in range(rng.randint(1, 4)):
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
    elif kind == 1 and b:
        del b[rng.randrange(len(b)) :]
    elif kind == 2:
        b[0:0] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 8)))
    elif kind == 3:
        b += bytes(rng.randrange(256) for _ in range(rng.randint(1, 40)))
    elif kind == 4 and len(b) > 3:
        b[1] = rng.randrange(256)  # payload length
    else:
        b = bytearray(rng.randrange(256) for _ in range(rng.randint(0, 300)))
    return bytes(b)

# --- well-formed frames of every message of the common dialect (Hypothesis) --------------------


#: struct format of each MAVLink field type
TYPE_FORMATS = {"uint8_t": "B", "int8_t": "b", "uint16_t": "H", "int16_t": "h",
                "uint32_t": "I", "int32_t": "i", "uint64_t": "Q", "int64_t": "q",
                "float": "f", "double": "d", "char": "c", "uint8_t_mavlink_version": "B"}
#: every message class of the common dialect, by id
MESSAGE_CLASSES = dict(sorted(mavlink.mavlink_map.items()))
FLOAT32_MAX = 3.4028234663852886e38
SPECIAL_FLOATS = (math.nan, math.inf, -math.inf, 0.0, -0.0, 1.0, -1.0, 0.5, 2.0, 21196.0,
                  1e-45, FLOAT32_MAX, -FLOAT32_MAX, 1e9, 4e9, 2.0**31, 2.0**32, 2.0**63)
#: message ids and commands the vehicle handles, to reach its handlers often
COMMANDS = sorted(v for k, v in vars(mavlink).items()
                  if k.startswith("MAV_CMD_") and isinstance(v, int))
PARAM_NAMES = (b"COM_OF_LOSS_T", b"SIM_MASS", b"SIM_OMEGA_MAX", b"SIM_IXX", b"MAV_SYS_ID",
               b"", b"\xff\xfe", b"A" * 16, b"SIM_MASS\x00junk")


def _int_range(fmt: str) -> tuple[int, int]:
    bits = struct.calcsize(fmt) * 8
    return (0, (1 << bits) - 1) if fmt.isupper() else (-(1 << (bits - 1)), (1 << (bits - 1)) - 1)


@functools.cache
def _scalar(fmt: str, name: str, enum: str | None) -> st.SearchStrategy:
    """Values of one field element: extremes, specials and, for enums and ids, the values a
    handler acts on (and others)."""
    if fmt in "fd":
        wide = st.floats(width=32) if fmt == "f" else st.floats()
        return st.one_of(st.sampled_from(SPECIAL_FLOATS), wide).map(
            lambda v: struct.pack("<" + fmt, _float32(v) if fmt == "f" else v))
    lo, hi = _int_range(fmt)
    edges = [lo, hi, 0, 1, 2, -1 if lo < 0 else 255 & hi, hi // 2 + 1]
    if name == "command":
        edges += COMMANDS
    elif name in ("target_system", "target_component"):
        edges += [0, 1, 255, 190, 191]
    elif name == "message_id" or name.startswith("param"):
        edges += list(MESSAGE_CLASSES)[:40]
    if enum and enum in mavlink.enums:
        edges += [v for v in mavlink.enums[enum] if lo <= v <= hi]
    return st.one_of(st.sampled_from(sorted(set(edges))), st.integers(lo, hi)).map(
        struct.Struct("<" + fmt).pack)


def _float32(value: float) -> float:
    """A double as float32 packs it: too large for float32 becomes ±inf."""
    if math.isfinite(value) and abs(value) > FLOAT32_MAX:
        return math.copysign(math.inf, value)
    return value


def _field(cls: type, j: int, name: str) -> st.SearchStrategy:
    """The bytes of one field (wire order index ``j``)."""
    fmt = TYPE_FORMATS[cls.fieldtypes[cls.fieldnames.index(name)]]
    n = max(cls.array_lengths[j], 1)  # array_lengths: in wire order
    if fmt == "c":
        return st.one_of(st.sampled_from(PARAM_NAMES), st.binary(max_size=n)).map(
            lambda b: b[:n].ljust(n, b"\x00"))
    elem = _scalar(fmt, name, cls.fieldenums_by_name.get(name))
    if n == 1:
        return elem
    return st.one_of(st.lists(elem, min_size=n, max_size=n).map(b"".join),
                     st.binary(min_size=n * struct.calcsize(fmt),
                               max_size=n * struct.calcsize(fmt)))


@functools.cache
def payloads(cls: type) -> st.SearchStrategy:
    """Payloads of ``cls`` in wire order: every field drawn (NaN, ±inf, huge, negative,
    out-of-enum, wrong target ids, strings of any length, any bytes), then cut to any length
    (MAVLink 2 drops trailing zeros, the receiver pads them back)."""
    fields = st.tuples(*[_field(cls, j, name) for j, name in enumerate(cls.ordered_fieldnames)])
    whole = fields.map(b"".join)
    return whole.flatmap(lambda b: st.one_of(st.just(b), st.integers(0, len(b)).map(
        lambda cut: b[:cut])))


def frame(msg_id: int, payload: bytes, sysid: int, compid: int, seq: int = 0,
          mavlink1: bool = False) -> bytes:
    """A MAVLink frame with a valid CRC (the message's crc_extra) around ``payload``."""
    cls = MESSAGE_CLASSES[msg_id]
    if mavlink1:
        header = struct.pack("<BBBBBB", 0xFE, len(payload), seq, sysid, compid, msg_id)
    else:
        header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq, sysid, compid,
                             msg_id & 0xFFFF, msg_id >> 16)
    crc = mavlink.x25crc(header[1:] + payload)
    crc.accumulate(bytes([cls.crc_extra]))
    return header + payload + struct.pack("<H", crc.crc)


# --- seeded datagrams for the process-level fuzz (tests/test_sitl_fuzz.py, bench/fuzz.py) ------

M = mavlink
FUZZ_SYSID = 66

BAD_CONTROLS = (math.nan, math.inf, -math.inf, 1.5, -0.5, 1e30, -1e-2, 1.01, 3e38)
BAD_QUATERNIONS = ([math.nan] * 4, [math.nan, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0],
                   [2.0, 0.0, 0.0, 0.0], [math.inf, 0.0, 0.0, 0.0], [1.0, math.nan, 0.0, 0.0])


def _harmless(codec: MavCodec, rng: random.Random) -> bytes:
    """A valid frame the vehicle answers or ignores without changing what it does."""
    k = rng.randrange(7)
    if k == 0:
        msg = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    elif k == 1:  # unknown command -> COMMAND_ACK UNSUPPORTED
        msg = M.MAVLink_command_long_message(1, 1, 31999, 0, 1, 2, 3, 4, 5, 6, 7)
    elif k == 2:  # arming, but of another system: not for us
        msg = M.MAVLink_command_long_message(42, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0,
                                             0, 0, 0, 0, 0)
    elif k == 3:  # no such parameter: no answer
        msg = M.MAVLink_param_request_read_message(1, 1, b"NO_SUCH_PARAM", -1)
    elif k == 4:  # -> MISSION_COUNT 0
        msg = M.MAVLink_mission_request_list_message(1, 1, rng.randrange(3))
    elif k == 5:  # a message the vehicle does not handle
        msg = M.MAVLink_system_time_message(rng.randrange(1 << 50), rng.randrange(1 << 31))
    else:  # a message id it cannot build -> COMMAND_ACK DENIED
        msg = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 60000, 0, 0,
                                             0, 0, 0, 0)
    return codec.pack(msg)


def _bad_command(codec: MavCodec, rng: random.Random) -> bytes:
    """A valid frame of a command the vehicle must refuse (time stamps look right)."""
    t_us = rng.randrange(0, 70_000_000, 4000)  # a period of the flight
    if rng.random() < 0.5:
        controls = [rng.random() for _ in range(16)]
        for i in rng.sample(range(4), rng.randint(1, 4)):
            controls[i] = rng.choice(BAD_CONTROLS)
        msg = M.MAVLink_hil_actuator_controls_message(t_us, controls, M.MAV_MODE_FLAG_SAFETY_ARMED,
                                                      0)
        if rng.random() < 0.25:  # MAVLink 1 frames are decoded too
            buf = msg.pack(codec.mav, force_mavlink1=True)
            codec.mav.seq = (codec.mav.seq + 1) & 0xFF
            return buf
        return codec.pack(msg)
    q, rates, thrust, mask = [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0], 0.5, 0
    k = rng.randrange(4)
    if k <= 1:
        q = list(rng.choice(BAD_QUATERNIONS))
    elif k == 2:
        thrust = rng.choice((math.nan, 1.5, -0.1, math.inf))
    else:
        rates[rng.randrange(3)] = rng.choice((math.nan, math.inf, 100.0))
    msg = M.MAVLink_set_attitude_target_message(t_us // 1000, rng.choice((0, 1)), 1, mask, q,
                                                *rates, thrust)
    return codec.pack(msg)


def _unknown_id(rng: random.Random) -> bytes:
    """A well-formed MAVLink 2 frame of a message id the common dialect does not have."""
    while (msgid := rng.randrange(1 << 24)) in M.mavlink_map:
        pass
    payload = bytes(rng.randrange(256) for _ in range(rng.randint(1, 60)))
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, rng.randrange(256),
                         FUZZ_SYSID, 1, msgid & 0xFFFF, msgid >> 16)
    crc = M.x25crc(header[1:] + payload)
    crc.accumulate(bytes([rng.randrange(256)]))  # unknown crc_extra
    return header + payload + struct.pack("<H", crc.crc)


def _flip_bits(frame: bytes, rng: random.Random) -> bytes:
    """1-3 flipped bits: the CRC-16 of MAVLink detects every such error."""
    b = bytearray(frame)
    for i in rng.sample(range(len(b) * 8), rng.randint(1, 3)):
        b[i // 8] ^= 1 << (i % 8)
    return bytes(b)


def _datagram(codec: MavCodec, rng: random.Random) -> bytes:
    k = rng.randrange(9)
    frame = (_harmless if rng.random() < 0.5 else _bad_command)(codec, rng)
    if k == 0:
        return rng.randbytes(rng.randint(0, 300))
    if k == 1:
        return _flip_bits(frame, rng)
    if k == 2:
        return frame[:rng.randrange(len(frame))]
    if k == 3:
        return _unknown_id(rng)
    if k in (4, 5):
        return _bad_command(codec, rng)
    if k == 6:
        return mutate(frame, rng)
    if k == 7:
        return _harmless(codec, rng)
    pieces = [rng.choice((_harmless, _bad_command))(codec, rng) for _ in range(rng.randint(1, 3))]
    pieces.insert(rng.randrange(len(pieces) + 1), rng.choice(
        (_unknown_id(rng), rng.randbytes(rng.randint(1, 20)), frame[:rng.randrange(len(frame))])))
    return b"".join(pieces)


def fuzz_plan(seed: int, n: int, ports: tuple[str, ...] = ("offboard", "gcs")
              ) -> Iterator[tuple[str, str, bytes]]:
    """(port, sender "A"/"B", datagram), n of them, deterministic. B sends only what does
    not decode to the "gcs" port (it must never be answered); A sends everything else."""
    rng = random.Random(seed)
    codec = MavCodec(FUZZ_SYSID, 1)
    check = MavCodec(GCS_SYSID)
    for _ in range(n):
        data = _datagram(codec, rng)
        port = rng.choice(ports)
        sender = "B" if port == "gcs" and not check.decode(data) else "A"
        yield port, sender, data
