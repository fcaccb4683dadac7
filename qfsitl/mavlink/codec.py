"""Hot-path MAVLink 2 codec around ``pymavlink.dialects.v20.common.MAVLink`` (no mavutil).

- ``MavCodec.pack(msg)`` serialises one message object with a preconstructed ``MAVLink``
  instance (our system/component id, running sequence number);
- ``MavCodec.decode(datagram)`` parses one whole UDP datagram, which may carry several frames,
  with pymavlink's ``parse_buffer`` in robust mode. It never raises: bad-CRC, malformed,
  truncated and unknown frames are counted in ``MavCodec.counters`` and dropped. Parser state
  is reset after every datagram, so a truncated frame never swallows the next datagram.

Counters (all ints): ``received`` datagrams, ``bytes``, ``decoded`` messages (returned),
``mavlink1`` (decoded MAVLink 1 frames, also in ``decoded``), ``bad_crc``, ``malformed``
(bad prefix/junk, bad length or flags, undecodable payload), ``unknown`` (message id not in
the ``common`` dialect), ``truncated`` (datagram ended inside a frame), ``empty`` datagrams.
Every datagram increments ``received`` and at least one outcome counter.

Signing (``enable_signing``, :mod:`qfsitl.mavlink.signing`): every frame sent is signed, and
every well-formed frame received must be signed with the key and newer than its stream's
last; the refused are dropped and counted (``unsigned``, ``bad_signature``, ``replayed``,
also in ``error_count``), the accepted counted as ``signed`` (``accepted_unsigned``: the
few ids accepted unsigned).

``bench/codec.py`` measures the pack/parse cost per frame.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink import signing
from qfsitl.mavlink.ids import DEFAULT_COMPID, DEFAULT_SYSID
from qfsitl.mavlink.lean import Layout, WholeFrames, parse_frames, whole_frame_values
from qfsitl.mavlink.message import MAVLinkMessage

COUNTER_NAMES: tuple[str, ...] = (
    "received",
    "bytes",
    "decoded",
    "mavlink1",
    "bad_crc",
    "malformed",
    "unknown",
    "truncated",
    "empty",
    *signing.COUNTERS,
)

_BAD_DATA = mavlink.MAVLink_bad_data
_UNKNOWN = mavlink.MAVLink_unknown
_V1_MARKER = mavlink.PROTOCOL_MARKER_V1
_INITIAL_EXPECTED_LENGTH = mavlink.HEADER_LEN_V1 + 2


class MavCodec:
    """Pack and decode MAVLink 2 frames for one local system/component id."""

    def __init__(self, sysid: int = DEFAULT_SYSID, compid: int = DEFAULT_COMPID, *,
                 lazy_ids: frozenset[int] = frozenset()) -> None:
        #: lean ids decoded as ``lean.LazyLeanMessage`` (fields unpacked when first read)
        self.lazy_ids = lazy_ids
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._rx = mavlink.MAVLink(None)
        self._rx.robust_parsing = True
        self.counters: dict[str, int] = dict.fromkeys(COUNTER_NAMES, 0)
        self.check: signing.SignatureCheck | None = None

    # --- signing -------------------------------------------------------------------------

    def enable_signing(self, key: bytes, link_id: int, streams: signing.SigningStreams,
                       timestamp: int | None = None) -> None:
        """Sign what we send and accept only frames signed with ``key`` (``streams``: the
        process's table of accepted streams, shared by its links)."""
        signing.enable(self.mav.signing, key, link_id, timestamp)
        self.check = signing.SignatureCheck(self.mav.signing, streams, self.counters)

    def disable_signing(self) -> None:
        """Send unsigned and accept unsigned frames again."""
        signing.disable(self.mav.signing)
        self.check = None

    @property
    def signing_on(self) -> bool:
        """True while signing is on."""
        return self.check is not None

    @property
    def sysid(self) -> int:
        """Our MAVLink system id."""
        return int(self.mav.srcSystem)

    def set_sysid(self, sysid: int) -> None:
        """Send as system ``sysid`` from now on (a reboot with a new MAV_SYS_ID)."""
        self.mav.srcSystem = sysid

    @property
    def compid(self) -> int:
        """Our MAVLink component id."""
        return int(self.mav.srcComponent)

    # --- packing -------------------------------------------------------------------------

    def pack(self, msg: MAVLinkMessage) -> bytes:
        """Serialise one message to a MAVLink 2 frame and advance the sequence number."""
        mav = self.mav
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) & 0xFF
        mav.total_packets_sent += 1
        return buf

    def pack_many(self, msgs: Iterable[MAVLinkMessage]) -> bytes:
        """Serialise several messages into one datagram payload (frames back to back)."""
        return b"".join(self.pack(m) for m in msgs)

    # --- decoding ------------------------------------------------------------------------

    def decode(self, datagram: bytes) -> list[MAVLinkMessage]:
        """Parse one datagram into its valid messages; never raises, counts every outcome.

        The lockstep's per-period ids are decoded by :mod:`qfsitl.mavlink.lean` (same
        fields, byte-for-byte the same acceptance); every other frame by pymavlink.
        """
        c = self.counters
        c["received"] += 1
        c["bytes"] += len(datagram)
        if not datagram:
            c["empty"] += 1
            return []
        check = self.check
        out = parse_frames(datagram, self._decode_pymavlink,
                           check=None if check is None else check.accept, lazy=self.lazy_ids)
        c["decoded"] += len(out)
        return out

    def decode_whole(self, layout: Layout, datagram: bytes) -> tuple[Any, ...] | None:
        """``layout``'s wire values when ``datagram`` is exactly one whole unsigned frame of
        it (``lean.whole_frame_values``), counted as ``decode`` counts it; None otherwise,
        and always while this link checks signatures: then ``decode`` decides."""
        if self.check is not None:
            return None
        values = whole_frame_values(layout, datagram)
        if values is not None:
            self.count_whole(len(datagram))
        return values

    def decode_after(self, datagram: bytes, first_len: int) -> list[MAVLinkMessage]:
        """The messages of ``datagram`` after its first ``first_len`` bytes, one whole
        unsigned frame read already (a compiled reader's, the test of ``decode_whole``); the
        datagram counted as ``decode`` counts it. Only where this link checks no
        signatures (else ``decode`` decides)."""
        c = self.counters
        c["received"] += 1
        c["bytes"] += len(datagram)
        out = parse_frames(datagram[first_len:], self._decode_pymavlink, lazy=self.lazy_ids)
        c["decoded"] += 1 + len(out)
        return out

    def decode_whole_frames(self, frames: WholeFrames, datagram: bytes, js: Sequence[int]
                            ) -> list[tuple[Any, ...]] | None:
        """The wire values of the frames ``js`` when ``datagram`` is exactly ``frames``'
        whole unsigned frames (``lean.WholeFrames.values``), counted as ``decode`` counts it
        (one message a frame); None otherwise, and always while this link checks signatures:
        then ``decode`` decides."""
        if self.check is not None:
            return None
        values = frames.values(datagram, js)
        if values is not None:
            self.count_whole(len(datagram), len(frames.layouts))
        return values

    def count_whole(self, n_bytes: int, n_frames: int = 1) -> None:
        """Count a datagram of ``n_bytes`` that was ``n_frames`` whole frames, decoded
        (``decode_whole``'s, ``decode_whole_frames``', or a compiled reader's of the same
        test)."""
        c = self.counters
        c["received"] += 1
        c["bytes"] += n_bytes
        c["decoded"] += n_frames

    def _decode_pymavlink(self, chunk: bytes) -> list[MAVLinkMessage]:
        """pymavlink's parse of ``chunk`` (frames of one datagram), outcomes counted."""
        c = self.counters
        rx = self._rx
        out: list[MAVLinkMessage] = []
        try:
            msgs = rx.parse_buffer(chunk)
        except Exception:
            c["malformed"] += 1
            self._reset_rx()
            return out
        if msgs:
            for m in msgs:
                if isinstance(m, _BAD_DATA):
                    if "CRC" in m.reason:
                        c["bad_crc"] += 1
                    else:
                        c["malformed"] += 1
                elif isinstance(m, _UNKNOWN):
                    c["unknown"] += 1
                elif self.check is not None and not self.check.accept(m.get_msgbuf()):
                    pass  # refused by the signature check, which counts why
                else:
                    out.append(m)
                    if m._msgbuf[0] == _V1_MARKER:
                        c["mavlink1"] += 1
        if rx.buf_len() > 0:
            c["truncated"] += 1
            self._reset_rx()
        return out

    def _reset_rx(self) -> None:
        """Drop partial-frame state (datagrams never continue each other)."""
        rx = self._rx
        rx.buf = bytearray()
        rx.buf_index = 0
        rx.expected_length = _INITIAL_EXPECTED_LENGTH
        rx.have_prefix_error = False

    def error_count(self) -> int:
        """Sum of all dropped-frame counters."""
        c = self.counters
        return (c["bad_crc"] + c["malformed"] + c["unknown"] + c["truncated"] + c["empty"]
                + c["unsigned"] + c["bad_signature"] + c["replayed"])
