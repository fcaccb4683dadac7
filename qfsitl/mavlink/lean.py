"""A lean MAVLink 2 path for the lockstep's per-period messages, byte-identical to pymavlink.

pymavlink builds a header object, a message object and a CRC object per frame, which costs
tens of µs per message in pure Python. The lockstep sends three messages per period
(the estimate and the truth as ``ODOMETRY``/``HIL_STATE_QUATERNION``, the command as
``HIL_ACTUATOR_CONTROLS`` or ``SET_ATTITUDE_TARGET``), so for those few ids this module packs
and parses the wire format directly:

- the layout of each message (field order on the wire, struct format, CRC extra, id) is
  *derived* from pymavlink's generated class (:class:`Layout`), never written down again;
- framing follows pymavlink's ``MAVLink_message._pack``: MAVLink 2 header, trailing zero
  bytes of the payload truncated (at least one kept), CRC-16/MCRF4XX over header and payload
  plus the CRC extra, and the 13-byte signature when the link signs (same key, link id and
  timestamp handling). The sequence number and signing state are the link's own
  ``pymavlink`` ``MAVLink`` object, so lean and pymavlink frames interleave on one link;
- :func:`parse_frames` splits a datagram and decodes the lean ids itself. Anything else —
  another id, a bad CRC or length, MAVLink 1, a signed frame when the receiver does not
  check signatures — is handed to the caller's fallback (pymavlink's codec, with its
  counters), so the lean path never decides anything pymavlink would decide differently.
  A receiver that checks signatures passes its check, which sees every frame either way.

``tests/test_mavlink_lean.py`` checks every frame against pymavlink both ways.
"""

from __future__ import annotations

import hashlib
import operator
import struct
from collections.abc import Callable, Sequence
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

try:  # the same CRC pymavlink uses when fastcrc is installed
    from fastcrc import crc16 as _crc16

    def crc_mcrf4xx(data: bytes) -> int:
        """CRC-16/MCRF4XX (MAVLink's X.25) of ``data``."""
        return _crc16.mcrf4xx(data)

    def crc_with_extra(body: bytes | memoryview, extra: bytes) -> int:
        """The frame CRC: CRC-16/MCRF4XX of ``body`` then the CRC-extra byte, without
        joining them (the register carries over: no final XOR)."""
        return _crc16.mcrf4xx(extra, _crc16.mcrf4xx(body))
except ImportError:  # pragma: no cover - fastcrc is a dependency
    from pymavlink.generator.mavcrc import x25crc

    def crc_mcrf4xx(data: bytes) -> int:
        """CRC-16/MCRF4XX (MAVLink's X.25) of ``data``."""
        return x25crc(data).crc

    def crc_with_extra(body: bytes | memoryview, extra: bytes) -> int:
        """The frame CRC: CRC-16/MCRF4XX of ``body`` then the CRC-extra byte."""
        return x25crc(bytes(body) + extra).crc

MAGIC_V2 = mavlink.PROTOCOL_MARKER_V2
HEADER_LEN = 10
SIGNATURE_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN
IFLAG_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
_HEADER = struct.Struct("<BBBBBBBHB")
#: where a MAVLink 2 frame holds (magic, length, two flag bytes, then) the sequence number,
#: the sender's system and component ids
SEQ_AT, SRC_SYSTEM_AT, SRC_COMPONENT_AT = 4, 5, 6
_CRC = struct.Struct("<H")
_SIGN_STAMP = struct.Struct("<BQ")


def _value_codes(fmt: str) -> list[str]:
    """One struct code per value of a little-endian struct format ("<Q3f" -> Q f f f; a
    char array "50s" is one value)."""
    codes: list[str] = []
    digits = ""
    for ch in fmt.lstrip("<"):
        if ch.isdigit():
            digits += ch
            continue
        codes += [f"{digits}{ch}"] if ch == "s" else [ch] * int(digits or 1)
        digits = ""
    return codes


class Layout:
    """Wire layout of one message, derived from its pymavlink class."""

    def __init__(self, cls: type[mavlink.MAVLink_message]) -> None:
        self.cls = cls
        self.msgid: int = cls.id
        self.name: str = cls.msgname
        self.crc_extra: int = cls.crc_extra
        self.struct: struct.Struct = cls.unpacker
        self.wire_fields: tuple[str, ...] = tuple(cls.ordered_fieldnames)
        types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
        #: per wire field, its array length (0: a scalar; a char array, e.g. STATUSTEXT's
        #: ``text``, is one ``bytes`` value of the struct, so 0 too)
        self.array_lengths: tuple[int, ...] = tuple(
            0 if types[name] == "char" else n
            for name, n in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
        self.size: int = cls.unpacker.size
        self.crc_extra_byte: bytes = bytes((cls.crc_extra,))
        # where each field sits in the unpacked wire tuple: scalars by index, arrays by slice
        scalars: list[tuple[str, int]] = []
        arrays: list[tuple[str, int, int]] = []
        i = 0
        for name, n in zip(self.wire_fields, self.array_lengths, strict=True):
            if n:
                arrays.append((name, i, i + n))
                i += n
            else:
                scalars.append((name, i))
                i += 1
        #: where each wire field starts in the unpacked wire tuple (an array: its first value)
        self.index: dict[str, int] = {**dict(scalars), **{n: a for n, a, _ in arrays}}
        #: the length of a whole frame, unsigned and not truncated
        self.frame_len: int = HEADER_LEN + self.size + 2
        #: the struct code of each wire value in order (arrays expanded: "4f" is four "f")
        self.value_codes: tuple[str, ...] = tuple(_value_codes(cls.unpacker.format))
        self._scalar_names = tuple(name for name, _ in scalars)
        self._scalars = operator.itemgetter(*(j for _, j in scalars), 0)  # >= 2 indices: a tuple
        self._arrays = tuple(arrays)

    def fields(self, values: Sequence[Any]) -> dict[str, Any]:
        """Field name → value (arrays as lists) of an unpacked wire tuple."""
        out = dict(zip(self._scalar_names, self._scalars(values), strict=False))
        for name, start, end in self._arrays:
            out[name] = list(values[start:end])
        return out


ODOMETRY = Layout(mavlink.MAVLink_odometry_message)
HIL_STATE_QUATERNION = Layout(mavlink.MAVLink_hil_state_quaternion_message)
HIL_ACTUATOR_CONTROLS = Layout(mavlink.MAVLink_hil_actuator_controls_message)
SET_ATTITUDE_TARGET = Layout(mavlink.MAVLink_set_attitude_target_message)
LAYOUTS: dict[int, Layout] = {lay.msgid: lay for lay in
                              (ODOMETRY, HIL_STATE_QUATERNION, HIL_ACTUATOR_CONTROLS,
                               SET_ATTITUDE_TARGET)}


def frame(mav: mavlink.MAVLink, layout: Layout, payload: bytes) -> bytes:
    """One MAVLink 2 frame of ``payload`` (the full wire payload of ``layout``) from the
    link ``mav``: its ids, its sequence number (advanced) and its signing."""
    plen = len(payload)
    while plen > 1 and payload[plen - 1] == 0:
        plen -= 1
    signing = mav.signing
    signed = signing.sign_outgoing
    msgid = layout.msgid
    head = _HEADER.pack(MAGIC_V2, plen, IFLAG_SIGNED if signed else 0, 0, mav.seq,
                        mav.srcSystem, mav.srcComponent, msgid & 0xFFFF, msgid >> 16)
    body = head[1:] + payload[:plen]
    crc = crc_mcrf4xx(body + layout.crc_extra_byte)
    buf = head[:1] + body + _CRC.pack(crc)
    mav.seq = (mav.seq + 1) & 0xFF
    if signed:
        buf += _SIGN_STAMP.pack(signing.link_id, signing.timestamp)[:7]
        buf += hashlib.sha256(signing.secret_key + buf).digest()[:6]
        signing.timestamp += 1
    return buf


def pack(mav: mavlink.MAVLink, layout: Layout, *wire_values: Any) -> bytes:
    """Frame of ``layout`` with its fields given flat, in wire order (arrays expanded)."""
    return frame(mav, layout, layout.struct.pack(*wire_values))


class FixedTail:
    """Frames of ``layout`` whose wire values after the first few never change (``tail``,
    in wire order, arrays expanded): the whole payload packed once, then per frame only the
    varying head (``struct.pack_into``), the sequence number, the sender's ids and the CRC —
    the bytes ``pack`` gives (``tests/test_mavlink_lean.py``) at a fraction of its work, for
    the lockstep's per-period frames. A link that signs gets ``pack``'s frame. The tail must
    end in a non-zero byte, so that the payload is never truncated."""

    def __init__(self, layout: Layout, tail: Sequence[Any]) -> None:
        n_head = len(layout.value_codes) - len(tail)
        self.layout = layout
        self.tail = tuple(tail)
        self.head = struct.Struct("<" + "".join(layout.value_codes[:n_head]))
        head_zero = [b"" if code.endswith("s") else 0 for code in layout.value_codes[:n_head]]
        payload = layout.struct.pack(*head_zero, *self.tail)
        if payload[-1] == 0:
            raise ValueError(f"{layout.name}: a tail ending in a zero byte is truncated")
        self._end = HEADER_LEN + layout.size
        self._buf = bytearray(_HEADER.pack(MAGIC_V2, layout.size, 0, 0, 0, 0, 0,
                                           layout.msgid & 0xFFFF, layout.msgid >> 16)
                              + payload + b"\0\0")

    @property
    def template(self) -> bytes:
        """The whole unsigned frame with the tail in place (header with the layout's id and
        untruncated length; the head values, sequence, ids and CRC as the last ``pack``
        left them): what a compiled packer fills in (``qfsitl.mavlink.lean_jit``)."""
        return bytes(self._buf)

    def pack(self, mav: mavlink.MAVLink, *head: Any) -> bytes:
        """The frame of these head values (the tail's after them) from the link ``mav``."""
        if mav.signing.sign_outgoing:
            return pack(mav, self.layout, *head, *self.tail)
        buf, end = self._buf, self._end
        self.head.pack_into(buf, HEADER_LEN, *head)
        buf[SEQ_AT] = mav.seq
        buf[SRC_SYSTEM_AT] = mav.srcSystem
        buf[SRC_COMPONENT_AT] = mav.srcComponent
        crc = crc_with_extra(memoryview(buf)[1:end], self.layout.crc_extra_byte)
        buf[end] = crc & 0xFF
        buf[end + 1] = crc >> 8
        mav.seq = (mav.seq + 1) & 0xFF
        return bytes(buf)


def message_values(layout: Layout, msg: Any) -> list[Any]:
    """The wire-order values of a pymavlink-style message object (arrays expanded)."""
    out: list[Any] = []
    for name, n in zip(layout.wire_fields, layout.array_lengths, strict=True):
        if n:
            out += getattr(msg, name)
        else:
            out.append(getattr(msg, name))
    return out


def pack_message(mav: mavlink.MAVLink, layout: Layout, msg: Any) -> bytes:
    """Frame of a filled message object of ``layout``'s type: what ``msg.pack(mav)`` gives."""
    return frame(mav, layout, layout.struct.pack(*message_values(layout, msg)))


class LeanMessage:
    """A decoded lean frame: the pymavlink message's fields as attributes (arrays as lists)
    and the accessors the handlers use (``get_type``, ``get_srcSystem``, …). ``payload`` is
    the full wire payload (zero bytes restored)."""

    def __init__(self, layout: Layout, payload: bytes, src: tuple[int, int],
                 seq: int) -> None:
        self._layout = layout
        self._src = src
        self._seq = seq
        self.__dict__.update(layout.fields(layout.struct.unpack(payload)))

    def get_type(self) -> str:
        """The message name, as pymavlink's."""
        return self._layout.name

    def get_msgId(self) -> int:
        """The message id."""
        return self._layout.msgid

    def get_srcSystem(self) -> int:
        """Sender's system id."""
        return self._src[0]

    def get_srcComponent(self) -> int:
        """Sender's component id."""
        return self._src[1]

    def get_seq(self) -> int:
        """Sequence number of the frame."""
        return self._seq


class LazyLeanMessage(LeanMessage):
    """A ``LeanMessage`` whose fields are unpacked when the first is read: for the ids a
    receiver mostly skips (``parse_frames``' ``lazy``; the offboard never reads the truth's
    HIL_STATE_QUATERNION). A read field costs a ``__getattr__`` the first time, which is
    why the frames that are read stay eager."""

    def __init__(self, layout: Layout, payload: bytes, src: tuple[int, int],
                 seq: int) -> None:
        self._layout = layout
        self._payload = payload
        self._src = src
        self._seq = seq

    def __getattr__(self, name: str) -> Any:
        """A field, the first time one is read (every field then lives in ``__dict__``)."""
        d = self.__dict__
        if name.startswith("_") or "_payload" not in d:
            raise AttributeError(name)
        layout = d["_layout"]
        d.update(layout.fields(layout.struct.unpack(d.pop("_payload"))))
        try:
            return d[name]
        except KeyError:
            raise AttributeError(name) from None


def _whole_at(layout: Layout, datagram: bytes, at: int) -> bool:
    """``datagram`` holds one whole frame of ``layout`` at byte ``at`` (``layout.frame_len``
    bytes from there, which the caller has checked are there): MAVLink 2, unsigned, its
    payload not truncated, its CRC good."""
    n = layout.size
    if (datagram[at] != MAGIC_V2 or datagram[at + 1] != n or datagram[at + 2] != 0
            or datagram[at + 7] | datagram[at + 8] << 8 | datagram[at + 9] << 16
            != layout.msgid):
        return False
    end = at + HEADER_LEN + n
    crc = crc_with_extra(memoryview(datagram)[at + 1:end], layout.crc_extra_byte)
    return crc == datagram[end] | datagram[end + 1] << 8


def whole_frame_values(layout: Layout, datagram: bytes) -> tuple[Any, ...] | None:
    """The wire values (``layout.struct``'s unpacked tuple) of ``datagram`` if it is exactly
    one whole frame of ``layout`` — MAVLink 2, unsigned, its payload not truncated, its CRC
    good: the lockstep's per-period datagram, read without :func:`parse_frames`' walk, which
    decodes such a frame to the same values (``tests/test_mavlink_lean.py``). Anything else
    (another id, a truncated payload, a signature, a bad CRC, two frames): None, and the
    caller decodes it the general way."""
    if len(datagram) != layout.frame_len or not _whole_at(layout, datagram, 0):
        return None
    return layout.struct.unpack_from(datagram, HEADER_LEN)


class WholeFrames:
    """Datagrams of exactly one whole frame of each of ``layouts``, back to back in that
    order, from one sender (the same system and component ids): ``whole_frame_values``' test
    for each frame, e.g. the lockstep's period datagram (the estimate's ODOMETRY, then the
    truth's HIL_STATE_QUATERNION and ODOMETRY).
    :func:`parse_frames` decodes such a datagram to one message a frame, the values ``values``
    reads (``tests/test_mavlink_lean.py``); anything else is the general way's."""

    def __init__(self, *layouts: Layout) -> None:
        self.layouts = layouts
        starts = [0]
        for layout in layouts:
            starts.append(starts[-1] + layout.frame_len)
        #: where each frame begins in the datagram, and the datagram's whole length
        self.starts: tuple[int, ...] = tuple(starts[:-1])
        self.length: int = starts[-1]
        self._checks = tuple(zip(layouts, self.starts, strict=True))

    def values(self, datagram: bytes, js: Sequence[int]) -> list[tuple[Any, ...]] | None:
        """The wire values of each frame ``j`` in ``js`` (``layouts[j]``'s unpacked tuple) if
        ``datagram`` is such a datagram, else None."""
        if len(datagram) != self.length:
            return None
        system, component = datagram[SRC_SYSTEM_AT], datagram[SRC_COMPONENT_AT]
        for layout, at in self._checks:
            if (not _whole_at(layout, datagram, at) or datagram[at + SRC_SYSTEM_AT] != system
                    or datagram[at + SRC_COMPONENT_AT] != component):
                return None
        return [self.layouts[j].struct.unpack_from(datagram, self.starts[j] + HEADER_LEN)
                for j in js]


def parse_frames(datagram: bytes, fallback: Callable[[bytes], list[Any]], *,
                 check: Callable[[bytes], bool] | None = None,
                 lazy: frozenset[int] = frozenset()) -> list[Any]:
    """Messages of one datagram: lean ids decoded here, every other frame (and anything not
    plainly valid) passed to ``fallback`` — e.g. ``MavCodec.decode`` — as its own bytes.

    ``check`` (a receiver that checks signatures: :class:`qfsitl.mavlink.signing.SignatureCheck`
    ``.accept``) sees every lean frame whose CRC is good, signed or not, and a frame it
    refuses is dropped (it counts why); ``fallback`` applies the same policy to its frames.
    Frames of the ids in ``lazy`` come as :class:`LazyLeanMessage`.
    """
    out: list[Any] = []
    n = len(datagram)
    i = 0
    signed_ok = IFLAG_SIGNED if check is not None else 0
    while i < n:
        if datagram[i] != MAGIC_V2 or n - i < HEADER_LEN + 2:
            return out + fallback(datagram[i:])
        _, plen, iflags, _, seq, sysid, compid, lo, hi = _HEADER.unpack_from(datagram, i)
        end = i + HEADER_LEN + plen + 2 + (SIGNATURE_LEN if iflags & IFLAG_SIGNED else 0)
        layout = LAYOUTS.get(lo | (hi << 16))
        if end > n or layout is None or iflags not in (0, signed_ok) or plen > layout.size:
            if end > n:
                return out + fallback(datagram[i:])
            out += fallback(datagram[i:end])
            i = end
            continue
        body_end = i + HEADER_LEN + plen
        crc = crc_mcrf4xx(datagram[i + 1:body_end] + layout.crc_extra_byte)
        if crc != _CRC.unpack_from(datagram, body_end)[0]:
            out += fallback(datagram[i:end])  # counted there as a bad CRC
            i = end
            continue
        if check is not None and not check(datagram[i:end]):
            i = end
            continue
        payload = datagram[i + HEADER_LEN:body_end]
        if plen < layout.size:
            payload += bytes(layout.size - plen)
        kind = LazyLeanMessage if layout.msgid in lazy else LeanMessage
        out.append(kind(layout, payload, (sysid, compid), seq))
        i = end
    return out
