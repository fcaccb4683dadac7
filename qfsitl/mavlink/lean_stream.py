"""MAVLink frames out of a byte stream, decoded only for the ids a reader asks for.

A flight stack's link carries dozens of message ids, most of which a companion never reads
(PX4's onboard link streams ~30). pymavlink builds a message object for every one of them;
:class:`FrameReader` looks at each frame's header only, skips the frames of ids it was not
asked for by their length (counted per id, so the caller can tell the stack to stop
streaming them), and decodes the asked-for ids with the layouts of :mod:`qfsitl.mavlink.lean`
(derived from pymavlink's classes, CRC checked with the CRC extra).

Framing (MAVLink 2: magic 0xFD, ``len``, ``incompat_flags``, ``compat_flags``, ``seq``,
``sysid``, ``compid``, 24-bit ``msgid``, payload, CRC-16, and a 13-byte signature when
``incompat_flags`` has the signed bit; MAVLink 1: magic 0xFE, ``len``, ``seq``, ``sysid``,
``compid``, 8-bit ``msgid``, payload, CRC-16). Works on a TCP byte stream (frames split
across reads are kept until complete) and on UDP datagrams alike. Never raises on input:
bytes before a magic are dropped and counted (``junk_bytes``), a frame of an asked-for id
with a bad CRC is counted (``bad_crc``) and the search resumes one byte after its magic, as
pymavlink's parser does; MAVLink 1 frames are skipped and counted (``mavlink1``).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable

from qfsitl.mavlink.lean import (
    _CRC,
    _HEADER,
    HEADER_LEN,
    IFLAG_SIGNED,
    MAGIC_V2,
    SIGNATURE_LEN,
    Layout,
    LeanMessage,
    crc_mcrf4xx,
)

MAGIC_V1 = 0xFE
_V1_OVERHEAD = 8  # 6-byte header + CRC
_V2_OVERHEAD = HEADER_LEN + 2
_MAGICS = (MAGIC_V2, MAGIC_V1)
#: buffered bytes kept at most while waiting for the rest of a frame (a frame is ≤ 280 B)
MAX_BUFFER = 1 << 16


class FrameReader:
    """Feed bytes in (``feed``), get the decoded messages of the asked-for ids out.

    Counters: ``frames`` (complete frames seen), ``decoded``, ``skipped`` (frames of other
    ids, also per id in ``skipped_ids``), ``bad_crc``, ``junk_bytes``, ``mavlink1``.
    """

    def __init__(self, layouts: Iterable[Layout]) -> None:
        self.layouts: dict[int, Layout] = {lay.msgid: lay for lay in layouts}
        self.buf = bytearray()
        self.counters: dict[str, int] = dict.fromkeys(
            ("frames", "decoded", "skipped", "bad_crc", "junk_bytes", "mavlink1"), 0)
        self.skipped_ids: Counter[int] = Counter()  # message id -> frames skipped

    def feed(self, data: bytes) -> list[LeanMessage]:
        """The messages completed by ``data`` (and the bytes kept from before), in order."""
        buf = self.buf
        buf += data
        out: list[LeanMessage] = []
        c = self.counters
        layouts = self.layouts
        n = len(buf)
        i = 0
        while i < n:
            b = buf[i]
            if b not in _MAGICS:
                j = _next_magic(buf, i + 1)
                c["junk_bytes"] += j - i
                i = j
                continue
            if n - i < 2:
                break
            plen = buf[i + 1]
            if b == MAGIC_V1:
                end = i + _V1_OVERHEAD + plen
                if end > n:
                    break
                c["frames"] += 1
                c["mavlink1"] += 1
                i = end
                continue
            if n - i < HEADER_LEN:
                break
            _, _, iflags, _, seq, sysid, compid, lo, hi = _HEADER.unpack_from(buf, i)
            end = i + _V2_OVERHEAD + plen + (SIGNATURE_LEN if iflags & IFLAG_SIGNED else 0)
            if end > n:
                break
            msgid = lo | (hi << 16)
            layout = layouts.get(msgid)
            c["frames"] += 1
            if layout is None:
                c["skipped"] += 1
                self.skipped_ids[msgid] += 1
                i = end
                continue
            body_end = i + HEADER_LEN + plen
            crc = crc_mcrf4xx(bytes(buf[i + 1:body_end]) + layout.crc_extra_byte)
            if crc != _CRC.unpack_from(buf, body_end)[0] or plen > layout.size:
                c["bad_crc"] += 1
                c["frames"] -= 1  # not a frame after all: look for one in its bytes
                i += 1
                continue
            payload = bytes(buf[i + HEADER_LEN:body_end])
            if plen < layout.size:
                payload += bytes(layout.size - plen)
            out.append(LeanMessage(layout, payload, (sysid, compid), seq))
            c["decoded"] += 1
            i = end
        del buf[:i]
        if len(buf) > MAX_BUFFER:  # never happens with frames of ≤ 280 B: junk, dropped
            c["junk_bytes"] += len(buf)
            buf.clear()
        return out


def _next_magic(buf: bytearray, start: int) -> int:
    """Index of the next MAVLink magic byte at or after ``start`` (``len(buf)`` if none)."""
    hits = [k for k in (buf.find(MAGIC_V2, start), buf.find(MAGIC_V1, start)) if k >= 0]
    return min(hits) if hits else len(buf)
