"""Compiled pieces of :mod:`qfsitl.mavlink.lean`'s frames, for a compiled lockstep period.

A process that runs its whole period in one compiled call (``sim_vehicle.lockstep_period``)
reads its answer's datagram and packs its next frame without Python: this module gives it
the frame's bytes, layouts and all still :mod:`qfsitl.mavlink.lean`'s (derived there from
pymavlink's classes, written down nowhere else):

- :class:`FrameSpec`: per layout, where each wire value sits in the payload [bytes] (from
  the layout's struct codes), its id, payload size, whole-frame length and CRC extra;
- :func:`whole_frame`: ``lean.whole_frame_values``' test (one whole unsigned MAVLink 2 frame
  of the layout, payload not truncated, CRC good), compiled; :func:`whole_frame_at` the same
  test of one frame among others (``lean.WholeFrames``');
- :func:`get_u64`, :func:`get_f32`: a wire value (little-endian, as ``struct`` reads
  ``<Q`` and ``<f``; a float32 widened to float64 exactly);
- :func:`put_u64`, :func:`put_f32`: a wire value written; ``put_f32`` refuses (False) a
  finite value too large for a float32, where ``struct.pack`` raises ``OverflowError``;
  NaN and ±inf are written as ``struct`` writes them (IEEE conversion, round to nearest);
- :func:`put_int`: an integer wire value (``<b h i B H I``) written;
- :func:`seal`: a frame's sequence number, sender's ids and CRC-16/MCRF4XX (with the CRC
  extra) written into a ``lean.FixedTail`` template, as ``FixedTail.pack`` does;
- :func:`frame_at`: a whole frame around a payload written in place, truncated as
  ``lean.frame`` truncates it.

Signing is not here: a link that signs keeps the Python path. ``tests/test_lean_jit.py``
checks these against ``lean``/pymavlink frame by frame.
"""

from __future__ import annotations

import math
import struct
from typing import NamedTuple

import numpy as np

from qfsitl.math.jit import kernel
from qfsitl.mavlink import lean

MAGIC_V2 = lean.MAGIC_V2
HEADER_LEN = lean.HEADER_LEN
SEQ_AT, SRC_SYSTEM_AT, SRC_COMPONENT_AT = lean.SEQ_AT, lean.SRC_SYSTEM_AT, lean.SRC_COMPONENT_AT


class FrameSpec(NamedTuple):
    """A layout's frame as compiled code reads and writes it (all from ``lean.Layout``)."""

    msgid: int
    size: int  # payload bytes, not truncated
    frame_len: int  # header + payload + CRC, unsigned
    crc_extra: int
    offsets: dict[str, int]  # wire field -> its first byte in the payload
    value_offsets: tuple[int, ...]  # each wire value (arrays expanded) -> its first byte
    value_codes: tuple[str, ...]  # each wire value's struct code

    @classmethod
    def of(cls, layout: lean.Layout) -> FrameSpec:
        """The spec of ``layout`` (offsets: ``struct.calcsize`` of the codes before)."""
        codes = layout.value_codes
        starts = tuple(struct.calcsize("<" + "".join(codes[:i])) for i in range(len(codes)))
        offsets = {name: starts[i] for name, i in layout.index.items()}
        return cls(layout.msgid, layout.size, layout.frame_len, layout.crc_extra, offsets,
                   starts, codes)


@kernel
def crc_x25(buf, start, end, extra):  # noqa: ANN001, ANN201 - numba kernel
    """CRC-16/MCRF4XX (MAVLink's X.25; initial 0xFFFF, no final XOR) of ``buf[start:end]``
    and then the byte ``extra``."""
    crc = 0xFFFF
    for i in range(start, end + 1):
        b = int(buf[i]) if i < end else extra  # int: plain Python (NUMBA_DISABLE_JIT) too
        tmp = (b ^ crc) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


@kernel
def whole_frame(buf, n, msgid, size, crc_extra):  # noqa: ANN001, ANN201 - numba kernel
    """True if ``buf[:n]`` is exactly one whole unsigned MAVLink 2 frame of the message
    ``msgid`` with its ``size``-byte payload not truncated and its CRC good (the test of
    ``lean.whole_frame_values``)."""
    return n == HEADER_LEN + size + 2 and whole_frame_at(buf, 0, msgid, size, crc_extra)


@kernel
def whole_frame_at(buf, at, msgid, size, crc_extra):  # noqa: ANN001, ANN201 - numba kernel
    """True if ``buf`` holds one whole unsigned MAVLink 2 frame of the message ``msgid`` at
    byte ``at`` (its ``HEADER_LEN + size + 2`` bytes, which the caller has checked are
    there), its payload not truncated and its CRC good (``lean``'s test of each frame)."""
    if (buf[at] != MAGIC_V2 or buf[at + 1] != size or buf[at + 2] != 0
            or (int(buf[at + 7]) | (int(buf[at + 8]) << 8) | (int(buf[at + 9]) << 16))
            != msgid):
        return False
    end = at + HEADER_LEN + size
    return crc_x25(buf, at + 1, end, crc_extra) == (int(buf[end]) | (int(buf[end + 1]) << 8))


@kernel
def get_u64(buf, at):  # noqa: ANN001, ANN201 - numba kernel
    """The little-endian uint64 at ``buf[at:at + 8]`` (as int64: the stamps are < 2**63)."""
    v = np.uint64(0)
    for i in range(7, -1, -1):
        v = (v << np.uint64(8)) | np.uint64(buf[at + i])
    return np.int64(v)


@kernel
def put_u64(buf, at, v):  # noqa: ANN001, ANN201 - numba kernel
    """Write ``v`` (0 <= v < 2**63) as a little-endian uint64 at ``buf[at:at + 8]``."""
    u = np.uint64(v)
    for i in range(8):
        buf[at + i] = np.uint8((u >> np.uint64(8 * i)) & np.uint64(0xFF))


@kernel
def get_f32(buf, at, scratch):  # noqa: ANN001, ANN201 - numba kernel
    """The little-endian float32 at ``buf[at:at + 4]``, widened to float64 (``scratch``: a
    uint32 array of one element)."""
    scratch[0] = (np.uint32(buf[at]) | (np.uint32(buf[at + 1]) << np.uint32(8))
                  | (np.uint32(buf[at + 2]) << np.uint32(16))
                  | (np.uint32(buf[at + 3]) << np.uint32(24)))
    return np.float64(scratch.view(np.float32)[0])


@kernel
def put_f32(buf, at, x, scratch):  # noqa: ANN001, ANN201 - numba kernel
    """Write ``x`` as a little-endian float32 at ``buf[at:at + 4]`` (rounded to nearest);
    False, nothing written, if a finite ``x`` is too large for a float32 (``struct``'s
    ``OverflowError``)."""
    f = scratch.view(np.float32)
    f[0] = np.float32(x)
    if math.isinf(f[0]) and not math.isinf(x):
        return False
    u = scratch[0]
    for i in range(4):
        buf[at + i] = np.uint8((u >> np.uint32(8 * i)) & np.uint32(0xFF))
    return True


@kernel
def put_int(buf, at, v, n):  # noqa: ANN001, ANN201 - numba kernel
    """Write the integer ``v`` as ``n`` little-endian bytes (two's complement: ``struct``'s
    ``<b h i``, ``<B H I``, for a ``v`` in the code's range) at ``buf[at:at + n]``."""
    u = np.int64(v)
    for i in range(n):
        buf[at + i] = np.uint8(u & 0xFF)
        u >>= 8


@kernel
def seal(buf, start, size, seq, sysid, compid, crc_extra):  # noqa: ANN001, ANN201
    """Finish a whole unsigned frame of a ``size``-byte payload at ``buf[start:]``: the
    sequence number, the sender's ids, then the CRC over header and payload and
    ``crc_extra``. Returns where the frame ends."""
    buf[start + SEQ_AT] = seq
    buf[start + SRC_SYSTEM_AT] = sysid
    buf[start + SRC_COMPONENT_AT] = compid
    end = start + HEADER_LEN + size
    crc = crc_x25(buf, start + 1, end, crc_extra)
    buf[end] = crc & 0xFF
    buf[end + 1] = crc >> 8
    return end + 2


@kernel
def frame_at(buf, start, size, seq, sysid, compid, msgid, crc_extra):  # noqa: ANN001, ANN201
    """``lean.frame`` of the ``size``-byte payload written at ``buf[start + HEADER_LEN:]``,
    unsigned: the header, the payload's trailing zero bytes truncated (at least one kept),
    the CRC. Returns where the frame ends."""
    body = start + HEADER_LEN
    plen = size
    while plen > 1 and buf[body + plen - 1] == 0:
        plen -= 1
    buf[start] = MAGIC_V2
    buf[start + 1] = plen
    buf[start + 2] = 0
    buf[start + 3] = 0
    buf[start + 7] = msgid & 0xFF
    buf[start + 8] = (msgid >> 8) & 0xFF
    buf[start + 9] = (msgid >> 16) & 0xFF
    return seal(buf, start, plen, seq, sysid, compid, crc_extra)


def template(tail: lean.FixedTail) -> np.ndarray:
    """A writable copy of ``tail``'s whole frame (header, payload with the tail, CRC
    bytes) for :func:`seal`: the head values and the frame's ids are written per frame."""
    return np.frombuffer(bytearray(tail.template), np.uint8)
